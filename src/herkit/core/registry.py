"""The learners' registry: one entry per algorithm, and the only place that knows their names.

An entry says everything algorithm-specific: the learner class, the policy network it trains
(deterministic or tanh-Gaussian), how training rollouts explore, its values of the agent settings
left ``auto`` (each with its reason, which ``--print-config`` prints), the metrics its update
returns beyond every learner's, and the settings it cannot take. The config resolves and checks
settings through it, the trainer builds the learner and the exploration from it, the CLI's first
line and ``--help`` read it; nothing else compares an algorithm's name.

The built-in learners are named by import path and loaded on first use, so that this module (and
:mod:`herkit.core.config`, which reads it) stays free of torch. A learner of your own is a class
(usually a subclass of :class:`herkit.agents.base.LearnerBase`) registered with :func:`register`;
``herkit.train(..., algo="mine")``, sweeps and resume then take it like any other.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from herkit.core.errors import HerkitError

ACTOR_KINDS = ("deterministic", "gaussian")
EXPLORATIONS = ("noise", "sample")
# The agent settings whose default depends on the algorithm: every entry gives each one a value.
PER_ALGO = ("n_critics", "target_noise", "policy_delay", "action_l2", "clip_return")


class RegistryError(HerkitError, ValueError):
    """A malformed entry, or a name registered twice."""


@dataclass(frozen=True)
class Default:
    """An algorithm's value for an ``auto`` setting, and why."""

    value: Any
    why: str


# The orders of a deterministic learner's critic and actor steps (AgentConfig.update_order): the TD3
# paper's and SB3's | Baselines'.
UPDATE_ORDERS = ("critic_first", "gradients_first")


@dataclass(frozen=True)
class Algo:
    """What herkit needs to know of one learning algorithm."""

    name: str  # the value of --algo
    title: str  # as the run's first line names it: "TD3" in "TD3+HER on FetchPush-v4"
    summary: str  # one phrase for --help
    learner: str | type  # the learner class, or "module:Class" to import on first use
    defaults: Mapping[str, Default]  # a Default for every setting in PER_ALGO
    actor: str = "deterministic"  # the policy network: deterministic (DDPG-style) | gaussian (tanh-Gaussian)
    exploration: str = "noise"  # training rollouts: noise (Baselines' Gaussian + random actions) | sample (pi's own)
    metrics: tuple[str, ...] = ()  # keys its update returns beyond loss/critic, q/mean, loss/actor; logged per epoch
    rank_equal: tuple[str, ...] = ()  # of ``metrics``, those equal on every rank (not averaged over ranks)
    critics: tuple[int, ...] | None = None  # the n_critics it takes (None: any positive number)
    check: Callable[[Any], str | None] | None = None  # further checks of an AgentConfig: a message or None
    n_step: bool = False  # its update reads TensorBatch.window: multi-step targets (her.n_step > 1)
    update_orders: tuple[str, ...] = UPDATE_ORDERS[:1]  # the update_order values its update implements

    def __post_init__(self) -> None:
        missing = [name for name in PER_ALGO if name not in self.defaults]
        if missing:
            raise RegistryError(f"algo {self.name!r} gives no default for {', '.join(missing)}")
        if self.actor not in ACTOR_KINDS:
            raise RegistryError(f"algo {self.name!r}: actor must be one of {', '.join(ACTOR_KINDS)}")
        if self.exploration not in EXPLORATIONS:
            raise RegistryError(f"algo {self.name!r}: exploration must be one of {', '.join(EXPLORATIONS)}")

    def learner_class(self) -> type:
        if not isinstance(self.learner, str):
            return self.learner
        module, _, name = self.learner.partition(":")
        return getattr(importlib.import_module(module), name)  # type: ignore[no-any-return]


_REGISTRY: dict[str, Algo] = {}


def register(algo: Algo, replace: bool = False) -> Algo:
    """Add an algorithm (``replace``: overwrite an entry of the same name, e.g. on a module reload)."""
    if algo.name in _REGISTRY and not replace:
        raise RegistryError(f"algo {algo.name!r} is already registered")
    _REGISTRY[algo.name] = algo
    return algo


def get(name: str) -> Algo:
    """The entry of ``name``; raises ConfigError naming the registered ones."""
    if name not in _REGISTRY:
        from herkit.core.config import ConfigError

        raise ConfigError(f"algo must be one of {', '.join(_REGISTRY)}; got {name!r}")
    return _REGISTRY[name]


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


