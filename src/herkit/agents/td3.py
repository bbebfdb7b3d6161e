"""The DDPG / TD3 learner: networks, targets, optimisers and one update step.

DDPG is this learner with one critic, no target smoothing and no policy delay.
One learner with batch ``workers x batch_size`` takes the step of that many
Baselines MPI workers, each with its own loss on its own rows, whose gradients are
added up; the loss here is the mean of the per-worker losses (Adam is invariant to
the scale). Means over rows (critic, RL actor loss) are the same either way; the BC
loss, a SUM over a worker's own demo rows, is divided by the number of workers. A
multi-process setup wraps it by averaging gradients in ``grad_hook`` before each
optimiser step, which gives the same step for any split of the workers.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import nn

from herkit.agents import losses
from herkit.agents.networks import Actor, Critics
from herkit.core.config import AgentConfig, ConfigError, DemoConfig, noise_dims, require_resolved
from herkit.core.spec import EnvSpec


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


@dataclass(frozen=True)
class TensorBatch:
    """A learner batch on the learner's device; inputs are normalised (obs, goal)."""

    inputs: torch.Tensor
    next_inputs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    is_demo: torch.Tensor | None = None  # bool (batch,): rows from the demo buffer
    terminal: torch.Tensor | None = None  # float (batch,): 1 where the env terminated after the transition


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


def target_noise_mask(config: AgentConfig, action_dim: int, device: torch.device) -> torch.Tensor | None:
    """1.0 on the action dimensions that target smoothing perturbs, 0.0 elsewhere; None for all of them."""
    dims = noise_dims(config)
    if dims is None:
        return None
    if max(dims) >= action_dim:
        raise ConfigError(f"target_noise_dims names dimension {max(dims)}, but the env's actions have {action_dim}")
    mask = torch.zeros(action_dim, device=device)
    mask[list(dims)] = 1.0
    return mask


GradHook = Callable[[list[nn.Parameter]], None]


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


def component_states(learner: Any, names: tuple[str, ...]) -> dict[str, Any]:
    """A learner's state: the state_dict of each named network and optimiser, its generator, its updates."""
    return {
        **{name: getattr(learner, name).state_dict() for name in names},
        "generator": learner.generator.get_state(),
        "updates": learner.updates,
    }


def load_component_states(learner: Any, names: tuple[str, ...], state: dict[str, Any]) -> None:
    """The inverse of :func:`component_states`."""
    for name in names:
        getattr(learner, name).load_state_dict(state[name])
    learner.generator.set_state(state["generator"])
    learner.updates = int(state["updates"])


class Learns(Protocol):
    """What the trainer needs of a learner (DDPG / TD3 here, SAC / TQC in :mod:`herkit.agents.sac`)."""

    generator: torch.Generator
    updates: int

    @property
    def actor(self) -> Actor: ...

    def update(self, batch: TensorBatch) -> dict[str, torch.Tensor]: ...

    def update_targets(self) -> None: ...

    def networks_parameters(self) -> list[nn.Parameter]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def make_learner(
    spec: EnvSpec,
    config: AgentConfig,
    device: torch.device,
    seed: int,
    grad_hook: GradHook | None = None,
    demos: DemoConfig | None = None,
    workers: int = 1,
) -> Learns:
    """The learner of ``config.algo``: this module's for DDPG and TD3, :mod:`herkit.agents.sac`'s for SAC and TQC."""
    if config.algo in ("sac", "tqc"):
        from herkit.agents.sac import SoftLearner

        return SoftLearner(spec, config, device, seed, grad_hook=grad_hook, demos=demos, workers=workers)
    return Learner(spec, config, device, seed, grad_hook=grad_hook, demos=demos, workers=workers)


