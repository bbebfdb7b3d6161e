"""Configuration: frozen dataclasses, one help line per field.

The defaults are the paper's recipe (its section VI) with OpenAI Baselines' HER
semantics, on the paper's Fetch tasks; other goal envs get one worker, targets
moved at every actor step and an action penalty lowered where their returns span little (the
generality benchmark's findings). Some defaults depend
on the env or on other settings (gamma from the horizon, 10 cycles and 1 worker on
FetchReach, the TD3 switches); such a field
holds ``AUTO`` until :func:`resolve` fills it, and only resolved configs reach the
learner and the trainer (a saved config always holds concrete values).

Every field becomes a ``herkit train`` flag (``--batch-size``) and a key of a
TOML / YAML config file (flat, or under ``[env]``, ``[her]``, ``[agent]``,
``[train]``, ``[demos]``). Precedence: defaults < preset < config file < command
line. A field's metadata holds what the code needs to know of it: its help line,
choices, range, whether ``--resume`` may change it, and its name in Baselines.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from herkit.core import registry
from herkit.core.errors import HerkitError
from herkit.core.spec import EnvSpec

REPLAY_STRATEGIES = ("future", "futureactual", "final", "episode", "none")
DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "bf16", "bf16-hidden")
TARGET_UPDATES = ("cycle", "actor_step")
BUFFER_OVERWRITES = ("fifo", "random")
INITS = ("xavier", "torch")
SQUASH_CORRECTIONS = ("exact", "epsilon")


class ConfigError(HerkitError, ValueError):
    """A user-facing configuration mistake (printed as one line, exit status 2)."""


class _Auto:
    """The value of a field that :func:`resolve` fills in from the env and the other settings."""

    def __repr__(self) -> str:
        return "auto"

    def __reduce__(self) -> str:
        return "AUTO"


AUTO: Any = _Auto()

# Value ranges a field may declare (metadata "range"); validate() enforces them.
POSITIVE, NON_NEGATIVE, UNIT, UNIT_OPEN = "> 0", ">= 0", "in [0, 1]", "in [0, 1)"


def _f(
    default: Any,
    help: str,
    *,
    factory: Any = None,
    flag: str | None = None,
    choices: tuple[str, ...] | None = None,
    range: str | None = None,
    auto: str | None = None,
    auto_by_default: bool = True,
    resumable: bool = False,
    baselines: str | None = None,
) -> Any:
    """A config field. ``auto``: the rule :func:`resolve` applies to AUTO (the field's default, unless
    ``auto_by_default`` is False: then ``default`` is, and "auto" is a value one may ask for);
    ``resumable``: ``--resume`` may change it (it does not change what is learned)."""
    metadata = {
        "help": help,
        "flag": flag,
        "choices": choices,
        "range": range,
        "auto": auto,
        "resumable": resumable,
        "baselines": baselines,
    }
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=AUTO if auto and auto_by_default else default, metadata=metadata)


L2_OFF_FETCH = (
    "on an env that is not one of the paper's Fetch tasks x min(1, the span of its returns / 10): Baselines' "
    "penalty weighs 1/50 of Fetch's Q range [-50, 0]; where the returns span less than 10 it is lowered in "
    "proportion (PointMaze, whose success pays 1 once and ends the episode: Q in [0, 1], 0.1; the generality "
    "benchmark)"
)


def _per_algo(name: str) -> str:
    """A setting's default per registered algorithm, for its help line: "ddpg 1; td3 2; ..."."""
    return "; ".join(f"{a} {json.dumps(registry.get(a).defaults[name].value)}" for a in registry.names())


@dataclass(frozen=True)
class EnvConfig:
    env_id: str = _f(
        "FetchReach-v4", "Gymnasium goal-env id (Fetch v4 tasks or any env with the goal-env API)", flag="env"
    )
    env_kwargs: dict[str, Any] = _f(
        None,
        "keyword arguments of gym.make, as JSON (--env-kwargs '{\"continuing_task\": false}') or an [env.kwargs] table",
        factory=dict,
    )
    fetch_fast_obs: bool = _f(
        True, "Fetch: read observations by cached indices (bitwise the env's own, fewer Python lookups per step)"
    )


