"""What the learner, the buffer and the sampler know of an env without holding it (no gymnasium here)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# The goal-env API's vectorised reward: compute_reward(achieved_goal, desired_goal, info) -> rewards.
RewardFn = Callable[[np.ndarray, np.ndarray, Any], np.ndarray]

# Where a step's info says whether the goal is reached: gymnasium-robotics' Fetch and Shadow Hand envs
# (and Baselines, SB3) use "is_success"; its maze envs (PointMaze, AntMaze) use "success".
SUCCESS_KEYS = ("is_success", "success")


def success_key(info: Any) -> str | None:
    """The first of :data:`SUCCESS_KEYS` in ``info`` (a step's info, or a dataset's infos), or None."""
    return next((key for key in SUCCESS_KEYS if key in info), None)


def success_of(info: Any) -> float:
    """Whether a step's ``info`` reports the goal reached (1.0) or not (0.0)."""
    key = success_key(info)
    return float(info[key]) if key else 0.0


@dataclass(frozen=True)
class EnvSpec:
    """Dimensions, action bound and episode length of a goal env, and how to make it (id and kwargs)."""

    env_id: str
    obs_dim: int
    goal_dim: int
    action_dim: int
    max_action: float
    horizon: int  # the time limit: the longest an episode may be
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # gym.make keyword arguments
    reward_range: tuple[float, float] = (-1.0, 0.0)  # per-step reward bounds: Fetch's failure and success
    # the env ends an episode when its goal is reached (its compute_terminated(g, g) is true: PointMaze
    # with continuing_task=False); relabelled transitions that reach their new goal are then terminal
    ends_on_success: bool = False
