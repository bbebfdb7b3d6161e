"""Hindsight relabelling: a pure sampler over episode-major arrays.

Time-index convention (used everywhere in herkit): an episode of T steps has
``obs`` and ``achieved_goal`` with T + 1 rows (row t is before action t, row
t + 1 after it) and ``desired_goal`` and ``action`` with T rows. Transition t
is (obs[t], action[t], obs[t + 1]) and its reward is
``compute_reward(achieved_goal[t + 1], goal, info)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from herkit.spec import RewardFn


@dataclass(frozen=True)
class Transitions:
    """A batch of transitions; ``goal`` is the (possibly relabelled) goal."""

    obs: np.ndarray
    next_obs: np.ndarray
    goal: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    achieved_goal_next: np.ndarray
    is_relabelled: np.ndarray
    episode: np.ndarray
    t: np.ndarray


def relabel_indices(t: np.ndarray, horizon: int, strategy: str, rng: np.random.Generator) -> np.ndarray:
    """Index into achieved_goal of the replacement goal for each transition t.

    future:  uniform in [t + 1, T], as Baselines' floor(U * (T - t)) + t + 1
    final:   T (the last achieved goal)
    episode: uniform in [1, T] (any achieved goal of the episode after an action)
    """
    if strategy == "future":
        return t + 1 + np.floor(rng.random(t.shape) * (horizon - t)).astype(np.int64)
    if strategy == "final":
        return np.full_like(t, horizon)
    if strategy == "episode":
        return rng.integers(1, horizon + 1, size=t.shape)
    raise ValueError(f"unknown replay strategy {strategy!r}")


def sample_transitions(
    episodes: Mapping[str, np.ndarray],
    n_episodes: int,
    batch_size: int,
    strategy: str,
    replay_prob: float,
    reward_fn: RewardFn,
    rng: np.random.Generator,
) -> Transitions:
    """Sample ``batch_size`` transitions uniformly from the first ``n_episodes`` episodes.

    With probability ``replay_prob`` a transition's goal is replaced by an achieved
    goal of the same episode chosen by ``strategy`` (``futureactual``: half of them by
    a desired goal of a random stored transition instead); rewards are then recomputed
    with the env's vectorised reward from the *next* achieved goal.
    """
    if n_episodes <= 0:
        raise ValueError("cannot sample from an empty buffer")
    action = episodes["action"]
    horizon = action.shape[1]
    ep = rng.integers(0, n_episodes, size=batch_size)
    t = rng.integers(0, horizon, size=batch_size)
    goal = episodes["desired_goal"][ep, t]
    relabel = rng.random(batch_size) < replay_prob
    if strategy != "none" and relabel.any():
        future = relabel_indices(t, horizon, "future" if strategy == "futureactual" else strategy, rng)
        goal[relabel] = episodes["achieved_goal"][ep[relabel], future[relabel]]
        if strategy == "futureactual":
            # spitis/mrl's futureactual: half of the relabelled goals are goals the env actually set,
            # the desired goal of a random stored transition (mostly of another episode).
            actual = relabel & (rng.random(batch_size) < 0.5)
            other_ep, other_t = rng.integers(0, n_episodes, size=batch_size), rng.integers(0, horizon, size=batch_size)
            goal[actual] = episodes["desired_goal"][other_ep[actual], other_t[actual]]
    else:
        relabel[:] = False
    achieved_next = episodes["achieved_goal"][ep, t + 1]
    reward = np.asarray(reward_fn(achieved_next, goal, None), dtype=np.float32).reshape(batch_size)
    return Transitions(
        obs=episodes["obs"][ep, t],
        next_obs=episodes["obs"][ep, t + 1],
        goal=goal,
        action=action[ep, t],
        reward=reward,
        achieved_goal_next=achieved_next,
        is_relabelled=relabel,
        episode=ep,
        t=t,
    )


def concat_transitions(parts: list[Transitions]) -> Transitions:
    """Rows of several batches in order (e.g. replay rows, then demo rows)."""
    return Transitions(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(Transitions)})