@dataclass(frozen=True)
class HerConfig:
    replay_strategy: str = _f(
        "future",
        "HER goal relabelling: future | futureactual (half the relabelled goals are desired goals of other "
        "episodes, as spitis/mrl) | final | episode | none (HER off)",
        choices=REPLAY_STRATEGIES,
        baselines="replay_strategy",
    )
    replay_k: float = _f(
        4.0,
        "relabelled-to-real ratio k: a sampled transition is relabelled with probability k / (1 + k)",
        range=POSITIVE,
        baselines="replay_k",
    )
    n_step: int = _f(
        1,
        "multi-step targets: the critic's target sums the rewards of up to n steps of the stored episode, "
        "for the sampled goal, before it bootstraps (1: Baselines' one-step target; MHER, Yang et al. 2021)",
        range=POSITIVE,
    )
    n_step_mix: str = _f(
        "lambda",
        "n_step > 1: lambda (the 1..n-step returns' mean weighted lambda^(k-1), MHER(lambda): the longer "
        "returns' bias for relabelled goals weighs less) | last (the n-step return alone, uncorrected)",
        choices=("lambda", "last"),
    )
    n_step_lambda: float = _f(0.7, "n_step_mix = lambda: the weight's base (MHER's 0.7; 1: all alike)", range=UNIT)
    prioritization: str = _f(
        "none",
        "which stored episodes replay draws: none (uniformly, Baselines) | energy (in proportion to the work "
        "done on the object, read off the achieved goals' positions: EBP, Zhao and Tresp 2018)",
        choices=("none", "energy"),
    )
    energy_clip: float = _f(
        0.5,
        "prioritization = energy: a step's energy gain is clipped to [0, this] (EBP's PickAndPlace value)",
        range=POSITIVE,
    )
    energy_temperature: float = _f(
        1.0,
        "prioritization = energy: an episode's weight is energy^(1 / (this + 0.01)) (EBP's default 1)",
        range=POSITIVE,
    )

    @property
    def replay_prob(self) -> float:
        """The probability that a sampled transition gets a relabelled goal."""
        if self.replay_strategy == "none":
            return 0.0
        return 1.0 - 1.0 / (1.0 + self.replay_k)  # Baselines: future_p = 1 - 1 / (1 + replay_k); inf gives 1


