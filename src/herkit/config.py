"""Configuration: frozen dataclasses, one docstring-like help line per field.

The defaults are the paper's recipe (its section VI) with OpenAI Baselines' HER
semantics. A few defaults depend on the env or the algorithm (gamma from the
horizon, 10 cycles on FetchReach, the TD3 switches); they are ``None`` here and
filled in by :func:`resolve`, so a saved config always holds concrete values.

Every field becomes a ``herkit train`` flag (``--batch-size``) and a key of a
TOML / YAML config file (flat, or under ``[env]``, ``[her]``, ``[agent]``,
``[train]``). Precedence: defaults < config file < command line.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ALGOS = ("ddpg", "td3")
REPLAY_STRATEGIES = ("future", "final", "episode", "none")
DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "bf16")
TARGET_UPDATES = ("cycle", "actor_step")
BUFFER_OVERWRITES = ("fifo", "random")
LOSS_WEIGHTS = ("paper", "baselines")
# (rl_weight, bc_weight) of each preset: the paper adds the losses with equal weight;
# Baselines (Nair et al.'s variant) used 0.001 x RL + 0.0078 x BC.
LOSS_WEIGHT_PRESETS = {"paper": (1.0, 1.0), "baselines": (0.001, 0.0078)}


class ConfigError(ValueError):
    """A user-facing configuration mistake (printed as one line, exit status 2)."""


def _f(default: Any, help: str, flag: str | None = None, choices: tuple[str, ...] | None = None) -> Any:
    return field(default=default, metadata={"help": help, "flag": flag, "choices": choices})


@dataclass(frozen=True)
class EnvConfig:
    env_id: str = _f(
        "FetchReach-v4", "Gymnasium goal-env id (Fetch v4 tasks or any env with the goal-env API)", flag="env"
    )
    fast_obs: bool = _f(True, "Fetch: observations by cached indices, bitwise equal to the env's own, faster steps")


@dataclass(frozen=True)
class HerConfig:
    replay_strategy: str = _f(
        "future", "HER goal relabelling: future | final | episode | none", choices=REPLAY_STRATEGIES
    )
    replay_k: float = _f(4.0, "relabelled-to-real ratio k; replay probability = 1 - 1/(1+k); 0 switches HER off")
    replay_prob: float | None = _f(None, "probability a sampled transition is relabelled (default: from replay_k)")


@dataclass(frozen=True)
class AgentConfig:
    algo: str = _f("td3", "ddpg | td3 (DDPG = same learner, one critic, no smoothing, no delay)", choices=ALGOS)
    hidden_size: int = _f(256, "units per hidden layer of actor and critic")
    hidden_layers: int = _f(3, "hidden layers of actor and critic (ReLU)")
    actor_lr: float = _f(1e-3, "Adam learning rate of the actor")
    critic_lr: float = _f(1e-3, "Adam learning rate of the critic(s)")
    gamma: float | None = _f(None, "discount (default 1 - 1/T, T the episode length: 0.98 on Fetch)")
    polyak: float = _f(0.95, "target <- polyak * target + (1 - polyak) * online")
    action_l2: float = _f(1.0, "weight of the L2 penalty on (action / max_action) in the actor loss")
    clip_obs: float = _f(200.0, "raw observations and goals are clipped to [-clip_obs, clip_obs]")
    clip_norm: float = _f(5.0, "normalised inputs are clipped to [-clip_norm, clip_norm]")
    norm_eps: float = _f(0.01, "normaliser std floor: std = sqrt(max(eps^2, var))")
    clip_return: bool = _f(True, "clip critic targets to [-1/(1-gamma), 0] (Fetch rewards are in {-1, 0})")
    n_critics: int | None = _f(None, "critics; target uses their min (default: td3 2, ddpg 1)")
    target_noise: float | None = _f(None, "std of target-policy smoothing noise (default: td3 0.2, ddpg 0)")
    target_noise_clip: float = _f(0.5, "smoothing noise is clipped to [-c, c]")
    policy_delay: int | None = _f(None, "critic updates per actor update (default: td3 2, ddpg 1)")
    target_update: str = _f(
        "cycle",
        "when target nets move: cycle (Baselines: once after each cycle's batches) | actor_step (TD3 paper)",
        choices=TARGET_UPDATES,
    )
    precision: str = _f(
        "fp32", "learner matmul precision: fp32 | bf16 (autocast; fp32 weights, losses)", choices=PRECISIONS
    )
    fused_mlp: bool = _f(
        False,
        "CPU bf16: learner MLPs as oneDNN fused linear+ReLU with a hand-written backward (bitwise the "
        "autocast maths; faster updates on one thread at batch 1024, no faster per epoch here: README)",
    )


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = _f(50, "training epochs")
    stop_at_success: float | None = _f(
        None, "stop after the first epoch whose test success rate reaches this (e.g. 0.9); default: all epochs"
    )
    cycles: int | None = _f(None, "cycles per epoch (default 50; 10 on FetchReach, as in Baselines)")
    rollouts_per_worker: int = _f(2, "training episodes per worker per cycle")
    batches_per_cycle: int = _f(40, "gradient updates per cycle")
    batch_size: int = _f(256, "transitions per update per worker (the learner uses workers x batch_size)")
    buffer_size: int = _f(1_000_000, "replay capacity in transitions")
    buffer_overwrite: str = _f(
        "fifo", "when full: fifo (oldest episode first) | random (Baselines: random episode)", choices=BUFFER_OVERWRITES
    )
    test_rollouts: int = _f(10, "deterministic test episodes per worker per epoch")
    random_eps: float = _f(0.3, "probability of a uniformly random action in training rollouts")
    noise_eps: float = _f(0.2, "std of Gaussian action noise (x max_action) in training rollouts")
    workers: int = _f(1, "paper's MPI workers: N x episodes per cycle, N x test episodes, batch N x batch_size")
    overlap: bool = _f(
        False, "worker processes step the next cycle's episodes while the learner trains (policy one cycle old)"
    )
    env_processes: int | None = _f(
        None,
        "processes the rollout envs step in; 0 = the learner's process (same data either way). Default: one per "
        "worker with several workers and more cores than workers, else 0; with overlap, one per worker up to "
        "cores - 1",
    )
    processes: int = _f(
        1,
        "training processes on this machine (torch.distributed): each steps workers / processes of the workers "
        "into its own buffer and the processes average gradients, as Baselines' MPI workers did; under torchrun, "
        "torchrun's process count is used instead",
    )
    seed: int = _f(0, "random seed (networks, sampling, env resets)")
    device: str = _f("auto", "learner device: auto | cpu | cuda", choices=DEVICES)
    threads: int | None = _f(
        None, "torch CPU threads per learner (default: its share of the cores; with overlap, one fewer)"
    )
    out: str | None = _f(None, "run directory (default runs/ENV-ALGO-sSEED-TIMESTAMP)")
    save_buffer: bool = _f(True, "snapshot the replay buffer with each checkpoint (needed for exact resume)")


@dataclass(frozen=True)
class DemoConfig:
    demos: str | None = _f(None, "demo set to learn from: a Minari dataset path or id, or a Baselines .npz")
    demo_batch: int = _f(128, "demo transitions per update per worker, out of batch_size")
    q_filter: bool = _f(True, "apply the BC loss only where Q(s, a_demo) > Q(s, pi(s))")
    loss_weights: str = _f(
        "paper", "preset for rl_weight / bc_weight: paper (1, 1) | baselines (0.001, 0.0078)", choices=LOSS_WEIGHTS
    )
    bc_weight: float | None = _f(None, "weight of the BC loss in the actor loss (default: from loss_weights)")
    rl_weight: float | None = _f(None, "weight of the RL actor loss (default: from loss_weights)")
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
        return self.train.workers * self.demos.demo_batch if self.demos.demos else 0


def field_table() -> list[tuple[str, str, dataclasses.Field[Any]]]:
    """(section, field name, field) for every config field, in display order."""
    return [(s, f.name, f) for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]


def _field_index() -> dict[str, tuple[str, dataclasses.Field[Any]]]:
    return {name: (section, f) for section, name, f in field_table()}


def _base_type(f: dataclasses.Field[Any]) -> tuple[type, bool]:
    """The field's scalar type and whether None is allowed."""
    hints = typing.get_type_hints(SECTIONS[_section_of(f)])
    hint = hints[f.name]
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return next(a for a in args if a is not type(None)), True
    return hint, False