# Settings beyond PER_ALGO that change what an algorithm computes, named in a run's first line when set.
VARIATIONS = ("target_noise_dims", "update_order")


def departures(agent: Any) -> list[str]:
    """What a resolved AgentConfig changes of its algorithm as registered, as a run's first line names
    it: ["n_critics 1"] for TD3 with one critic, [] for TD3 as registered."""
    algo = get(agent.algo)
    defaults = {f.name: f.default for f in dataclasses.fields(agent)}
    changed = [name for name in PER_ALGO if getattr(agent, name) != algo.defaults[name].value]
    changed += [name for name in VARIATIONS if getattr(agent, name) != defaults[name]]
    named = [f"{name} {getattr(agent, name)}" for name in changed]
    if algo.actor == "gaussian" and agent.entropy_in_target is False:  # SAC-Lite's target
        named.append("no entropy in the target")
    if algo.actor == "gaussian" and agent.squash_correction != defaults["squash_correction"]:
        named.append(f"squash_correction {agent.squash_correction}")
    return named


def _tqc_quantiles(agent: Any) -> str | None:
    if agent.drop_quantiles >= agent.n_quantiles:
        return f"drop_quantiles ({agent.drop_quantiles}) must be smaller than n_quantiles ({agent.n_quantiles})"
    return None


_BASELINES_L2 = Default(1.0, "Baselines' action penalty: keeps a deterministic actor off the action bounds")
_BASELINES_CLIP = Default(True, "Baselines: targets clipped to the discounted range of the sparse rewards")
_SOFT_L2 = Default(0.0, "the entropy term keeps the actions from saturating")
_SOFT_CLIP = Default(False, "the soft value adds an entropy bonus of either sign, so the rewards' range is not its")

register(
    Algo(
        "ddpg", "DDPG", "TD3's learner with one critic, no target smoothing, no delay (Baselines' HER)",
        "herkit.agents.td3:DeterministicLearner",
        defaults={
            "n_critics": Default(1, "DDPG: one critic"),
            "target_noise": Default(0.0, "DDPG: no target-policy smoothing"),
            "policy_delay": Default(1, "DDPG: an actor step at every critic step"),
            "action_l2": _BASELINES_L2,
            "clip_return": _BASELINES_CLIP,
        },
        critics=(1, 2), n_step=True, update_orders=UPDATE_ORDERS,
    )
)  # fmt: skip
register(
    Algo(
        "td3", "TD3", "twin critics, target-policy smoothing, delayed actor (Fujimoto et al.; the paper's learner)",
        "herkit.agents.td3:DeterministicLearner",
        defaults={
            "n_critics": Default(2, "TD3: the min of twin critics in the target"),
            "target_noise": Default(0.2, "TD3: target-policy smoothing, N(0, 0.2) x max_action"),
            "policy_delay": Default(2, "TD3: one actor step per two critic steps"),
            "action_l2": _BASELINES_L2,
            "clip_return": _BASELINES_CLIP,
        },
        critics=(1, 2), n_step=True, update_orders=UPDATE_ORDERS,
    )
)  # fmt: skip
_SOFT = {"target_noise": Default(0.0, "explores and smooths by its own entropy"),
         "policy_delay": Default(1, "SAC: an actor step at every critic step"),
         "action_l2": _SOFT_L2, "clip_return": _SOFT_CLIP}  # fmt: skip
register(
    Algo(
        "sac", "SAC", "soft actor-critic, a tanh-Gaussian actor with a learned temperature (Haarnoja et al.)",
        "herkit.agents.sac:SACLearner",
        defaults={"n_critics": Default(2, "SAC: the min of two critics"), **_SOFT},
        actor="gaussian", exploration="sample", metrics=("ent/alpha", "ent/entropy"), rank_equal=("ent/alpha",),
        critics=(1, 2), n_step=True,
    )
)  # fmt: skip
register(
    Algo(
        "tqc", "TQC", "SAC with truncated quantile critics (Kuznetsov et al.)",
        "herkit.agents.sac:TQCLearner",
        defaults={"n_critics": Default(2, "TQC: two critics' quantiles pooled"), **_SOFT},
        actor="gaussian", exploration="sample", metrics=("ent/alpha", "ent/entropy"), rank_equal=("ent/alpha",),
        check=_tqc_quantiles, n_step=True,
    )
)  # fmt: skip


__all__ = ["Algo", "Default", "RegistryError", "departures", "get", "names", "register"]