@dataclass(frozen=True)
class AgentConfig:
    algo: str = _f(
        "td3",
        " | ".join(f"{a.name}: {a.summary}" for a in map(registry.get, registry.names()))
        + " | a learner of your own (herkit.core.registry.register)",
    )
    hidden_size: int = _f(256, "units per hidden layer of actor and critic", range=POSITIVE, baselines="hidden")
    hidden_layers: int = _f(3, "hidden layers of actor and critic (ReLU)", range=POSITIVE, baselines="layers")
    init: str = _f(
        "xavier", "the networks' initial weights: xavier (Xavier-uniform weights, zero biases: Baselines) | torch "
        "(PyTorch's nn.Linear default, weights and biases uniform in +-1/sqrt(fan_in): SB3)", choices=INITS,
    )  # fmt: skip
    actor_lr: float = _f(
        1e-3, "Adam learning rate of the actor (the paper's, for every algo; SB3's SAC default: 3e-4)", range=POSITIVE,
        baselines="pi_lr",
    )  # fmt: skip
    critic_lr: float = _f(1e-3, "Adam learning rate of the critic(s)", range=POSITIVE, baselines="Q_lr")
    gamma: float = _f(None, "discount", auto="1 - 1/T, T the episode length: 0.98 on Fetch", range=UNIT_OPEN)
    polyak: float = _f(
        None,
        "target <- polyak * target + (1 - polyak) * online",
        auto="0.95 (the targets move 5% a time); on the paper's Fetch tasks 0.995 with target_update actor_step "
        "(the TD3 paper's tau, 20 moves a cycle)",
        range=UNIT,
        baselines="polyak",
    )
    action_l2: float = _f(
        None, "weight of the L2 penalty on (action / max_action) in the actor loss",
        auto=f"{_per_algo('action_l2')}; {L2_OFF_FETCH}",
        range=NON_NEGATIVE, baselines="action_l2",
    )  # fmt: skip
    clip_obs: float = _f(
        200.0, "raw observations and goals are clipped to [-clip_obs, clip_obs]", range=POSITIVE, baselines="clip_obs"
    )
    clip_norm: float = _f(
        5.0, "normalised inputs are clipped to [-clip_norm, clip_norm]", range=POSITIVE, baselines="norm_clip"
    )
    norm_eps: float = _f(
        0.01, "normaliser std floor: std = sqrt(max(eps^2, var))", range=POSITIVE, baselines="norm_eps"
    )
    clip_return: bool = _f(
        None,
        "clip critic targets to the discounted range of the env's sparse rewards: [-1/(1-gamma), 0] for Fetch's "
        "{-1, 0}, [0, 1/(1-gamma)] for {0, 1} (turn it off for dense rewards)",
        auto=_per_algo("clip_return"),
        baselines="clip_return",
    )
    n_critics: int = _f(
        None, "critics; the target uses their min (tqc: pools their quantiles)", auto=_per_algo("n_critics"),
        range=POSITIVE,
    )  # fmt: skip
    target_noise: float = _f(
        None,
        "td3: std of target-policy smoothing noise (x max_action)",
        auto=_per_algo("target_noise"),
        range=NON_NEGATIVE,
    )
    target_noise_clip: float = _f(0.5, "td3: smoothing noise is clipped to [-c, c]", range=NON_NEGATIVE)
    target_noise_dims: str = _f(
        "all",
        "td3: the action dimensions that target smoothing perturbs: all, or indices such as 0,1,2 (on Fetch the "
        "arm's x, y, z; 3 is the gripper, whose hold command the noise can turn into an opening one)",
    )
    policy_delay: int = _f(None, "critic updates per actor update", auto=_per_algo("policy_delay"), range=POSITIVE)
    update_order: str = _f(
        "critic_first",
        "ddpg, td3: critic_first (the actor's loss through the critic this update just stepped, as the TD3 paper "
        "and SB3) | gradients_first (the actor's gradient from the critic before that step, as Baselines, which "
        "computes both gradients on a batch and then applies them)",
        choices=registry.UPDATE_ORDERS,
    )
    ent_coef: float | None = _f(
        None,
        "sac, tqc: a fixed entropy temperature alpha; default: learned towards target_entropy",
        range=NON_NEGATIVE,
    )
    init_ent_coef: float = _f(
        1.0, "sac, tqc: the learned temperature's start (as SB3); it learns with Adam at actor_lr", range=POSITIVE
    )
    target_entropy: float | None = _f(
        None, "sac, tqc: the entropy the learned temperature aims for; default: -(action dimensions), as SAC "
        "(-4 on Fetch)",
    )  # fmt: skip
    entropy_in_target: bool = _f(
        None, "sac, tqc: the critic's target adds the entropy bonus of the next action, y = r + gamma (Q' - alpha "
        "log pi') (SAC, Haarnoja et al.); false: y = r + gamma Q' (SAC-Lite, Yu et al. 2022), the actor still "
        "maximises Q + alpha H",
        auto="true (SAC's target); false on an env that ends its episodes on success: there a reached goal "
        "(its own or a relabelled one) ends the bonus stream, so the bonus in the target pays for not reaching "
        "it (herkit's TQC on PointMaze: Q near 15 where returns lie in [0, 1], 0.00 at every test; the "
        "generality benchmark)",
    )  # fmt: skip
    squash_correction: str = _f(
        "exact", "sac, tqc: the tanh's term in log pi: exact (log(1 - tanh(u)^2), computed stably) | epsilon "
        "(SB3's log(1 - a^2 + 1e-6) of the action: it stops at log 1e-6 per dimension, with no gradient, once "
        "an action saturates: the entropy a saturated action is estimated to cost stops growing)",
        choices=SQUASH_CORRECTIONS,
    )  # fmt: skip
    n_quantiles: int = _f(25, "tqc: quantiles per critic (sb3-contrib: 25)", range=POSITIVE)
    drop_quantiles: int = _f(
        2, "tqc: top quantiles per critic dropped from the pooled target (sb3-contrib: 2)", range=NON_NEGATIVE
    )
    target_update: str = _f(
        None,
        "when target nets move: cycle (Baselines: once after each cycle's batches) | actor_step (after every "
        "actor step, as the TD3 paper and SB3)",
        choices=TARGET_UPDATES,
        auto="cycle on the paper's Fetch tasks (the paper's recipe); actor_step on every other env, with polyak "
        "0.95 as SB3's tau = 0.05 (with one worker it solved a point-mass goal env in 2k env steps, seeds 1-3, "
        "where the Fetch recipe never passed 0.25 in 10k: docs/results.md, 'Goal envs at herkit's defaults')",
    )
    precision: str = _f(
        "fp32",
        "learner matmuls: fp32 | bf16 (autocast: every layer) | bf16-hidden (the hidden-to-hidden layers only; "
        "inputs and outputs such as Q stay fp32) | auto. Weights, optimiser and losses stay fp32",
        choices=PRECISIONS,
        auto="bf16-hidden where the learner's device has bf16 kernels (a GPU from Ampere on, a CPU with AVX-512 "
        "or AMX), else fp32: on an AVX2-only CPU a bf16 update ran 57-66x slower than fp32 (the fast preset's)",
        auto_by_default=False,
    )


