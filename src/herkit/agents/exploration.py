"""How a learner's policy explores in training rollouts: Baselines' noise around a deterministic action
(DDPG, TD3), or samples of the policy's own distribution (SAC, TQC). A registry entry names one."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

ActFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Exploration:
    """Baselines' behaviour policy: Gaussian noise, then a random action with prob random_eps."""

    noise_eps: float
    random_eps: float
    max_action: float

    def __call__(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        noisy = action + self.noise_eps * self.max_action * rng.standard_normal(action.shape)
        noisy = np.clip(noisy, -self.max_action, self.max_action)
        random_action = rng.uniform(-self.max_action, self.max_action, action.shape)
        take_random = np.less(rng.random(action.shape[0]), self.random_eps)
        return np.where(take_random[:, None], random_action, noisy).astype(np.float32)


@dataclass(frozen=True)
class PolicySampling:
    """SAC's and TQC's behaviour policy: actions sampled from the policy itself (no added noise)."""


def behaviour(
    policy: Any, exploration: Exploration | PolicySampling, rng: np.random.Generator
) -> tuple[ActFn, Exploration | None]:
    """The act function and the noise (if any) that explore with ``policy``: its deterministic action
    plus Baselines' noise (DDPG, TD3), or a sample of its own distribution drawn from ``rng`` (SAC, TQC)."""
    if isinstance(exploration, PolicySampling):
        return (lambda obs, goal: policy.sample(obs, goal, rng)), None
    return policy.act, exploration


def make_exploration(kind: str, noise_eps: float, random_eps: float, max_action: float) -> Exploration | PolicySampling:
    """The exploration a registry entry names: ``noise`` (Baselines') or ``sample`` (the policy's own)."""
    if kind == "sample":
        return PolicySampling()
    return Exploration(noise_eps, random_eps, max_action)
