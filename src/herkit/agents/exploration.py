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

    def __call__(self, action: np.ndarray, rng: Rng) -> np.ndarray:
        noisy = action + self.noise_eps * self.max_action * rng.standard_normal(action.shape)
        noisy = np.clip(noisy, -self.max_action, self.max_action)
        random_action = rng.uniform(-self.max_action, self.max_action, action.shape)
        take_random = np.less(rng.random(action.shape[0]), self.random_eps)
        return np.where(take_random[:, None], random_action, noisy).astype(np.float32)


class RowStreams:
    """Random draws row by row, row i from stream i: the three draws exploration makes
    (``standard_normal``, ``uniform``, ``random``), each asked for with one row per stream."""

    def __init__(self, streams: Sequence[np.random.Generator]) -> None:
        self.streams = list(streams)

    def _rest(self, shape: int | tuple[int, ...]) -> tuple[int, ...]:
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        if not shape or shape[0] != len(self.streams):
            raise ValueError(f"{len(self.streams)} row streams asked for shape {shape}: one row per stream")
        return shape[1:]

    def standard_normal(self, shape: int | tuple[int, ...]) -> np.ndarray:
        rest = self._rest(shape)
        return np.stack([g.standard_normal(rest) for g in self.streams])

    def uniform(self, low: float, high: float, shape: int | tuple[int, ...]) -> np.ndarray:
        rest = self._rest(shape)
        return np.stack([g.uniform(low, high, rest) for g in self.streams])

    def random(self, shape: int | tuple[int, ...]) -> np.ndarray:
        rest = self._rest(shape)
        return np.stack([g.random(rest) for g in self.streams])


Rng = np.random.Generator | RowStreams  # what exploration draws from


@dataclass(frozen=True)
class PolicySampling:
    """SAC's and TQC's behaviour policy: actions sampled from the policy itself (no added noise)."""


def behaviour(policy: Any, exploration: Exploration | PolicySampling, rng: Rng) -> tuple[ActFn, Exploration | None]:
    """The act function and the noise (if any) that explore with ``policy``: its deterministic action
    plus Baselines' noise (DDPG, TD3), or a sample of its own distribution drawn from ``rng`` (SAC, TQC)."""
    if isinstance(exploration, PolicySampling):
        return (lambda obs, goal: policy.sample(obs, goal, rng)), None
    return policy.act, exploration


def explore_rows(
    policy: Any, exploration: Exploration | PolicySampling, seeds: Sequence[int], first: int, total: int
) -> ActFn:
    """An act function for the envs ``first`` .. ``first + len(seeds) - 1`` of a pool of ``total``:
    each env explores with its own random stream (``seeds``, one per env), and the policy runs on a
    batch of the whole pool's shape, these envs' rows in their places and zeros in the others'.

    The overlapped collection explores with it in each rollout process, so that an env's episode is
    the same however many processes share the envs: one stream per process would change the draws
    with the split, and a forward pass of another batch size can differ in its last bit (1.2e-7
    here); a row's result does not depend on the other rows' values."""
    n = len(seeds)
    if not 0 <= first <= total - n:
        raise ValueError(f"envs {first}..{first + n - 1} are not in a pool of {total}")
    streams = [np.random.default_rng(0) for _ in range(total)]  # the other rows' draws are dropped
    streams[first : first + n] = [np.random.default_rng(int(s)) for s in seeds]
    rng = RowStreams(streams)
    act, noise = behaviour(policy, exploration, rng)

    def explore(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        if obs.shape[0] != n:
            raise ValueError(f"explore_rows has {n} envs, the step has {obs.shape[0]} rows")
        whole_obs, whole_goal = (np.zeros((total, *x.shape[1:]), x.dtype) for x in (obs, goal))
        whole_obs[first : first + n], whole_goal[first : first + n] = obs, goal
        a = act(whole_obs, whole_goal)
        return (noise(a, rng) if noise is not None else a)[first : first + n]

    return explore


def make_exploration(kind: str, noise_eps: float, random_eps: float, max_action: float) -> Exploration | PolicySampling:
    """The exploration a registry entry names: ``noise`` (Baselines') or ``sample`` (the policy's own)."""
    if kind == "sample":
        return PolicySampling()
    return Exploration(noise_eps, random_eps, max_action)