@dataclass(frozen=True)
class TrainConfig:
    preset: str = _f(
        "paper",
        "named bundle of settings under the config file and the command line: paper (the paper's recipe) | "
        "fast (TQC+HER, bf16 hidden layers where the device has bf16 kernels, 20 updates a cycle: FetchPush solved "
        "in 9-11 epochs; not the paper's) | fast-pnp (fast with energy-based prioritisation: PickAndPlace's "
        "fastest, a median epoch 22 against fast's 29; needs a 3-D object position in the achieved goal)",
    )
    epochs: int = _f(50, "training epochs", range=NON_NEGATIVE, resumable=True, baselines="n_epochs")
    stop_at_success: float | None = _f(
        None,
        "stop after the first epoch whose test success rate reaches this (e.g. 0.9); default: all epochs",
        range=UNIT,
        resumable=True,
    )
    cycles: int = _f(None, "cycles per epoch", auto="10 on FetchReach (as Baselines), else 50", range=POSITIVE,
                     baselines="n_cycles")  # fmt: skip
    rollouts_per_worker: int = _f(
        2, "training episodes per worker per cycle", range=POSITIVE, baselines="rollout_batch_size"
    )
    batches_per_cycle: int = _f(40, "gradient updates per cycle", range=POSITIVE, baselines="n_batches")
    batch_size: int = _f(
        256, "transitions per update per worker (the learner uses workers x batch_size)", range=POSITIVE,
        baselines="batch_size",
    )  # fmt: skip
    buffer_size: int = _f(
        1_000_000,
        "replay capacity in transitions per worker, as Baselines' MPI workers (the run holds workers x this)",
        range=POSITIVE,
        baselines="buffer_size",
    )
    buffer_overwrite: str = _f(
        "fifo", "when full: fifo (oldest episode first) | random (Baselines: random episode)", choices=BUFFER_OVERWRITES
    )
    test_rollouts: int = _f(
        10, "deterministic test episodes per worker per epoch", range=NON_NEGATIVE, baselines="n_test_rollouts"
    )
    random_eps: float = _f(
        0.3, "ddpg, td3: probability of a uniformly random action in training rollouts (sac and tqc explore by "
        "sampling their own policy)", range=UNIT, baselines="random_eps",
    )  # fmt: skip
    noise_eps: float = _f(
        0.2, "ddpg, td3: std of Gaussian action noise (x max_action) in training rollouts", range=NON_NEGATIVE,
        baselines="noise_eps",
    )  # fmt: skip
    workers: int = _f(
        None,
        "the paper's MPI workers: N x episodes per cycle, N x test episodes, batch N x batch_size",
        auto="4 on the paper's Fetch tasks as the paper (one worker does not learn FetchPush in 20 epochs); 1 on "
        "FetchReach, as Baselines, and on every other env (4x the updates per env step; one per process)",
        range=POSITIVE,
        baselines="num_cpu",
    )
    processes: int = _f(
        1,
        "training processes on this machine (torch.distributed): each steps workers / processes of the workers "
        "into its own buffer and the processes average gradients, as Baselines' MPI workers did; under torchrun, "
        "torchrun's process count is used instead",
        range=POSITIVE,
    )
    rollout_processes: int | None = _f(
        None,
        "processes the rollout envs step in; 0 = the learner's process (same data either way). Default: one per "
        "worker with several workers and more cores than workers; else the envs split over the cores where each "
        "process gets 4 or more (4 workers' 8 envs on 2 cores: 2), else 0; with overlap_rollouts, one per worker "
        "up to cores - 1",
        range=NON_NEGATIVE,
        resumable=True,
    )
    overlap_rollouts: bool = _f(
        False,
        "rollout processes step the next cycle's episodes while the learner trains (the policy is one cycle old)",
    )
    threads: int | None = _f(
        None,
        "torch CPU threads per training process. Default: chosen each epoch between its share of the cores (with "
        "overlap_rollouts, one fewer) and 1, by timing a cycle's updates with each (a machine that runs anything "
        "else makes threads wait on each other: herkit.runtime.threads)",
        range=POSITIVE,
        resumable=True,
    )
    seed: int = _f(0, "random seed (networks, sampling, env resets)")
    device: str = _f("auto", "learner device: auto | cpu | cuda", choices=DEVICES, resumable=True)
    run_dir: str | None = _f(None, "run directory (default runs/ENV-ALGO-sSEED-TIMESTAMP)", flag="out")
    save_buffer: bool = _f(True, "snapshot the replay buffer with each checkpoint (needed for exact resume)")


@dataclass(frozen=True)
class DemoConfig:
    dataset: str | None = _f(
        None, "demo set to learn from: a Minari dataset path or id, or a Baselines .npz", flag="demos"
    )
    demo_batch: int = _f(128, "demo transitions per update per worker, out of batch_size", range=NON_NEGATIVE)
    q_filter: bool = _f(True, "apply the BC loss only where Q(s, a_demo) > Q(s, pi(s))", baselines="q_filter")
    rl_weight: float = _f(
        1.0, "weight of the RL actor loss (paper 1; Baselines 0.001)", range=NON_NEGATIVE, baselines="prm_loss_weight"
    )
    bc_weight: float = _f(
        1.0,
        "weight of the BC loss, a sum over each worker's demo rows (paper 1; Baselines 0.0078)",
        range=NON_NEGATIVE,
        baselines="aux_loss_weight",
    )
    demo_her: bool = _f(True, "HER-relabel demo samples too (Baselines: yes)")
    demo_normalizer: bool = _f(True, "update the normaliser from the demos before training (Baselines: yes)")
    allow_pickle: bool = _f(False, "allow reading Baselines .npz demos, which need pickle (can run code)")
    record_demos: bool = _f(False, "keep every successful test episode of this run as its demo set (run/demos)")


