"""Episode-major replay buffer over preallocated numpy arrays.

The buffer holds no env: sampling takes the reward function as an argument and
delegates relabelling to the pure sampler in :mod:`herkit.her`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from herkit.her import Transitions, sample_transitions
from herkit.spec import EnvSpec, RewardFn

EPISODE_KEYS = ("obs", "achieved_goal", "desired_goal", "action")


def episode_shapes(spec: EnvSpec) -> dict[str, tuple[int, int]]:
    """Per-episode array shapes: obs / achieved_goal have T + 1 rows, the others T."""
    t = spec.horizon
    return {
        "obs": (t + 1, spec.obs_dim),
        "achieved_goal": (t + 1, spec.goal_dim),
        "desired_goal": (t, spec.goal_dim),
        "action": (t, spec.action_dim),
    }


class ReplayBuffer:
    """Stores whole episodes; capacity ``size // T`` episodes.

    When full, new episodes overwrite the oldest (``fifo``) or uniformly random
    stored ones (``random``, as Baselines' buffer did).
    """

    def __init__(self, spec: EnvSpec, size_transitions: int, overwrite: str = "fifo") -> None:
        self.spec = spec
        self.capacity = max(1, size_transitions // spec.horizon)
        self.overwrite = overwrite
        self.data = {k: np.zeros((self.capacity, *shape), np.float32) for k, shape in episode_shapes(spec).items()}
        self.n_stored = 0
        self.next_index = 0  # fifo write position
        self.n_transitions_stored = 0  # total ever stored, for logging

    def __len__(self) -> int:
        return self.n_stored

    def _slots(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.overwrite == "fifo":
            return (self.next_index + np.arange(n)) % self.capacity
        free = min(n, self.capacity - self.n_stored)
        sequential = np.arange(self.n_stored, self.n_stored + free)
        return np.concatenate([sequential, rng.integers(0, self.capacity, size=n - free)])

    def store(self, episodes: Mapping[str, np.ndarray], rng: np.random.Generator) -> None:
        """Append a batch of episodes (each array with a leading episode axis)."""
        n = episodes["action"].shape[0]
        expected = episode_shapes(self.spec)
        for key in EPISODE_KEYS:
            if episodes[key].shape[1:] != expected[key]:
                raise ValueError(f"episode {key} has shape {episodes[key].shape[1:]}, expected {expected[key]}")
        if n > self.capacity:  # only the newest episodes fit
            episodes = {k: episodes[k][-self.capacity :] for k in EPISODE_KEYS}
            n = self.capacity
        slots = self._slots(n, rng)
        for key in EPISODE_KEYS:
            self.data[key][slots] = episodes[key]
        self.n_stored = min(self.capacity, self.n_stored + n)
        self.next_index = (self.next_index + n) % self.capacity
        self.n_transitions_stored += n * self.spec.horizon

    def sample(
        self,
        batch_size: int,
        strategy: str,
        replay_prob: float,
        reward_fn: RewardFn,
        rng: np.random.Generator,
    ) -> Transitions:
        return sample_transitions(self.data, self.n_stored, batch_size, strategy, replay_prob, reward_fn, rng)

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The stored part of the buffer plus counters, as plain arrays (np.savez, no pickle)."""
        arrays = {k: v[: self.n_stored] for k, v in self.data.items()}
        arrays["counters"] = np.asarray([self.n_stored, self.next_index, self.n_transitions_stored], np.int64)
        return arrays

    def load_state_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        n_stored, next_index, total = (int(x) for x in arrays["counters"])
        if n_stored > self.capacity:
            raise ValueError(f"buffer snapshot holds {n_stored} episodes, capacity is {self.capacity}")
        for key in EPISODE_KEYS:
            if arrays[key].shape != (n_stored, *self.data[key].shape[1:]):
                raise ValueError(f"buffer snapshot {key} has shape {arrays[key].shape}")
            self.data[key][:n_stored] = arrays[key]
        self.n_stored, self.next_index, self.n_transitions_stored = n_stored, next_index, total
