"""What every learner shares: its batch type, its construction, the optimiser step, soft target
updates, the BC term, its saved state, and when its targets move.

One learner with batch ``workers x batch_size`` takes the step of that many Baselines MPI workers,
each with its own loss on its own rows, whose gradients are added up; the loss here is the mean of
the per-worker losses (Adam is invariant to the scale). Means over rows (critic, RL actor loss) are
the same either way; the BC loss, a SUM over a worker's own demo rows, is divided by the number of
workers. A multi-process setup wraps it by averaging gradients in ``grad_hook`` before each
optimiser step, which gives the same step for any split of the workers.

A learner of your own subclasses :class:`LearnerBase`, writes ``update`` (calling
:meth:`LearnerBase.actor_stepped` after each actor step), and is registered in
:mod:`herkit.core.registry`; the trainer needs nothing else of it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from herkit.agents import losses
from herkit.agents.networks import ACTORS, Actor, Critics
from herkit.core import registry
from herkit.core.config import AgentConfig, ConfigError, DemoConfig, require_resolved
from herkit.core.spec import EnvSpec


@dataclass(frozen=True)
class TensorBatch:
    """A learner batch on the learner's device; inputs are normalised (obs, goal)."""

    inputs: torch.Tensor
    next_inputs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    is_demo: torch.Tensor | None = None  # bool (batch,): rows from the demo buffer
    terminal: torch.Tensor | None = None  # float (batch,): 1 where the env terminated after the transition
    window: TensorWindow | None = None  # n-step sampling only (herkit.data.her.StepWindow as tensors, on the device)


@dataclass(frozen=True)
class TensorWindow:
    """The steps after each transition, for multi-step targets (:func:`losses.n_step_target`)."""

    inputs: torch.Tensor  # (batch, n, input_dim): normalised (s_{t + min(k, m)}, goal), k = 1 .. n
    reward: torch.Tensor  # (batch, n): step t + i's reward for the goal, 0 past the window
    steps: torch.Tensor  # (batch,) int64: the window's m
    terminal: torch.Tensor  # (batch,) float: 1 where nothing follows s_{t+m}
    weights: torch.Tensor  # (n,): the k-step returns' weights

    def flat_inputs(self) -> torch.Tensor:
        """The bootstrap inputs as one batch of (batch x n) rows."""
        return self.inputs.reshape(-1, self.inputs.shape[-1])

    def target(self, bootstrap: torch.Tensor, gamma: float, clip_range: tuple[float, float] | None) -> torch.Tensor:
        """The multi-step target from V' of :meth:`flat_inputs`' rows: (batch x n,) or (batch x n, K)."""
        batch, n = self.reward.shape
        values = bootstrap.reshape(batch, n, *bootstrap.shape[1:])
        return losses.n_step_target(self.reward, values, self.steps, self.terminal, self.weights, gamma, clip_range)


GradHook = Callable[[list[nn.Parameter]], None]


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Build graphs through ``module`` without gradients for its parameters."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def return_range(spec: EnvSpec, gamma: float) -> tuple[float, float]:
    """Returns lie between the discounted sums of the lowest and of the highest reward (Fetch: [-50, 0])."""
    low, high = min(spec.reward_range[0], 0.0), max(spec.reward_range[1], 0.0)
    if low == high:
        raise ConfigError(
            f"{spec.env_id}: every probed state already reached its goal, so the reward of an unreached goal is "
            "unknown and targets cannot be clipped; train with --no-clip-return"
        )
    horizon = 1.0 / (1.0 - gamma)
    return low * horizon + 0.0, high * horizon + 0.0


