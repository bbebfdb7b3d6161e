"""Collecting a cycle's exploring episodes: stepped when asked, or (``overlap_rollouts``) started
in the rollout processes during the previous cycle's updates, with the policy of that moment.

The collector owns the random-stream state of an overlapped collection in flight, so that a
checkpoint can forget the collection and resume as if it had never started.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from herkit.agents.exploration import Exploration, PolicySampling, behaviour
from herkit.agents.policy import Policy
from herkit.core.spec import EnvSpec
from herkit.core.timing import Timers
from herkit.data.episodes import EpisodeBatch
from herkit.runtime.rollout import EnvPool, run_episodes


class Collector:
    def __init__(
        self,
        pool: EnvPool,
        spec: EnvSpec,
        policy: Policy,
        exploration: Exploration | PolicySampling,
        rngs: dict[str, np.random.Generator],
        overlap: bool,
        timers: Timers,
    ) -> None:
        """``rngs`` are the run's streams: "env" (reset seeds) and "explore" (exploration noise, or with overlap
        the seeds of each env's own exploration stream)."""
        self.pool, self.spec, self.policy, self.exploration = pool, spec, policy, exploration
        self.rngs, self.overlap, self.timers = rngs, overlap, timers
        self.pending: dict[str, Any] | None = None  # RNG states from before the collection in flight

    def collect(self, start_next: bool) -> EpisodeBatch:
        """One exploring episode per env. With overlap and ``start_next``, the next cycle's episodes
        start stepping (with the current policy) before this returns."""
        if not self.overlap:
            seeds = self.rngs["env"].integers(0, 2**31 - 1, size=self.pool.n_envs)
            act, noise = behaviour(self.policy, self.exploration, self.rngs["explore"])
            return run_episodes(self.pool, self.spec, act, seeds, noise, self.rngs["explore"], timers=self.timers)
        if self.pending is None:  # nothing in flight: the first cycle of an epoch
            self._start()
        with self.timers("env"):
            batch = self.pool.collect_wait()
        self.pending = None
        if start_next:
            self._start()
        return batch

    def _start(self) -> None:
        self.pending = {name: rng.bit_generator.state for name, rng in self.rngs.items()}
        seeds = self.rngs["env"].integers(0, 2**31 - 1, size=self.pool.n_envs)
        explore_seeds = self.rngs["explore"].integers(0, 2**31 - 1, size=self.pool.n_envs)  # one stream an env
        self.pool.collect_start(self.policy.state_dict(), seeds, explore_seeds, self.exploration)

    def drop_pending(self) -> None:
        """Wait out a collection in flight and forget it, as if it never started (before a checkpoint)."""
        if self.pending is not None:
            self.pool.collect_wait()
            for name, rng in self.rngs.items():
                rng.bit_generator.state = self.pending[name]
            self.pending = None
