"""Hindsight relabelling: a pure sampler over episodes stored as rows.

Time-index convention (used everywhere in herkit): an episode of T steps has
``obs`` and ``achieved_goal`` with T + 1 rows (row t is before action t, row
t + 1 after it) and ``desired_goal`` and ``action`` with T rows. Transition t
is (obs[t], action[t], obs[t + 1]) and its reward is
``compute_reward(achieved_goal[t + 1], goal, info)``.

Episodes may end before the time limit (an env that terminates on success): each
keeps its own length T_i <= T, 'future' goals come from its own steps t + 1 .. T_i,
and its last transition is terminal if the env terminated it (not if it was cut
off by the time limit). Where every episode has the full length T, sampling draws
exactly what Baselines' episode-major sampler draws.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np

from herkit.core.spec import RewardFn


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
    terminal: np.ndarray  # bool: the env terminated the episode after this transition (no bootstrap)
    window: StepWindow | None = None  # n-step sampling only: the steps after this one, for the same goal


@dataclass(frozen=True)
class StepWindow:
    """The ``n`` steps of a transition's episode from its own on, rewarded for the transition's goal,
    for multi-step targets (:func:`herkit.agents.losses.n_step_target`).

    ``steps`` is m = min(n, T_i - t), shorter where the episode ends (no padding past its end), and
    shorter still where a step in it is terminal: the env ended the episode there with its own goal,
    or (an env that ends its episodes on success) a relabelled goal is reached there. ``reward[:, i]``
    is step t + i's reward, 0 for i >= m; ``obs[:, k - 1]`` is the state s_{t + min(k, m)} that the
    k-step return bootstraps from; ``terminal``: nothing to bootstrap from at s_{t + m}.
    """

    obs: np.ndarray  # (batch, n, obs_dim)
    reward: np.ndarray  # (batch, n) float32
    steps: np.ndarray  # (batch,) int64, 1 .. n
    terminal: np.ndarray  # (batch,) bool


@dataclass(frozen=True)
class EpisodeRows:
    """Episodes stored back to back as rows of flat arrays.

    Episode i's obs and achieved goals are rows ``starts[i] .. starts[i] + lengths[i]`` (T_i + 1 rows),
    its desired goals and actions rows ``starts[i] .. starts[i] + lengths[i] - 1``. ``horizon`` is the
    env's time limit T.
    """

    obs: np.ndarray
    achieved_goal: np.ndarray
    desired_goal: np.ndarray
    action: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray
    horizon: int

    @property
    def n_episodes(self) -> int:
        return int(self.starts.shape[0])

    @cached_property
    def full_length(self) -> bool:
        """Every episode runs to the time limit (the fixed-length case: Fetch)."""
        return bool(np.all(self.lengths == self.horizon))

    @cached_property
    def ends(self) -> np.ndarray:
        """Cumulative lengths: transition k of all is in the first episode whose end exceeds k."""
        return np.cumsum(self.lengths)


def as_rows(episodes: Mapping[str, Any]) -> EpisodeRows:
    """A batch of episodes in episode-major arrays ``(n, T + 1, dim)`` / ``(n, T, dim)``, with optional
    ``lengths`` (n,) and ``terminated`` (n,), as rows for :func:`sample_transitions`."""
    obs = np.asarray(episodes["obs"])
    n, rows = obs.shape[0], obs.shape[1]

    def pad(x: np.ndarray) -> np.ndarray:  # T rows -> T + 1 rows per episode
        return np.concatenate([x, np.zeros_like(x[:, :1])], axis=1)

    lengths = episodes.get("lengths")
    terminated = episodes.get("terminated")
    return EpisodeRows(
        obs=obs.reshape(n * rows, -1),
        achieved_goal=np.asarray(episodes["achieved_goal"]).reshape(n * rows, -1),
        desired_goal=pad(np.asarray(episodes["desired_goal"])).reshape(n * rows, -1),
        action=pad(np.asarray(episodes["action"])).reshape(n * rows, -1),
        starts=np.arange(n, dtype=np.int64) * rows,
        lengths=np.full(n, rows - 1, np.int64) if lengths is None else np.asarray(lengths, np.int64),
        terminated=np.zeros(n, bool) if terminated is None else np.asarray(terminated, bool),
        horizon=rows - 1,
    )


def relabel_indices(t: np.ndarray, horizon: int | np.ndarray, strategy: str, rng: np.random.Generator) -> np.ndarray:
    """Index into achieved_goal of the replacement goal for each transition t of an episode of
    ``horizon`` steps (one length for all, or each transition's own episode length).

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
    episodes: EpisodeRows,
    batch_size: int,
    strategy: str,
    replay_prob: float,
    reward_fn: RewardFn,
    rng: np.random.Generator,
    success_reward: float | None = None,
    n_step: int = 1,
    weights: np.ndarray | None = None,
) -> Transitions:
    """Sample ``batch_size`` transitions uniformly from the stored episodes' transitions (or, with
    ``weights``, an episode drawn with those probabilities and a step uniformly within it:
    :mod:`herkit.data.priority`).

    With probability ``replay_prob`` a transition's goal is replaced by an achieved
    goal of the same episode chosen by ``strategy`` (``futureactual``: half of them by
    a desired goal of a random stored transition instead); rewards are then recomputed
    with the env's vectorised reward from the *next* achieved goal.

    Terminal transitions: the last of an episode the env terminated, with its own goal. The env's
    termination belongs to that goal, so with ``success_reward`` (given for an env that ends its
    episodes on success, :attr:`herkit.core.spec.EnvSpec.ends_on_success`) a relabelled transition is
    terminal instead when it reaches its new goal (``reward == success_reward``; first-visit success,
    as spitis/mrl): every reached goal then ends the episode alike, whatever its goal.

    ``n_step`` > 1 adds each transition's :class:`StepWindow` (no further random draws: the batch
    is the one-step batch plus its windows).
    """
    n = episodes.n_episodes
    if n <= 0:
        raise ValueError("cannot sample from an empty buffer")
    fixed = episodes.full_length
    ep, t = _draw(episodes, batch_size, rng, fixed, weights)
    length: int | np.ndarray = episodes.horizon if fixed else episodes.lengths[ep]
    row = episodes.starts[ep] + t
    goal = episodes.desired_goal[row]
    relabel = rng.random(batch_size) < replay_prob
    if strategy != "none" and relabel.any():
        future = relabel_indices(t, length, "future" if strategy == "futureactual" else strategy, rng)
        goal[relabel] = episodes.achieved_goal[(episodes.starts[ep] + future)[relabel]]
        if strategy == "futureactual":
            # spitis/mrl's futureactual: half of the relabelled goals are goals the env actually set,
            # the desired goal of a random stored transition (mostly of another episode).
            actual = relabel & (rng.random(batch_size) < 0.5)
            other_ep, other_t = _draw(episodes, batch_size, rng, fixed)
            goal[actual] = episodes.desired_goal[(episodes.starts[other_ep] + other_t)[actual]]
    else:
        relabel[:] = False
    achieved_next = episodes.achieved_goal[row + 1]
    reward = np.asarray(reward_fn(achieved_next, goal, None), dtype=np.float32).reshape(batch_size)
    terminal = _terminal(episodes, ep, t, relabel, reward, success_reward)
    window = None
    if n_step > 1:
        window = step_window(episodes, ep, t, goal, relabel, n_step, reward_fn, success_reward)
    return Transitions(
        obs=episodes.obs[row],
        next_obs=episodes.obs[row + 1],
        goal=goal,
        action=episodes.action[row],
        reward=reward,
        achieved_goal_next=achieved_next,
        is_relabelled=relabel,
        episode=ep,
        t=t,
        terminal=terminal,
        window=window,
    )