def behaviour_cloning(
    demos: DemoConfig,
    workers: int,
    rl_loss: torch.Tensor,
    policy_action: torch.Tensor,
    demo_action: torch.Tensor,
    mask: torch.Tensor | None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """rl_weight x RL loss + bc_weight x BC, BC summed over the demo rows (where ``mask``) and divided by
    ``workers``: each worker's sum over its own demo rows, the workers' losses averaged."""
    bc = losses.bc_loss(policy_action, demo_action, mask) / workers
    total = demos.rl_weight * rl_loss + demos.bc_weight * bc
    passed = mask.float().mean() if mask is not None else torch.ones((), device=bc.device)
    return total, {"demo/bc_loss": bc.detach(), "demo/q_filter_pass": passed}


def optimizer_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, params: list[nn.Parameter],
                   grad_hook: GradHook | None) -> None:  # fmt: skip
    """One optimiser step on ``loss``; ``grad_hook`` (the ranks' gradient all-reduce) sees ``params`` first."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_hook is not None:
        grad_hook(params)
    optimizer.step()


@torch.no_grad()
def soft_update(pairs: tuple[tuple[nn.Module, nn.Module], ...], polyak: float) -> None:
    """target <- polyak * target + (1 - polyak) * online, for each (online, target) pair."""
    for online, target in pairs:
        t_params: list[torch.Tensor] = list(target.parameters())
        o_params: list[torch.Tensor] = list(online.parameters())
        torch._foreach_lerp_(t_params, o_params, 1.0 - polyak)


class LearnerBase:
    """An actor of the kind its registry entry names, ``n_critics`` critics (``critic_outputs`` values
    each), their target copies (a target actor only with ``target_actor``), Adam for both, a torch
    generator for the update's own noise, and the settings every update needs.

    Construction order is part of the numbers: the actor's weights are drawn first, then the critics'.
    """

    target_actor = True  # keep a target copy of the actor (DDPG, TD3); SAC's targets use the online actor
    STATE: tuple[str, ...] = ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt")

    def __init__(
        self,
        spec: EnvSpec,
        config: AgentConfig,
        device: torch.device,
        seed: int,
        grad_hook: GradHook | None = None,
        demos: DemoConfig | None = None,
        workers: int = 1,
    ) -> None:
        """``workers``: how many of the paper's workers each batch holds the rows of (its per-worker
        sums, the BC loss, are averaged over them); ``demos``: the demo settings, when training with demos."""
        require_resolved(config)
        self.config, self.spec, self.device = config, spec, device
        self.demos, self.workers, self.grad_hook = demos, workers, grad_hook
        torch.manual_seed(seed)
        in_dim = spec.obs_dim + spec.goal_dim
        actor_class = ACTORS[registry.get(config.algo).actor]
        self.actor: Actor = actor_class(in_dim, spec.action_dim, config.hidden_size, config.hidden_layers,
                                        spec.max_action, init=config.init).to(device)  # fmt: skip
        self.critic = Critics(
            in_dim, spec.action_dim, config.hidden_size, config.hidden_layers, spec.max_action, config.n_critics,
            outputs=self.critic_outputs(), init=config.init,
        ).to(device)  # fmt: skip
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False) if self.target_actor else None
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        fused = device.type in ("cpu", "cuda")
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=fused)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr, fused=fused)
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed + 1)
        self.gamma = float(config.gamma)
        self.clip_range = return_range(spec, self.gamma) if config.clip_return else None
        self.updates = 0
        bf16 = config.precision in ("bf16", "bf16-hidden")
        self._autocast: Any = (lambda: torch.autocast(device.type, dtype=torch.bfloat16)) if bf16 else nullcontext
        if config.precision == "bf16-hidden":
            for net in self.networks():
                net.fp32_ends = True

    def critic_outputs(self) -> int:
        """Values per critic (1: Q; TQC: its quantiles)."""
        return 1

    def networks(self) -> list[Any]:
        """Actor, critics and their targets, in a fixed order."""
        nets: list[Any] = [self.actor, self.critic]
        if self.actor_target is not None:
            nets.append(self.actor_target)
        return [*nets, self.critic_target]

    def networks_parameters(self) -> list[nn.Parameter]:
        """Every parameter of :meth:`networks` (and any a subclass adds), in a fixed order: what the ranks
        broadcast at the start of a run so that they start equal."""
        return [p for net in self.networks() for p in net.parameters()]

    def update(self, batch: TensorBatch) -> dict[str, torch.Tensor]:
        """One update on ``batch``: returns detached scalar tensors (no device sync), at least
        loss/critic and q/mean, and loss/actor on actor steps."""
        raise NotImplementedError

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, params: list[nn.Parameter]) -> None:
        optimizer_step(optimizer, loss, params, self.grad_hook)

    # --------------------------------------------------------------- targets
    def update_targets(self) -> None:
        """target <- polyak * target + (1 - polyak) * online, for every online net that has a target."""
        pairs: list[tuple[nn.Module, nn.Module]] = [(self.critic, self.critic_target)]
        if self.actor_target is not None:
            pairs.insert(0, (self.actor, self.actor_target))
        soft_update(tuple(pairs), self.config.polyak)

    def actor_stepped(self) -> None:
        """After each actor step: the targets move here with ``target_update = actor_step`` (the TD3 paper)."""
        if self.config.target_update == "actor_step":
            self.update_targets()

    def end_cycle(self) -> None:
        """After a cycle's updates: the targets move here with ``target_update = cycle`` (Baselines)."""
        if self.config.target_update == "cycle":
            self.update_targets()

    # ----------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Each network's and optimiser's state_dict, the generator, the update count."""
        return {
            **{name: getattr(self, name).state_dict() for name in self.STATE},
            "generator": self.generator.get_state(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self.STATE:
            getattr(self, name).load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])


def make_learner(
    spec: EnvSpec,
    config: AgentConfig,
    device: torch.device,
    seed: int,
    grad_hook: GradHook | None = None,
    demos: DemoConfig | None = None,
    workers: int = 1,
) -> LearnerBase:
    """The learner of ``config.algo``, as the registry names it."""
    learner_class = registry.get(config.algo).learner_class()
    learner: LearnerBase = learner_class(spec, config, device, seed, grad_hook=grad_hook, demos=demos, workers=workers)
    return learner
