"""A training run's checkpoint files: writing them at cycle and epoch boundaries, finding the one to resume.

Each rank writes ``latest.pt`` (the whole training state) with a snapshot of its replay buffer
(``buffer-eEPOCH-cCYCLE.npz``, named by position, the previous one kept so that ``latest.prev.pt``
stays resumable); rank 0 also writes ``best.pt`` (no buffer) at each new best test success.
"""

from __future__ import annotations

import dataclasses
import errno
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from herkit.core import faults
from herkit.core.config import Config, from_dict
from herkit.core.errors import TrainingError
from herkit.core.files import sha256_file
from herkit.data.replay import ReplayBuffer
from herkit.runtime import checkpoint, distributed
from herkit.runtime.checkpoint import CheckpointError
from herkit.runtime.distributed import SINGLE, World
from herkit.runtime.progress import EpochAccumulator, Progress
from herkit.runtime.rundir import RunDir

if TYPE_CHECKING:
    from herkit.runtime.trainer import Trainer


class Checkpoints:
    """One rank's checkpoint files of a run."""

    def __init__(self, run: RunDir, world: World, save_buffer: bool) -> None:
        self.run, self.dir = run, run.checkpoints(world.rank)
        self.main, self.save_buffer = world.main, save_buffer
        self.buffer_file: str | None = None  # the snapshot that latest.pt names

    def save(self, state: dict[str, Any], buffer: ReplayBuffer, position: tuple[int, int], best: bool) -> None:
        """latest.pt with a buffer snapshot and, if ``best`` (rank 0), best.pt. A failed write
        (a full disk, say) raises TrainingError and leaves the previous files intact."""
        self.guard(lambda: self._save(state, buffer, position, best))

    def guard(self, write: Callable[[], None]) -> None:
        """Run one of the run's writes; a failed one (a full disk, a read-only file system) becomes one
        line that names the directory and what to do, the previous files intact."""
        try:
            write()
        except OSError as exc:
            where = exc.filename or self.dir
            advice = {errno.ENOSPC: "free some space", errno.EDQUOT: "free some space (disk quota)",
                      errno.EROFS: "make it writable", errno.EACCES: "make it writable"}.get(
                          exc.errno or 0, "fix the cause")  # fmt: skip
            raise TrainingError(
                f"cannot write {where}: {exc.strerror or exc}; the last good checkpoint in {self.dir} is intact; "
                f"{advice}, then continue with: herkit train --resume {self.run.path}"
            ) from None

    def _save(self, state: dict[str, Any], buffer: ReplayBuffer, position: tuple[int, int], best: bool) -> None:
        sha, previous = None, None
        if self.save_buffer:
            name = f"buffer-e{position[0]:04d}-c{position[1]:03d}.npz"
            sha = checkpoint.save_arrays(self.dir / name, buffer.state_arrays())
            previous, self.buffer_file = self.buffer_file, name
        else:
            self.buffer_file = None
        snapshot = {"file": self.buffer_file if sha else None, "sha256": sha, "episodes": len(buffer)}
        checkpoint.save(self.dir / "latest.pt", {**state, "buffer": snapshot})
        faults.point("checkpoint.latest")
        if best and self.main:  # the policy and state at the best test success; no buffer snapshot
            self.save_best(state, len(buffer))
        for path in self.dir.glob("buffer-*.npz"):
            if path.name not in {self.buffer_file, previous}:
                path.unlink(missing_ok=True)

    def save_best(self, state: dict[str, Any], episodes: int) -> None:
        checkpoint.save(self.dir / "best.pt", {**state, "buffer": {"file": None, "sha256": None, "episodes": episodes}})

    def complete_epoch_end(self, state: dict[str, Any], episodes: int) -> None:
        """On resume at an epoch boundary: if that epoch was a new best but a kill came between its
        latest.pt and its best.pt, write best.pt now (from the same state), as the epoch would have."""
        progress = state["progress"]
        rows = progress["rows"]
        if not self.main or progress["cycle"] != 0 or not rows:
            return
        if not rows[-1]["test/success_rate"] >= progress["best_success"]:  # not a best (or NaN: no tests)
            return
        if checkpoint.recorded_epoch(self.dir / "best.pt") != progress["epoch"]:
            self.guard(lambda: self.save_best(state, episodes))

    def load_buffer(self, state: dict[str, Any], buffer: ReplayBuffer) -> bool:
        """Fill ``buffer`` from the snapshot ``state`` names; False if it was saved without one."""
        info = state["buffer"]
        if not info["file"]:
            return False
        buffer.load_state_arrays(checkpoint.load_arrays(self.dir / info["file"], info["sha256"]))
        self.buffer_file = info["file"]
        return True


def processes_of(run_dir: Path) -> int:
    """How many processes trained ``run_dir`` (from rank 0's latest checkpoint)."""
    if not run_dir.is_dir():
        raise CheckpointError(f"no run directory at {run_dir}")
    state = checkpoint.load(RunDir(run_dir).latest())
    return int(state.get("world", {}).get("size", 1))


