"""Episodes as rollouts produce them and the buffer, HER and demo sets take them: arrays padded to the
time limit, in the time-index convention of :mod:`herkit.data.her` (obs and achieved goals have T + 1
rows, desired goals and actions T)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herkit.core.spec import EnvSpec

EPISODE_KEYS = ("obs", "achieved_goal", "desired_goal", "action")


def episode_shapes(spec: EnvSpec) -> dict[str, tuple[int, int]]:
    """Per-episode array shapes of an episode batch: obs / achieved_goal have T + 1 rows, the others T."""
    t = spec.horizon
    return {
        "obs": (t + 1, spec.obs_dim),
        "achieved_goal": (t + 1, spec.goal_dim),
        "desired_goal": (t, spec.goal_dim),
        "action": (t, spec.action_dim),
    }


@dataclass(frozen=True)
class EpisodeBatch:
    """Episodes in the time-index convention of :mod:`herkit.data.her` (arrays padded to the time limit,
    with ``lengths`` and ``terminated`` per episode), plus outcomes."""

    episodes: dict[str, np.ndarray]
    success: np.ndarray  # is_success at each episode's last step
    returns: np.ndarray  # undiscounted sum of env rewards
