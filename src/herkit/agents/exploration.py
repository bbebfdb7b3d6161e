"""How a learner's policy explores in training rollouts: Baselines' noise around a deterministic action
(DDPG, TD3), or samples of the policy's own distribution (SAC, TQC). A registry entry names one."""

from __future__ import annotations

from collections.abc import Callable, Sequence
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


def explore_per_env(policy: Any, exploration: Exploration | PolicySampling, seeds: Sequence[int]) -> ActFn:
    """An act function that explores each env (row) on its own: its own random stream (``seeds``, one
    per env) and its own one-row forward pass, noise included.

    The overlapped collection explores with it in each rollout process, so that an env's episode is
    the same however many processes share the envs: one stream per process would change the draws
    with the split, and a batched forward pass can differ in its last bit with the batch size."""
    streams = [np.random.default_rng(int(s)) for s in seeds]
    per_env = [behaviour(policy, exploration, rng) for rng in streams]

    def act(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        if obs.shape[0] != len(streams):
            raise ValueError(f"explore_per_env has {len(streams)} envs, the step has {obs.shape[0]} rows")
        rows = []
        for i, ((fn, noise), rng) in enumerate(zip(per_env, streams, strict=True)):
            a = fn(obs[i : i + 1], goal[i : i + 1])
            rows.append(noise(a, rng) if noise is not None else a)
        return np.concatenate(rows)

    return act


def make_exploration(kind: str, noise_eps: float, random_eps: float, max_action: float) -> Exploration | PolicySampling:
    """The exploration a registry entry names: ``noise`` (Baselines') or ``sample`` (the policy's own)."""
    if kind == "sample":
        return PolicySampling()
    return Exploration(noise_eps, random_eps, max_action)