SECTIONS: dict[str, type] = {
    "env": EnvConfig,
    "her": HerConfig,
    "agent": AgentConfig,
    "train": TrainConfig,
    "demos": DemoConfig,
}

# The fastest setting measured to solve FetchPush (docs/performance.md, time to solve): another
# learner (TQC+HER), bf16 hidden layers (where the device has bf16 kernels: precision auto), and
# half the paper's updates a cycle. Not the paper's recipe; the learner and precision can be
# overridden like any preset value.
_FAST: dict[str, Any] = {"algo": "tqc", "precision": "auto", "batches_per_cycle": 20}

# Named bundles of settings, applied under the config file and the command line.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "fast": _FAST,
    # fast with episodes drawn by the energy the object gained (EBP, Zhao and Tresp 2018): on
    # FetchPickAndPlace 0.9 at a median epoch 22 against fast's 29 (seeds 1-5, fp32), on FetchPush
    # later (14 and 15 against 10 and 10), so a preset of its own rather than part of fast, built on
    # it so that it follows any change to fast.
    "fast-pnp": {**_FAST, "prioritization": "energy"},
}

# Old names: renamed keys map to their new name; the others are converted (or dropped) with a warning.
RENAMED = {
    "fast_obs": "fetch_fast_obs",
    "env_processes": "rollout_processes",
    "overlap": "overlap_rollouts",
    "out": "run_dir",
    "demos": "dataset",
    "env": "env_id",
    "kwargs": "env_kwargs",
}
QUIET_RENAMES = {"out", "demos", "env", "kwargs"}  # these are the flags' names: no warning


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    her: HerConfig = field(default_factory=HerConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    demos: DemoConfig = field(default_factory=DemoConfig)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    @property
    def total_batch_size(self) -> int:
        return self.train.workers * self.train.batch_size

    @property
    def total_demo_batch(self) -> int:
        """Demo rows per learner batch (0 without demos)."""
        return self.train.workers * self.demos.demo_batch if self.demos.dataset else 0

    @property
    def resolved(self) -> bool:
        return not any(getattr(getattr(self, s), n) is AUTO for s, n, _ in field_table())


def field_table() -> list[tuple[str, str, dataclasses.Field[Any]]]:
    """(section, field name, field) for every config field, in display order."""
    return [(s, f.name, f) for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]


def _field_index() -> dict[str, tuple[str, dataclasses.Field[Any]]]:
    return {name: (section, f) for section, name, f in field_table()}


def _base_type(section: str, f: dataclasses.Field[Any]) -> tuple[type, bool]:
    """The field's scalar type and whether None is allowed."""
    hint = typing.get_type_hints(SECTIONS[section])[f.name]
    if typing.get_origin(hint) is dict:
        return dict, False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return next(a for a in typing.get_args(hint) if a is not type(None)), True
    return hint, False


def coerce(name: str, value: Any) -> Any:
    """Convert a value from a file or the command line to the field's type, or raise ConfigError."""
    index = _field_index()
    if name not in index:
        raise ConfigError(f"unknown config key {name!r}")
    section, f = index[name]
    typ, optional = _base_type(section, f)
    if f.metadata["auto"] and (value is AUTO or (isinstance(value, str) and value.lower() == "auto")):
        return AUTO
    if value is None or (isinstance(value, str) and value.lower() in ("none", "null") and optional):
        if optional:
            return None
        raise ConfigError(f"{name} may not be empty")
    if typ is dict:
        return _json_object(name, value)
    try:
        if typ is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "yes", "1", "false", "no", "0"):
                return value.lower() in ("true", "yes", "1")
            raise ValueError
        if typ is int:
            if isinstance(value, str) and "e" in value.lower():  # 1e6; 1.5e0 is not an int, nor is 1e999
                value = float(value)
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(value)
        if typ is float:
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        return str(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {typ.__name__}, got {value!r}") from None


def _json_object(name: str, value: Any) -> dict[str, Any]:
    """A table of plain values: from a file as it is, from the command line as a JSON object."""
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except ValueError as exc:
            raise ConfigError(f"{name} must be a JSON object, e.g. '{{\"key\": 1}}'; got {value!r} ({exc})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{name} must be a table of settings (a JSON object), got {value!r}")
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must hold plain values (numbers, strings, booleans, lists, tables)") from None
    return dict(value)


def load_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML or YAML config file into flat ``{field: value}`` overrides."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    if path.suffix not in (".toml", ".yaml", ".yml"):
        raise ConfigError(f"config file must be .toml, .yaml or .yml: {path}")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text) or {}
    except Exception as exc:  # tomllib.TOMLDecodeError, yaml.YAMLError
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"cannot parse {path}: {first}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table of settings")
    return flatten(data, source=str(path))


