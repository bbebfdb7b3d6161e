"""What the learner, the buffer and the sampler know of an env without holding it (no gymnasium here)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

# The goal-env API's vectorised reward: compute_reward(achieved_goal, desired_goal, info) -> rewards.
RewardFn = Callable[[np.ndarray, np.ndarray, Any], np.ndarray]


@dataclass(frozen=True)
class EnvSpec:
    """Dimensions, action bound and episode length of a goal env."""

    env_id: str
    obs_dim: int
    goal_dim: int
    action_dim: int
    max_action: float
    horizon: int
