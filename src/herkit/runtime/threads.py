"""The learner's thread count when ``threads`` is not set: re-chosen every epoch by timing both.

torch's CPU threads wait for each other at the end of every parallel kernel, so when anything else
runs on the machine and one of them loses its core, all of them wait: on the 2-core machine a
FetchPush epoch took 56 s with 2 threads beside one busy process against 29 s with one thread (and
16-17 s quiet with either). No fixed count is right for both a quiet and a shared machine, so in
each epoch's second cycle the learner times a few updates with all the process's cores and as many
with one thread, and uses the faster for the rest of the epoch (the median time per update of each,
so one update the machine interrupted does not decide). The probe costs a few updates of the
slower count per epoch (5 of the paper's 2,000). An epoch of fewer than 11 updates a cycle or fewer than
2 cycles, or one resumed after its second cycle, keeps the last choice; a CUDA learner keeps its count.

torch's CPU kernels give the same numbers at any thread count on the machines herkit is tested on
(``tests/test_threads.py`` checks it on the machine it runs on), so the choice changes the run's
speed, not what it learns; where a CPU's kernels differ, fix ``--threads`` for bitwise repeatable runs.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager

import torch

PROBE_CYCLE = 1  # cycle 0 of a run warms caches and allocators up
PROBE_UPDATES = 5  # updates timed with each count


class ThreadChooser:
    """Which thread count each update uses: ``fixed`` if set; else the probe's, then the faster one."""

    def __init__(self, fixed: int | None, most: int) -> None:
        self.fixed, self.most = fixed, max(1, most)
        self.choice = self.fixed or self.most
        self.samples: dict[int, list[float]] = {}

    def _probing(self, cycle: int, update: int, updates: int) -> bool:
        adaptive = self.fixed is None and self.most > 1
        return adaptive and cycle == PROBE_CYCLE and updates > 2 * PROBE_UPDATES and update < 2 * PROBE_UPDATES

    def for_update(self, cycle: int, update: int, updates: int) -> int:
        """The thread count of update ``update`` (of ``updates`` this cycle) of ``cycle``."""
        if not self._probing(cycle, update, updates):
            return self.choice
        return self.most if update < PROBE_UPDATES else 1

    @contextmanager
    def running(self, cycle: int, update: int, updates: int) -> Iterator[None]:
        """Around one learner update: its thread count set, and timed if it is one of the probe's."""
        threads = self.for_update(cycle, update, updates)
        if threads != torch.get_num_threads():
            torch.set_num_threads(threads)
        if not self._probing(cycle, update, updates):
            yield
            return
        start = time.perf_counter()
        yield
        self.timed(cycle, update, updates, time.perf_counter() - start)

    def timed(self, cycle: int, update: int, updates: int, seconds: float) -> None:
        """An update's seconds; after the probe's last, choose the faster count (ties: more threads)."""
        if not self._probing(cycle, update, updates):
            return
        if update == 0:
            self.samples = {self.most: [], 1: []}
        self.samples[self.for_update(cycle, update, updates)].append(seconds)
        if update == 2 * PROBE_UPDATES - 1:
            one, most = (statistics.median(self.samples[n]) for n in (1, self.most))
            self.choice = 1 if one < most else self.most
