"""A run's counters and its per-epoch numbers: what progress.csv rows hold and how they are made.

A row's metrics are epoch means of what the learner's updates returned (summed as tensors, so that
no update waits for the device); under torchrun every rank's means are averaged into the run's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from herkit.runtime import distributed

BASE_METRICS = ("train/success_rate", "loss/critic", "loss/actor", "q/mean")  # every learner's, every row
DEMO_METRICS = ("demo/bc_loss", "demo/q_filter_pass")  # what a learner's BC term returns


@dataclass
class EpochAccumulator:
    """Sums of per-update metrics within an epoch (tensors: no device sync per update)."""

    sums: dict[str, Any] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def add(self, metrics: dict[str, Any]) -> None:
        for key, value in metrics.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
            self.counts[key] = self.counts.get(key, 0) + 1

    def mean(self, key: str) -> float:
        if not self.counts.get(key):
            return float("nan")
        return float(self.sums[key]) / self.counts[key]

    def state_dict(self) -> dict[str, Any]:
        return {"sums": {k: float(v) for k, v in self.sums.items()}, "counts": dict(self.counts)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> EpochAccumulator:
        return cls(sums=dict(state["sums"]), counts=dict(state["counts"]))


@dataclass
class Progress:
    """Counters saved with every checkpoint; ``cycle`` > 0 means mid-epoch."""

    epoch: int = 0  # completed epochs
    cycle: int = 0  # completed cycles of the epoch in progress
    env_steps: int = 0
    wall_s: float = 0.0
    best_success: float = -1.0
    rows: list[dict[str, Any]] = field(default_factory=list)


def solved(rows: list[dict[str, Any]], stop_at_success: float | None) -> bool:
    """Whether a run with these progress rows stopped on reaching ``stop_at_success``."""
    return stop_at_success is not None and bool(rows) and rows[-1]["test/success_rate"] >= stop_at_success


def epoch_row(
    progress: Progress,
    acc: EpochAccumulator,
    epoch_s: float,
    test_success: float,
    test_return: float,
    counters: dict[str, int],
    extra: list[str],
) -> dict[str, Any]:
    """The progress.csv row of the epoch just finished: counters, test results, the epoch means of every
    learner's metrics and of ``extra`` (an algorithm's own, the BC term's) where they were logged."""
    row: dict[str, Any] = {
        "epoch": progress.epoch,
        "env_steps": progress.env_steps,
        "updates": counters["updates"],
        "wall_s": round(progress.wall_s, 3),
        "epoch_s": round(epoch_s, 3),
        "test/success_rate": test_success,
        "test/mean_return": test_return,
        **{key: acc.mean(key) for key in BASE_METRICS},
        "buffer/episodes": counters["buffer/episodes"],
    }
    row.update({key: acc.mean(key) for key in extra if key in acc.counts or key in DEMO_METRICS})
    row.update({k: v for k, v in counters.items() if k not in row})
    return row


def mean_over_ranks(row: dict[str, Any], extra: list[str], size: int) -> None:
    """Average the row's metrics (and sum its buffer size) over the ``size`` ranks, in place."""
    keys = [k for k in (*BASE_METRICS, *extra) if k in row]
    values = distributed.all_sum(np.array([row[k] for k in keys] + [row["buffer/episodes"]]))
    row.update({k: float(v) / size for k, v in zip(keys, values[:-1], strict=True)})
    row["buffer/episodes"] = int(values[-1])
