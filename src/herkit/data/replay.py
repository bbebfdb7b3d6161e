"""The replay buffer: whole episodes stored back to back as rows of preallocated numpy arrays.

Each episode of T_i steps takes T_i + 1 rows (its obs and achieved goals; its desired goals and
actions use the first T_i of them), so memory follows the episodes' own lengths: an env whose
episodes end early on success wastes no padding. Capacity is ``size // T`` full-length episodes'
rows; when full, the oldest episodes make room (``fifo``), or, for full-length episodes only, a
uniformly random stored one (``random``, as Baselines' buffer did).

The buffer holds no env: sampling takes the reward function as an argument and delegates
relabelling to the pure sampler in :mod:`herkit.data.her`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from herkit.core.spec import EnvSpec, RewardFn
from herkit.data.episodes import EPISODE_KEYS, episode_shapes
from herkit.data.her import EpisodeRows, Transitions, sample_transitions
from herkit.data.priority import EnergyPriority, energy_weights, trajectory_energy


class ReplayBuffer:
    """Episodes in a ring of rows, with a ring of slots (start row, length, terminated) for the episodes.

    Live episodes are the slots ``first .. first + n_stored - 1`` (mod the slot count), oldest first.
    While every episode has the full length, slot k holds rows ``k (T + 1) ..`` and the buffer
    behaves, draw for draw, as an episode-major buffer of ``size // T`` episodes.
    """

    def __init__(self, spec: EnvSpec, size_transitions: int, overwrite: str = "fifo", rows: int | None = None) -> None:
        """``rows``: the row capacity, instead of room for ``size_transitions // T`` full episodes."""
        self.spec = spec
        self.capacity = max(1, size_transitions // spec.horizon)  # in full-length episodes
        self.n_rows = rows if rows is not None else self.capacity * (spec.horizon + 1)
        self.overwrite = overwrite
        dims = {"obs": spec.obs_dim, "achieved_goal": spec.goal_dim, "desired_goal": spec.goal_dim,
                "action": spec.action_dim}  # fmt: skip
        self.data = {k: np.zeros((self.n_rows, d), np.float32) for k, d in dims.items()}
        n_slots = max(1, self.n_rows // (spec.horizon + 1))
        self.start = np.zeros(n_slots, np.int64)
        self.length = np.zeros(n_slots, np.int64)
        self.terminated = np.zeros(n_slots, bool)
        self.first = 0  # the oldest live slot
        self.n_stored = 0
        self.write_row = 0  # where the next episode's rows go (fifo)
        self.n_transitions_stored = 0  # total ever stored, for logging
        self._view: EpisodeRows | None = None
        self._weights: tuple[EnergyPriority, np.ndarray | None] | None = None  # of the view, per setting
        # each slot's trajectory energy under _energy_of's (clip, dt), NaN until computed: an episode's
        # energy is computed once, when first drawn from, not again each time the buffer changes
        self._energy = np.full(n_slots, np.nan)
        self._energy_of: tuple[float, float] | None = None

    def __len__(self) -> int:
        return self.n_stored

    @property
    def n_slots(self) -> int:
        return int(self.start.shape[0])

    def _live_slots(self) -> np.ndarray:
        """Live slots in sampling order: slot index order while all slots are live (as an episode-major
        buffer indexes them; not age order then), else the ring from the oldest."""
        if self.n_stored == self.n_slots:
            return np.arange(self.n_slots)
        return (self.first + np.arange(self.n_stored)) % self.n_slots

    def episodes(self) -> EpisodeRows:
        """The live episodes as rows for the sampler (views of the buffer's arrays)."""
        if self._view is None:
            slots = self._live_slots()
            self._view = EpisodeRows(
                obs=self.data["obs"],
                achieved_goal=self.data["achieved_goal"],
                desired_goal=self.data["desired_goal"],
                action=self.data["action"],
                starts=self.start[slots],
                lengths=self.length[slots],
                terminated=self.terminated[slots],
                horizon=self.spec.horizon,
            )
        return self._view

    def store(self, episodes: Mapping[str, Any], rng: np.random.Generator) -> None:
        """Append a batch of episodes: arrays with a leading episode axis, padded to the time limit,
        and optional ``lengths`` (n,) and ``terminated`` (n,) for episodes that ended early."""
        n = episodes["action"].shape[0]
        expected = episode_shapes(self.spec)
        for key in EPISODE_KEYS:
            if episodes[key].shape[1:] != expected[key]:
                raise ValueError(f"episode {key} has shape {episodes[key].shape[1:]}, expected {expected[key]}")
        lengths = np.asarray(episodes.get("lengths", np.full(n, self.spec.horizon)), np.int64)
        terminated = np.asarray(episodes.get("terminated", np.zeros(n, bool)), bool)
        if np.any((lengths < 1) | (lengths > self.spec.horizon)):
            raise ValueError(f"episode lengths must be in [1, {self.spec.horizon}], got {lengths.tolist()}")
        full = lengths == self.spec.horizon
        keep = np.arange(n)
        if full.all() and n > self.capacity:  # only the newest episodes fit
            keep = keep[-self.capacity :]
        if self.overwrite == "random" and not full.all():
            raise ValueError(
                "buffer_overwrite random needs full-length episodes, and this env ended one early: use fifo"
            )
        random_slots = None
        if self.overwrite == "random":
            free = min(len(keep), self.n_slots - self.n_stored)
            random_slots = rng.integers(0, self.n_slots, size=len(keep) - free)
        for j, i in enumerate(keep):
            rows = int(lengths[i]) + 1
            if random_slots is not None and j >= len(keep) - len(random_slots):
                slot = int(random_slots[j - (len(keep) - len(random_slots))])
            else:
                slot = self._append_slot(rows)
            s = int(self.start[slot])
            for key in ("obs", "achieved_goal"):
                self.data[key][s : s + rows] = episodes[key][i, :rows]
            for key in ("desired_goal", "action"):
                self.data[key][s : s + rows - 1] = episodes[key][i, : rows - 1]
            self.length[slot], self.terminated[slot] = lengths[i], terminated[i]
            self._energy[slot] = np.nan
        self.n_transitions_stored += int(lengths[keep].sum())
        self._view, self._weights = None, None

    def _append_slot(self, rows: int) -> int:
        """A fresh slot with ``rows`` rows at the write position, evicting the oldest episodes in the way."""
        if rows > self.n_rows:
            raise ValueError(f"an episode of {rows - 1} steps does not fit a buffer of {self.n_rows} rows")
        if self.write_row + rows > self.n_rows:  # wrap: the episodes left at the end are the oldest
            while self.n_stored and self.start[self.first] >= self.write_row:
                self._evict_oldest()
            self.write_row = 0
        while self.n_stored and self._overlaps(self.first, self.write_row, rows):
            self._evict_oldest()
        if self.n_stored == self.n_slots:  # short episodes: more of them fit than slots were made for
            self._grow_slots()
        slot = (self.first + self.n_stored) % self.n_slots
        self.start[slot] = self.write_row
        self.n_stored += 1
        self.write_row += rows
        return slot

    def _overlaps(self, slot: int, row: int, rows: int) -> bool:
        s = int(self.start[slot])
        return s < row + rows and row < s + int(self.length[slot]) + 1

    def _evict_oldest(self) -> None:
        self.first = (self.first + 1) % self.n_slots
        self.n_stored -= 1

    def _grow_slots(self) -> None:
        order = (self.first + np.arange(self.n_stored)) % self.n_slots
        extra = self.n_slots
        self.start = np.concatenate([self.start[order], np.zeros(extra, np.int64)])
        self.length = np.concatenate([self.length[order], np.zeros(extra, np.int64)])
        self.terminated = np.concatenate([self.terminated[order], np.zeros(extra, bool)])
        self._energy = np.concatenate([self._energy[order], np.full(extra, np.nan)])
        self.first = 0

    def sample(
        self,
        batch_size: int,
        strategy: str,
        replay_prob: float,
        reward_fn: RewardFn,
        rng: np.random.Generator,
        n_step: int = 1,
        priority: EnergyPriority | None = None,
    ) -> Transitions:
        """``priority``: draw episodes by their trajectory energy (:mod:`herkit.data.priority`)."""
        # the reward of a reached goal marks relabelled terminals, in an env that ends episodes on success
        success = self.spec.reward_range[1] if self.spec.ends_on_success else None
        weights = self.episode_weights(priority)
        return sample_transitions(
            self.episodes(), batch_size, strategy, replay_prob, reward_fn, rng, success, n_step, weights
        )

    def episode_weights(self, priority: EnergyPriority | None) -> np.ndarray | None:
        """The live episodes' draw probabilities under ``priority`` (None: uniform), computed once per
        stored batch of episodes, from energies computed once per episode (from the rows, so a restored
        buffer gets the same ones)."""
        if priority is None:
            return None
        if self._weights is None or self._weights[0] != priority:
            if self._energy_of != (priority.clip, priority.dt):
                self._energy[:] = np.nan
                self._energy_of = (priority.clip, priority.dt)
            slots = self._live_slots()
            new = slots[np.isnan(self._energy[slots])]
            if new.size:
                fresh = dataclasses.replace(
                    self.episodes(), starts=self.start[new], lengths=self.length[new], terminated=self.terminated[new]
                )
                self._energy[new] = trajectory_energy(fresh, priority.clip, priority.dt)
            self._weights = (priority, energy_weights(self._energy[slots], priority.temperature))
        return self._weights[1]

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The stored rows, the slot table and the counters, as plain arrays (np.savez, no pickle)."""
        used = int(max(self.write_row, (self.start + self.length + 1)[self._live_slots()].max(initial=0)))
        arrays: dict[str, np.ndarray] = {k: v[:used] for k, v in self.data.items()}
        arrays.update(slot_start=self.start, slot_length=self.length, slot_terminated=self.terminated)
        arrays["counters"] = np.asarray(
            [self.n_stored, self.first, self.write_row, self.n_transitions_stored, self.n_rows], np.int64
        )
        return arrays

    def load_state_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Restore :meth:`state_arrays` (or the episode-major snapshot of herkit before variable lengths)."""
        if "slot_start" not in arrays:
            arrays = _from_episode_major(arrays, self.spec, self.capacity)
        n_stored, first, write_row, total, n_rows = (int(x) for x in arrays["counters"])
        if n_rows != self.n_rows:
            raise ValueError(f"buffer snapshot has {n_rows} rows, this buffer {self.n_rows}")
        for key in EPISODE_KEYS:
            used = arrays[key].shape[0]
            if used > self.n_rows or arrays[key].shape[1:] != self.data[key].shape[1:]:
                raise ValueError(f"buffer snapshot {key} has shape {arrays[key].shape}")
            self.data[key][:used] = arrays[key]
        self.start = np.array(arrays["slot_start"], np.int64)
        self.length = np.array(arrays["slot_length"], np.int64)
        self.terminated = np.array(arrays["slot_terminated"], bool)
        self.n_stored, self.first, self.write_row, self.n_transitions_stored = n_stored, first, write_row, total
        self._view, self._weights = None, None
        self._energy = np.full(self.n_slots, np.nan)


def _from_episode_major(arrays: Mapping[str, np.ndarray], spec: EnvSpec, capacity: int) -> dict[str, np.ndarray]:
    """An old snapshot (``(n, T + 1, dim)`` arrays, counters n_stored, next_index, total) as rows."""
    n_stored, next_index, total = (int(x) for x in arrays["counters"])
    if n_stored > capacity:
        raise ValueError(f"buffer snapshot holds {n_stored} episodes, capacity is {capacity}")
    rows = spec.horizon + 1
    out: dict[str, np.ndarray] = {}
    for key in EPISODE_KEYS:
        a = np.asarray(arrays[key])
        if a.shape[1] == spec.horizon:  # desired goals and actions: T rows, padded to T + 1
            a = np.concatenate([a, np.zeros_like(a[:, :1])], axis=1)
        out[key] = a.reshape(n_stored * rows, a.shape[-1])
    out["slot_start"] = np.arange(capacity, dtype=np.int64) * rows
    out["slot_length"] = np.where(np.arange(capacity) < n_stored, spec.horizon, 0).astype(np.int64)
    out["slot_terminated"] = np.zeros(capacity, bool)
    # Full: the oldest episode is where the next one goes. Not full (or saved with a smaller capacity
    # than this buffer's): the episodes fill slots 0 .. n - 1 and the next goes after them.
    first, write = (next_index, next_index) if n_stored == capacity else (0, n_stored)
    out["counters"] = np.asarray([n_stored, first, write * rows, total, capacity * rows], np.int64)
    return out
