"""Run logs: progress.csv (rewritten atomically each epoch), TensorBoard, console lines."""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from herkit.core.files import atomic_write_text

COLUMNS = (
    "epoch",
    "env_steps",
    "updates",
    "wall_s",
    "epoch_s",
    "test/success_rate",
    "test/mean_return",
    "train/success_rate",
    "loss/critic",
    "loss/actor",
    "q/mean",
    "buffer/episodes",
)


def write_progress(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Write all rows; atomic, so a crash leaves the previous complete file."""
    columns = list(COLUMNS) + sorted({k for r in rows for k in r} - set(COLUMNS))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _fmt(row.get(k)) for k in columns})
    atomic_write_text(path, buf.getvalue())


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return "" if value is None else value


def read_progress(path: Path) -> list[dict[str, float]]:
    """Read a progress.csv into rows of floats (empty cells become NaN)."""
    with open(path, newline="") as f:
        return [{k: float(v) if v != "" else math.nan for k, v in row.items()} for row in csv.DictReader(f)]


def _after_existing_events(directory: Path) -> None:
    """Readers take event files in name order, and a name starts with the second it was made in, then a
    per-process counter that sorts 10 before 9: a writer made in the same second as an earlier one of
    this process (a quick resume from Python) could sort first, and its purge of the resumed epochs
    would be undone. Wait (at most a second) until this writer's name sorts after every existing one."""
    stamps = [
        int(p.name.split(".")[3]) for p in directory.glob("events.out.tfevents.*") if p.name.split(".")[3].isdigit()
    ]
    while stamps and int(time.time()) <= max(stamps):
        time.sleep(0.05)


class TensorBoard:
    """Scalars per epoch; on resume, events after the resumed epoch are purged, never duplicated."""

    def __init__(self, directory: Path | None, purge_step: int | None) -> None:
        """``directory=None`` logs nothing (the ranks other than 0 of a distributed run)."""
        from torch.utils.tensorboard import SummaryWriter

        if directory is not None:
            _after_existing_events(directory)
        self.writer = SummaryWriter(str(directory), purge_step=purge_step) if directory is not None else None

    def log(self, row: dict[str, Any]) -> None:
        if self.writer is None:
            return
        step = int(row["epoch"])
        for key, value in row.items():
            if key != "epoch" and isinstance(value, (int, float)) and math.isfinite(value):
                self.writer.add_scalar(key, value, step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def summary_line(row: dict[str, Any], epochs: int) -> str:
    width = len(str(epochs))
    return (
        f"epoch {int(row['epoch']):>{width}}/{epochs} | steps {int(row['env_steps']):>9,} | "
        f"test {row['test/success_rate']:.3f} | train {row['train/success_rate']:.3f} | "
        f"critic {row['loss/critic']:.4f} | Q {row['q/mean']:7.3f} | {row['epoch_s']:6.1f} s"
    )