def step_window(
    episodes: EpisodeRows,
    ep: np.ndarray,
    t: np.ndarray,
    goal: np.ndarray,
    relabel: np.ndarray,
    n: int,
    reward_fn: RewardFn,
    success_reward: float | None = None,
) -> StepWindow:
    """The :class:`StepWindow` of transitions (ep, t) for their goals: steps t .. t + m - 1 of the same
    episode, every reward recomputed for the one goal (as MHER's sampler, Yang et al. 2021, which
    truncates the window at the episode's end the same way)."""
    batch = t.shape[0]
    length = episodes.lengths[ep]
    steps = np.minimum(n, length - t)
    offset = np.arange(n)
    inside = offset[None, :] < steps[:, None]
    # step t + i's next achieved goal, the last step's where i is past the window (masked below)
    rows = episodes.starts[ep][:, None] + t[:, None] + 1 + np.minimum(offset[None, :], steps[:, None] - 1)
    achieved = episodes.achieved_goal[rows.reshape(-1)]
    reward = np.asarray(reward_fn(achieved, np.repeat(goal, n, axis=0), None), dtype=np.float32).reshape(batch, n)
    terminal = episodes.terminated[ep] & (t + steps == length) & ~relabel
    if success_reward is not None:
        reached = (reward == success_reward) & inside & relabel[:, None]
        first = np.where(reached.any(axis=1), reached.argmax(axis=1) + 1, n + 1)
        steps = np.minimum(steps, first)
        terminal = terminal | reached.any(axis=1)
    reward = np.where(offset[None, :] < steps[:, None], reward, np.float32(0.0))
    bootstrap = episodes.starts[ep][:, None] + t[:, None] + np.minimum(offset[None, :] + 1, steps[:, None])
    return StepWindow(
        obs=episodes.obs[bootstrap.reshape(-1)].reshape(batch, n, -1),
        reward=reward,
        steps=steps.astype(np.int64),
        terminal=terminal,
    )