def _section_of(f: dataclasses.Field[Any]) -> str:
    for section, cls in SECTIONS.items():
        if f.name in {g.name for g in dataclasses.fields(cls)}:
            return section
    raise KeyError(f.name)


def coerce(name: str, value: Any) -> Any:
    """Convert a value from a file or the command line to the field's type, or raise ConfigError."""
    index = _field_index()
    if name not in index:
        raise ConfigError(f"unknown config key {name!r}")
    _, f = index[name]
    typ, optional = _base_type(f)
    if value is None or (isinstance(value, str) and value.lower() in ("none", "null") and optional):
        if optional:
            return None
        raise ConfigError(f"{name} may not be empty")
    try:
        if typ is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "yes", "1", "false", "no", "0"):
                return value.lower() in ("true", "yes", "1")
            raise ValueError
        if typ is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(float(value)) if isinstance(value, str) and "e" in value.lower() else int(value)
        if typ is float:
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        return str(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {typ.__name__}, got {value!r}") from None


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
            for sub, subvalue in value.items():
                sub = sub.replace("-", "_")
                known = {f.name for f in dataclasses.fields(SECTIONS[key])}
                if sub not in known:
                    raise ConfigError(f"{source}: unknown key {sub!r} in section [{key}]")
                flat[sub] = subvalue
        else:
            flat[key] = value
    return flat


def make_config(overrides: dict[str, Any] | None = None) -> Config:
    """Build a Config from flat overrides (coerced, not yet resolved or validated)."""
    per_section: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    index = _field_index()
    for name, value in (overrides or {}).items():
        name = name.replace("-", "_")
        if name not in index:
            raise ConfigError(f"unknown config key {name!r} (see `herkit train --print-config`)")
        per_section[index[name][0]][name] = coerce(name, value)
    return Config(**{s: cls(**per_section[s]) for s, cls in SECTIONS.items()})


def resolve(config: Config, horizon: int) -> Config:
    """Fill the env- and algorithm-dependent defaults; validate; return a concrete Config."""
    validate(config)
    td3 = config.agent.algo == "td3"
    agent = dataclasses.replace(
        config.agent,
        gamma=config.agent.gamma if config.agent.gamma is not None else 1.0 - 1.0 / horizon,
        n_critics=config.agent.n_critics if config.agent.n_critics is not None else (2 if td3 else 1),
        target_noise=config.agent.target_noise if config.agent.target_noise is not None else (0.2 if td3 else 0.0),
        policy_delay=config.agent.policy_delay if config.agent.policy_delay is not None else (2 if td3 else 1),
    )
    her = config.her
    if her.replay_prob is None:
        prob = 0.0 if her.replay_strategy == "none" else 1.0 - 1.0 / (1.0 + her.replay_k)
        her = dataclasses.replace(her, replay_prob=prob)
    cycles = config.train.cycles
    if cycles is None:
        cycles = 10 if config.env.env_id.startswith("FetchReach") else 50
    train = dataclasses.replace(config.train, cycles=cycles)
    rl_weight, bc_weight = LOSS_WEIGHT_PRESETS[config.demos.loss_weights]
    demos = dataclasses.replace(
        config.demos,
        rl_weight=config.demos.rl_weight if config.demos.rl_weight is not None else rl_weight,
        bc_weight=config.demos.bc_weight if config.demos.bc_weight is not None else bc_weight,
    )
    resolved = Config(env=config.env, her=her, agent=agent, train=train, demos=demos)
    validate(resolved)
    return resolved


def validate(config: Config) -> None:
    """Reject invalid settings before any work starts (one ConfigError per mistake)."""
    for section, name, f in field_table():
        value = getattr(getattr(config, section), name)
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{name} must be finite, got {value}")

    def positive(name: str, value: float | None, allow_zero: bool = False) -> None:
        if value is None:
            return
        if value < 0 or (value == 0 and not allow_zero):
            raise ConfigError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")

    def unit(name: str, value: float | None, closed_high: bool = True) -> None:
        if value is None:
            return
        if not (0.0 <= value <= 1.0) or (not closed_high and value == 1.0):
            raise ConfigError(f"{name} must be in [0, 1{']' if closed_high else ')'}, got {value}")

    t, a, h = config.train, config.agent, config.her
    for name in ("batch_size", "batches_per_cycle", "buffer_size", "rollouts_per_worker", "workers", "processes"):
        positive(name, getattr(t, name))
    if t.workers % t.processes:
        raise ConfigError(f"workers ({t.workers}) must split evenly over processes ({t.processes})")
    positive("epochs", t.epochs, allow_zero=True)
    positive("cycles", t.cycles)
    positive("test_rollouts", t.test_rollouts, allow_zero=True)
    positive("threads", t.threads)
    positive("env_processes", t.env_processes, allow_zero=True)
    if t.overlap and t.env_processes == 0:
        raise ConfigError(
            "overlap steps the envs in worker processes while the learner trains; env_processes must be > 0"
        )
    positive("hidden_size", a.hidden_size)
    positive("hidden_layers", a.hidden_layers)
    positive("actor_lr", a.actor_lr)
    positive("critic_lr", a.critic_lr)
    positive("clip_obs", a.clip_obs)
    positive("clip_norm", a.clip_norm)
    positive("norm_eps", a.norm_eps)
    positive("action_l2", a.action_l2, allow_zero=True)
    positive("target_noise", a.target_noise, allow_zero=True)
    positive("target_noise_clip", a.target_noise_clip, allow_zero=True)
    positive("replay_k", h.replay_k, allow_zero=True)
    positive("policy_delay", a.policy_delay)
    if a.n_critics is not None and a.n_critics not in (1, 2):
        raise ConfigError(f"n_critics must be 1 or 2, got {a.n_critics}")
    unit("gamma", a.gamma, closed_high=False)
    unit("polyak", a.polyak)
    unit("replay_prob", h.replay_prob)
    unit("random_eps", t.random_eps)
    unit("stop_at_success", t.stop_at_success)
    d = config.demos
    positive("demo_batch", d.demo_batch, allow_zero=True)
    positive("bc_weight", d.bc_weight, allow_zero=True)
    positive("rl_weight", d.rl_weight, allow_zero=True)
    if d.demos and d.demo_batch >= t.batch_size:
        raise ConfigError(f"demo_batch ({d.demo_batch}) must be smaller than batch_size ({t.batch_size})")
    if d.demos and d.demo_batch == 0:
        raise ConfigError("demo_batch must be > 0 when training with --demos")
    positive("noise_eps", t.noise_eps, allow_zero=True)


def describe(config: Config) -> str:
    """The resolved config as TOML, with each field's one-line explanation as a comment."""
    lines = ["# herkit config (defaults < config file < command line)"]
    for section, cls in SECTIONS.items():
        lines.append(f"\n[{section}]")
        for f in dataclasses.fields(cls):
            value = getattr(getattr(config, section), f.name)
            setting = f"{f.name} = {_toml_value(value)}"
            lines.append(f"{setting:<34} # {f.metadata['help']}")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if value is None:
        return '"none"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a Config saved with :meth:`Config.to_dict` (checkpoint, run dir)."""
    return make_config(flatten(data))