def flatten(data: dict[str, Any], source: str = "config") -> dict[str, Any]:
    """Accept flat keys or ``{section: {key: value}}``; return flat keys (dashes allowed)."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        key = key.replace("-", "_")
        if key in SECTIONS and isinstance(value, dict):
            known = {f.name for f in dataclasses.fields(SECTIONS[key])}
            for sub, subvalue in value.items():
                sub = sub.replace("-", "_")
                if sub not in known and sub not in RENAMED and sub not in _CONVERTED and sub != "loss_weights":
                    raise ConfigError(f"{source}: unknown key {sub!r} in section [{key}]")
                flat[sub] = subvalue
        else:
            flat[key] = value
    return flat


def _replay_k_from_prob(value: Any) -> float:
    try:
        p = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"replay_prob must be float, got {value!r}") from None
    if not 0.0 < p <= 1.0:
        raise ConfigError(f"replay_prob must be in (0, 1], got {p} (to switch HER off: --replay-strategy none)")
    return math.inf if p == 1.0 else p / (1.0 - p)


# Old keys converted to new ones: old name -> (new name, converter), or None (dropped).
_CONVERTED: dict[str, tuple[str, typing.Callable[[Any], Any]] | None] = {
    "replay_prob": ("replay_k", _replay_k_from_prob),
    "fused_mlp": None,  # measured no faster per epoch; removed
}
_LOSS_WEIGHT_PRESETS = {"paper": (1.0, 1.0), "baselines": (0.001, 0.0078)}


def _upgrade(overrides: dict[str, Any], quiet: bool) -> dict[str, Any]:
    """Map old key names to new ones (one warning each, unless ``quiet``: a saved config)."""
    out: dict[str, Any] = {}

    def warn(text: str) -> None:
        if not quiet:
            warnings.warn(text, FutureWarning, stacklevel=3)

    for key, value in overrides.items():
        key = key.replace("-", "_")
        if key in RENAMED:
            new = RENAMED[key]
            if key not in QUIET_RENAMES:
                warn(f"{key} is now called {new}")
            key = new
        elif key == "loss_weights":
            if value not in _LOSS_WEIGHT_PRESETS:
                raise ConfigError(f"loss_weights must be one of paper, baselines; got {value!r}")
            rl, bc = _LOSS_WEIGHT_PRESETS[value]
            warn(f"loss_weights is replaced by rl_weight and bc_weight (here {rl} and {bc})")
            out.setdefault("rl_weight", rl)
            out.setdefault("bc_weight", bc)
            continue
        elif key in _CONVERTED:
            rule = _CONVERTED[key]
            if rule is None:
                warn(f"{key} has no effect any more and is ignored")
                continue
            if "replay_k" in overrides:  # a saved config holds both; replay_k is the setting
                continue
            new, convert = rule
            warn(f"{key} is replaced by {new}")
            key, value = new, convert(value)
        if key in ("rl_weight", "bc_weight") and value is None:  # saved before they had defaults
            continue
        out[key] = value
    return out


def make_config(overrides: dict[str, Any] | None = None, quiet: bool = False, saved: bool = False) -> Config:
    """Build a Config from flat overrides over the preset they name (coerced; not yet resolved).
    ``saved``: the overrides are a saved config, which holds every value, so a preset this version
    no longer knows (renamed, removed) applies nothing instead of being an error."""
    overrides = _upgrade(dict(overrides or {}), quiet)
    preset = str(overrides.get("preset", "paper"))
    if preset not in PRESETS and not saved:
        raise ConfigError(f"preset must be one of {', '.join(PRESETS)}; got {preset!r}")
    per_section: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    index = _field_index()
    for name, value in {**PRESETS.get(preset, {}), **overrides}.items():
        if name not in index:
            raise ConfigError(f"unknown config key {name!r} (see `herkit train --print-config`)")
        per_section[index[name][0]][name] = coerce(name, value)
    return Config(**{s: cls(**per_section[s]) for s, cls in SECTIONS.items()})


def require_resolved(agent: AgentConfig) -> None:
    """Learners take resolved settings only: no field may still be ``auto``."""
    if any(getattr(agent, f.name) is AUTO for f in dataclasses.fields(agent)):
        raise ValueError("the learner needs a resolved config (herkit.core.config.resolve)")


def resolve(config: Config, env: EnvSpec | int, bf16_kernels: bool | None = None) -> Config:
    """Fill every AUTO field from the env and the other settings; validate; return a concrete Config.
    ``env``: the env's spec (:func:`herkit.core.envs.probe`), or its horizon alone for an env with Fetch's
    rewards (-1 / 0, no end on success). ``bf16_kernels``: whether the learner's device has bf16 kernels
    (``precision = "auto"`` needs it); None asks this machine about ``train.device``
    (:func:`herkit.core.machine.bf16_kernels`)."""
    if not isinstance(env, EnvSpec):  # a horizon (an int, or numpy's)
        env = EnvSpec(config.env.env_id, 0, 0, 0, 1.0, int(env))
    validate(config)
    a, t = config.agent, config.train
    algo = registry.get(a.algo)
    task = config.env.env_id.split(":")[-1]  # also gymnasium_robotics:FetchReach-v4
    reach, fetch = task.startswith("FetchReach"), paper_task(config.env.env_id)

    def pick(value: Any, default: Any) -> Any:
        return default if value is AUTO else value

    target_update = pick(a.target_update, "cycle" if fetch else "actor_step")
    precision = a.precision
    if precision is AUTO:
        if bf16_kernels is None:
            from herkit.core import machine

            bf16_kernels = machine.bf16_kernels(machine.resolve_device(t.device))
        precision = "bf16-hidden" if bf16_kernels else "fp32"
    gamma = pick(a.gamma, 1.0 - 1.0 / env.horizon)
    per_algo = {name: pick(getattr(a, name), algo.defaults[name].value) for name in registry.PER_ALGO}
    if a.action_l2 is AUTO and not fetch:
        # rounded: a 3-step env's span is 3.0000000000000004, and its penalty should read 0.3
        scale = round(min(1.0, return_span(env.reward_range, env.ends_on_success, gamma) / L2_SPAN), 9)
        per_algo["action_l2"] = per_algo["action_l2"] * scale
    agent = dataclasses.replace(
        a,
        precision=precision,
        gamma=gamma,
        target_update=target_update,
        entropy_in_target=pick(a.entropy_in_target, not (algo.actor == "gaussian" and env.ends_on_success)),
        polyak=pick(a.polyak, 0.995 if fetch and target_update == "actor_step" else 0.95),
        **per_algo,
    )
    train = dataclasses.replace(
        t,
        cycles=pick(t.cycles, 10 if reach else 50),
        workers=pick(t.workers, 4 if fetch and not reach else t.processes),
    )
    resolved = dataclasses.replace(config, agent=agent, train=train)
    assert resolved.resolved, "a field marked auto has no rule in resolve()"
    validate(resolved)
    return resolved


L2_SPAN = 10.0  # off Fetch, Baselines' action penalty is kept where the returns span at least this much


def return_span(reward_range: tuple[float, float], ends_on_success: bool, gamma: float) -> float:
    """How far apart the discounted returns of the best and the worst episode lie, the scale of Q:
    Fetch's rewards of -1 / 0 over 1 / (1 - gamma) = 50 steps give 50; an env whose success pays its
    reward once and ends the episode (PointMaze with continuing_task=False: 0 / 1) gives 1, whatever
    its horizon."""
    low, high = reward_range
    horizon = 1.0 / (1.0 - gamma)
    best = high if ends_on_success else high * horizon
    return abs(best - low * horizon)


def paper_task(env_id: str) -> bool:
    """Whether ``env_id`` is one of the paper's Fetch tasks (Reach, Push, Slide, PickAndPlace), whose
    defaults are the paper's recipe; every other goal env gets the defaults the generality benchmark
    chose (benchmarks/generality.py)."""
    return env_id.split(":")[-1].startswith("Fetch")


def validate(config: Config) -> None:
    """Reject invalid settings before any work starts (one ConfigError per mistake)."""
    for section, name, f in field_table():
        value = getattr(getattr(config, section), name)
        if value is AUTO or value is None:
            continue
        choices = f.metadata["choices"]
        if choices and value not in choices:
            named = (*choices, "auto") if f.metadata["auto"] else choices  # auto is a value of these too
            raise ConfigError(f"{name} must be one of {', '.join(named)}; got {value!r}")
        if isinstance(value, float) and not math.isfinite(value) and name != "replay_k":
            raise ConfigError(f"{name} must be finite, got {value}")
        allowed = f.metadata["range"]
        if allowed and not isinstance(value, bool):
            ok = {
                POSITIVE: value > 0,
                NON_NEGATIVE: value >= 0,
                UNIT: 0.0 <= value <= 1.0,
                UNIT_OPEN: 0.0 <= value < 1.0,
            }[allowed]
            if not ok:
                raise ConfigError(f"{name} must be {allowed}, got {value}")
    t, a, d = config.train, config.agent, config.demos
    if t.workers is not AUTO and t.workers % t.processes:
        raise ConfigError(f"workers ({t.workers}) must split evenly over processes ({t.processes})")
    if t.overlap_rollouts and t.rollout_processes == 0:
        raise ConfigError(
            "overlap_rollouts steps the envs in rollout processes while the learner trains; "
            "rollout_processes must be > 0"
        )
    algo = registry.get(a.algo)
    if a.n_critics is not AUTO and algo.critics is not None and a.n_critics not in algo.critics:
        allowed = " or ".join(map(str, algo.critics))
        raise ConfigError(f"n_critics must be {allowed} for {a.algo}, got {a.n_critics}")
    noise_dims(a)  # raises on a malformed list
    if config.her.n_step > 1 and not algo.n_step:
        raise ConfigError(f"n_step > 1: {a.algo} computes one-step targets only (see herkit.core.registry.Algo.n_step)")
    if a.update_order not in algo.update_orders:
        raise ConfigError(
            f"update_order {a.update_order}: {a.algo} implements {', '.join(algo.update_orders)} only "
            "(see herkit.core.registry.Algo.update_orders)"
        )
    problem = algo.check(a) if algo.check is not None else None
    if problem:
        raise ConfigError(problem)
    if d.dataset and d.demo_batch >= t.batch_size:
        raise ConfigError(f"demo_batch ({d.demo_batch}) must be smaller than batch_size ({t.batch_size})")
    if d.dataset and d.demo_batch == 0:
        raise ConfigError("demo_batch must be > 0 when training with --demos")


def noise_dims(agent: AgentConfig) -> tuple[int, ...] | None:
    """The action dimensions ``target_noise_dims`` names, or None for all of them."""
    text = str(agent.target_noise_dims).replace(" ", "")
    if text == "all":
        return None
    try:
        dims = tuple(int(part) for part in text.split(","))
    except ValueError:
        dims = ()
    if not dims or min(dims) < 0 or len(set(dims)) != len(dims):
        raise ConfigError(
            f"target_noise_dims must be all or distinct action indices such as 0,1,2; got {agent.target_noise_dims!r}"
        )
    return dims


def describe(config: Config) -> str:
    """The config as TOML, with each field's explanation (and its Baselines name) as a comment."""
    lines = ["# herkit config (defaults < preset < config file < command line)"]
    for section, cls in SECTIONS.items():
        lines.append(f"\n[{section}]")
        for f in dataclasses.fields(cls):
            value = getattr(getattr(config, section), f.name)
            setting = f"{f.name} = {toml_value(value)}"
            meta = f.metadata
            notes = [meta["help"]]
            if f.name in registry.PER_ALGO and config.agent.algo in registry.names():
                default = registry.get(config.agent.algo).defaults[f.name]
                notes.append(f"{config.agent.algo}'s default: {toml_value(default.value)}, {default.why}")
                if f.name == "action_l2" and default.value and not paper_task(config.env.env_id):
                    notes.append(L2_OFF_FETCH)
            elif meta["auto"]:
                notes.append(f"{'default' if f.default is AUTO else 'auto'}: {meta['auto']}")
            if meta["baselines"]:
                notes.append(f"Baselines: {meta['baselines']}")
            lines.append(f"{setting:<34} # {'; '.join(notes)}")
        if section == "her":
            lines.append(f"{'# replay_prob = ' + repr(round(config.her.replay_prob, 6)):<34} # derived from replay_k")
    return "\n".join(lines)