def _terminal(
    episodes: EpisodeRows,
    ep: np.ndarray,
    t: np.ndarray,
    relabel: np.ndarray,
    reward: np.ndarray,
    success_reward: float | None,
) -> np.ndarray:
    terminal = episodes.terminated[ep] & (t + 1 == episodes.lengths[ep]) & ~relabel
    if success_reward is not None:
        terminal |= relabel & (reward == success_reward)
    return terminal


def _draw(
    episodes: EpisodeRows, batch_size: int, rng: np.random.Generator, fixed: bool, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(episode, t) of uniformly drawn transitions. Fixed length: an episode, then a step, as Baselines;
    else a transition among all stored ones, so that long episodes are drawn as often as their steps.
    With ``weights`` (per episode, summing to 1): an episode by its weight, then a step within it."""
    if weights is not None:
        ep = rng.choice(episodes.n_episodes, size=batch_size, p=weights)
        return ep, (rng.random(batch_size) * episodes.lengths[ep]).astype(np.int64)
    if fixed:
        return rng.integers(0, episodes.n_episodes, size=batch_size), rng.integers(0, episodes.horizon, size=batch_size)
    ends = episodes.ends
    k = rng.integers(0, int(ends[-1]), size=batch_size)
    ep = np.searchsorted(ends, k, side="right")
    return ep, k - (ends[ep] - episodes.lengths[ep])


def concat_transitions(parts: list[Transitions]) -> Transitions:
    """Rows of several batches in order (e.g. replay rows, then demo rows)."""

    def join(items: list[Any]) -> Any:
        if isinstance(items[0], StepWindow):
            return StepWindow(**{f.name: join([getattr(w, f.name) for w in items]) for f in fields(StepWindow)})
        return None if items[0] is None else np.concatenate(items)

    return Transitions(**{f.name: join([getattr(p, f.name) for p in parts]) for f in fields(Transitions)})