def _buffer_problem(directory: Path, state: dict[str, Any]) -> str | None:
    """Why the buffer snapshot a checkpoint names cannot be used (missing, or not its checksum), or None."""
    info = state.get("buffer", {})
    if not info.get("file"):
        return None
    path = directory / info["file"]
    if not path.is_file():
        return f"{path.name} (the replay buffer of {directory / 'latest.pt'}) is missing"
    if info.get("sha256") and sha256_file(path) != info["sha256"]:
        return f"{path.name} does not match the checksum its checkpoint recorded (corruption)"
    return None


def _with_good_buffer(path: Path, state: dict[str, Any]) -> dict[str, Any]:
    """``state``, or the previous checkpoint if ``state``'s buffer snapshot is bad (never a resume that
    silently differs); a CheckpointError if neither has a good one."""
    problem = _buffer_problem(path.parent, state)
    if problem is None:
        return state
    previous = path.with_name("latest.prev.pt")
    if previous.is_file() and path.name == "latest.pt":
        older = checkpoint.load(previous)
        if _buffer_problem(path.parent, older) is None:
            checkpoint.warn_once(f"{problem}; using the previous checkpoint {previous}")
            return older
    raise CheckpointError(f"cannot resume from {path.parent}: {problem}, and no earlier checkpoint has a good one")


def load_resume_state(run_dir: Path, world: World = SINGLE) -> tuple[Config, dict[str, Any]]:
    """The config and state to resume ``run_dir`` from its latest good checkpoint.

    Under torchrun the ranks must resume from the same cycle boundary. A kill while they were
    writing can leave some a checkpoint ahead; those fall back to their previous one.
    """
    if not run_dir.is_dir():
        raise CheckpointError(f"no run directory at {run_dir}")
    run = RunDir(run_dir)
    path = run.latest(world.rank)
    if world.rank > 0 and not path.exists() and not path.with_name("latest.prev.pt").exists():
        path = run.latest()  # no checkpoint of this rank: rank 0's says why
    state = _with_good_buffer(path, checkpoint.load(path))
    trained_by = int(state.get("world", {}).get("size", 1))
    if trained_by != world.size:  # every rank sees this before the first collective
        raise CheckpointError(
            f"{run_dir} was trained by {trained_by} process(es); resume it with as many "
            f"(herkit train --resume starts them itself), not {world.size}"
        )
    if world.size == 1:
        return from_dict(state["config"]), state

    def position(s: dict[str, Any]) -> tuple[int, int]:
        return int(s["progress"]["epoch"]), int(s["progress"]["cycle"])

    common = min(distributed.gather_objects(position(state)))
    previous = path.with_name("latest.prev.pt")
    if position(state) != common and previous.exists():
        state = _with_good_buffer(previous, checkpoint.load(previous))
    positions = distributed.gather_objects(position(state))
    if len(set(positions)) > 1:
        raise CheckpointError(
            f"the ranks' checkpoints in {run_dir} are at different points (epoch, cycle): {positions}"
        )
    return from_dict(state["config"]), state


def capture(trainer: Trainer) -> dict[str, Any]:
    """A trainer's whole state but its replay buffer (snapshotted beside it): config, policy (actor and
    normaliser), learner, every random stream, counters and the epoch's metric sums so far."""
    from herkit import __version__

    return {
        "herkit_version": __version__,
        "env_id": trainer.spec.env_id,
        "config": trainer.config.to_dict(),
        "policy": trainer.policy.state_dict(),
        "learner": trainer.learner.state_dict(),
        "rngs": {name: rng.bit_generator.state for name, rng in trainer.rngs.items()},
        "torch_rng": torch.get_rng_state(),
        "progress": dataclasses.asdict(trainer.progress),
        "accumulator": trainer.accumulator.state_dict(),
        "world": {"rank": trainer.world.rank, "size": trainer.world.size},
    }


def restore(trainer: Trainer, state: dict[str, Any]) -> None:
    """The inverse of :func:`capture`, and the replay buffer from its snapshot."""
    saved = state["config"]["env"]["env_id"]
    if saved != trainer.spec.env_id:
        raise CheckpointError(f"checkpoint is for {saved}, not {trainer.spec.env_id}")
    if state.get("world", {"size": 1})["size"] != trainer.world.size:
        raise CheckpointError(f"checkpoint is from a run of {state['world']['size']} processes")
    trainer.learner.load_state_dict(state["learner"])
    trainer.normalizer.load_state_dict(state["policy"]["normalizer"])
    for name, rng in trainer.rngs.items():
        rng.bit_generator.state = state["rngs"][name]
    torch.set_rng_state(state["torch_rng"])
    trainer.progress = Progress(**state["progress"])
    trainer.accumulator = EpochAccumulator.from_state(state["accumulator"])
    if trainer.recorder is not None:
        trainer.recorder.restore(trainer.progress.epoch)
    trainer.checkpoints.complete_epoch_end(capture(trainer), int(state["buffer"]["episodes"]))
    if not trainer.checkpoints.load_buffer(state, trainer.buffer):
        trainer.echo(
            "resume: checkpoint has no replay buffer snapshot (--no-save-buffer); the buffer refills from scratch, "
            f"so this run will not match an uninterrupted one ({state['buffer']['episodes']} episodes lost)"
        )