def toml_value(value: Any) -> str:
    """``value`` as TOML source (tables inline), as describe() and sweep configs write it."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if value is AUTO:
        return '"auto"'
    if value is None:
        return '"none"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: quotes and backslashes escaped
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    return repr(value)


def resumable_fields() -> set[str]:
    """Settings ``--resume`` may change (they do not change what is learned)."""
    return {name for _, name, f in field_table() if f.metadata["resumable"]}


def flat(config: Config) -> dict[str, Any]:
    """Every field of ``config`` as flat ``{name: value}`` overrides."""
    return {k: v for section in config.to_dict().values() for k, v in section.items()}


def as_argv(overrides: dict[str, Any]) -> list[str]:
    """Flat overrides as ``herkit train`` flags (what a relaunch as several ranks passes on)."""
    index = _field_index()
    argv: list[str] = []
    for name, value in _upgrade(dict(overrides), quiet=True).items():
        if value is AUTO:  # the default anyway
            continue
        flag = "--" + (index[name][1].metadata.get("flag") or name.replace("_", "-"))
        if isinstance(value, bool):
            argv.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, dict):
            argv += [flag, json.dumps(value)]
        else:
            argv += [flag, "none" if value is None else str(value)]
    return argv


# What a run saved before a setting existed computed with: a saved config without the key meant this.
SAVED_BEFORE: dict[str, Any] = {"entropy_in_target": True}


def from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a Config saved with :meth:`Config.to_dict` (checkpoint, run dir), old key names included;
    a setting added since it was saved takes the value it had then (:data:`SAVED_BEFORE`)."""
    return make_config({**SAVED_BEFORE, **flatten(data)}, quiet=True, saved=True)