class Learner:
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
        sums, the BC loss, are averaged over them)."""
        require_resolved(config)
        self.config, self.spec, self.device = config, spec, device
        self.demos = demos
        self.workers = workers
        self.grad_hook = grad_hook
        torch.manual_seed(seed)
        in_dim = spec.obs_dim + spec.goal_dim
        self.actor = Actor(in_dim, spec.action_dim, config.hidden_size, config.hidden_layers, spec.max_action).to(
            device
        )
        self.critic = Critics(
            in_dim, spec.action_dim, config.hidden_size, config.hidden_layers, spec.max_action, config.n_critics
        ).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        fused = device.type in ("cpu", "cuda")
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=fused)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr, fused=fused)
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed + 1)
        self.gamma = float(config.gamma)
        self.clip_range = return_range(spec, self.gamma) if config.clip_return else None
        self.updates = 0
        self.noise_mask = target_noise_mask(config, spec.action_dim, device)
        bf16 = config.precision in ("bf16", "bf16-hidden")
        self._autocast: Any = (lambda: torch.autocast(device.type, dtype=torch.bfloat16)) if bf16 else nullcontext
        if config.precision == "bf16-hidden":
            for net in (self.actor, self.critic, self.actor_target, self.critic_target):
                net.fp32_ends = True

    def networks_parameters(self) -> list[nn.Parameter]:
        """Every network's parameters, online and target, in a fixed order (broadcast at the start of a run)."""
        return [*self.actor.parameters(), *self.critic.parameters(), *self.actor_target.parameters()] + list(
            self.critic_target.parameters()
        )

    def update(self, batch: TensorBatch) -> dict[str, torch.Tensor]:
        """One critic step, and an actor step every ``policy_delay`` updates.

        Returns detached scalar tensors (no device sync): loss/critic, q/mean and,
        on actor steps, loss/actor.
        """
        cfg = self.config
        with torch.no_grad(), self._autocast():
            next_action = losses.smoothed_target_action(
                self.actor_target(batch.next_inputs),
                cfg.target_noise,
                cfg.target_noise_clip,
                self.spec.max_action,
                self.generator,
                self.noise_mask,
            )
            next_q = self.critic_target(batch.next_inputs, next_action).float()
        target = losses.critic_target(batch.reward, next_q, self.gamma, self.clip_range, batch.terminal)
        with self._autocast():
            q = self.critic(batch.inputs, batch.action).float()
        critic_loss = losses.critic_loss(q, target)
        self._step(self.critic_opt, critic_loss, self.critic)
        metrics = {"loss/critic": critic_loss.detach(), "q/mean": q.detach()[0].mean()}
        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            # Only Q1, and no gradients for the critic's weights: the actor step needs neither.
            with self._autocast(), frozen(self.critic):
                action = self.actor(batch.inputs)
                q_pi = self.critic.q1(batch.inputs, action).float()
            actor_loss = losses.actor_loss(q_pi, action.float(), self.spec.max_action, cfg.action_l2)
            if batch.is_demo is not None and self.demos is not None:
                actor_loss, demo_metrics = self._with_bc(actor_loss, batch, action.float(), q_pi)
                metrics.update(demo_metrics)
            self._step(self.actor_opt, actor_loss, self.actor)
            metrics["loss/actor"] = actor_loss.detach()
            if cfg.target_update == "actor_step":
                self.update_targets()
        return metrics

    def _with_bc(
        self, rl_loss: torch.Tensor, batch: TensorBatch, action: torch.Tensor, q_pi: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """rl_weight x RL loss + bc_weight x BC loss on the demo rows (Q-filtered if enabled).

        BC is the paper's sum of squared errors over a worker's own demo rows: here, over all
        demo rows divided by ``workers``, so the BC : RL ratio does not change with the number of
        workers or processes (as in Baselines, whose workers summed their gradients).
        The filter compares the (first) critic at the demo action with the same critic at
        the policy's action; it is a mask, so no gradient flows through it.
        """
        assert self.demos is not None and batch.is_demo is not None
        demo = batch.is_demo
        mask = None
        if self.demos.q_filter:
            with torch.no_grad(), self._autocast():
                q_demo = self.critic.q1(batch.inputs[demo], batch.action[demo]).float()
            mask = losses.q_filter_mask(q_demo, q_pi.detach()[demo])
        return behaviour_cloning(self.demos, self.workers, rl_loss, action[demo], batch.action[demo], mask)

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, module: nn.Module) -> None:
        optimizer_step(optimizer, loss, list(module.parameters()), self.grad_hook)

    def update_targets(self) -> None:
        """target <- polyak * target + (1 - polyak) * online, for actor and critics."""
        soft_update(((self.actor, self.actor_target), (self.critic, self.critic_target)), self.config.polyak)

    _STATE = ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt")

    def state_dict(self) -> dict[str, Any]:
        return component_states(self, self._STATE)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_component_states(self, self._STATE, state)
