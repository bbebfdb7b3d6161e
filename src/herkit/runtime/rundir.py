"""A run directory: where each file of a run lives, and the run's metadata files.

::

    runs/NAME/
      config.json      resolved config, env spec, versions, git commit, command line, device
      config.toml      the same config as a commented TOML file (loadable with --config)
      progress.csv     one row per epoch
      tb/              TensorBoard event files
      demos/           --record-demos: the run's successful test episodes (a Minari dataset)
      checkpoints/     latest.pt (+ buffer-*.npz), best.pt, *.prev.pt, manifest.json; rankR/ for rank R > 0
      policy.pt        in a run restored from a results tree (scripts/results_store.py): the
                       `herkit export` of its latest checkpoint, which is not kept there
      .lock            held (flock) by the process training the run, so that no second one writes
                       into it; the kernel drops it when that process ends, however it ends

Every command that reads or writes a run's files takes the paths from here.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from herkit.core.config import Config, describe
from herkit.core.errors import UsageError
from herkit.core.files import atomic_write_text
from herkit.core.spec import EnvSpec
from herkit.runtime.checkpoint import CheckpointError

CHECKPOINTS = "checkpoints"
EXPORTED_POLICY = "policy.pt"  # a restored run's `herkit export` of its latest checkpoint
LOCK = ".lock"


class RunInUse(UsageError):
    """Another process is training into the run directory."""


@dataclass(frozen=True)
class RunDir:
    path: Path

    @property
    def progress(self) -> Path:
        return self.path / "progress.csv"

    @property
    def config_json(self) -> Path:
        return self.path / "config.json"

    @property
    def tensorboard(self) -> Path:
        return self.path / "tb"

    @property
    def demos(self) -> Path:
        return self.path / "demos"

    def checkpoints(self, rank: int = 0) -> Path:
        """Rank 0's checkpoints (the ones eval, render and load_policy read), or another rank's own."""
        root = self.path / CHECKPOINTS
        return root if rank == 0 else root / f"rank{rank}"

    def latest(self, rank: int = 0) -> Path:
        return self.checkpoints(rank) / "latest.pt"

    def has_checkpoint(self) -> bool:
        """Whether a checkpoint was ever completed here (latest.pt, or latest.prev.pt after a kill that
        left the new one half in place)."""
        return self.latest().exists() or self.latest().with_name("latest.prev.pt").exists()

    @property
    def exported_policy(self) -> Path:
        return self.path / EXPORTED_POLICY

    @contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the run's lock while training into it; RunInUse if another process holds it.

        An advisory ``flock`` on ``.lock``: the kernel releases it when its holder exits (even on
        SIGKILL), so there are no stale locks to clean up. The file names the holder for the message.
        """
        self.path.mkdir(parents=True, exist_ok=True)
        path = self.path / LOCK
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = path.read_text().strip() or "another process"
                raise RunInUse(
                    f"{self.path} is being trained by {holder}; wait for it to end or stop it first"
                ) from None
            os.ftruncate(fd, 0)
            os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
            yield
        finally:
            os.close(fd)  # closing the descriptor releases the lock

    def write_metadata(self, config: Config, spec: EnvSpec, device: str, threads: int, argv: list[str]) -> None:
        """config.json (everything needed to know how the run was made) and config.toml."""
        self.path.mkdir(parents=True, exist_ok=True)
        meta = {
            "config": config.to_dict(),
            "env_spec": dataclasses.asdict(spec),
            "versions": versions(),
            "git_commit": git_commit(),
            "argv": argv,
            "device": device,
            "torch_threads": threads,
        }
        atomic_write_text(self.config_json, json.dumps(meta, indent=2))
        atomic_write_text(self.path / "config.toml", describe(config) + "\n")


def default_run_dir(config: Config) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.env.env_id.replace(':', '.')}-{config.agent.algo}-s{config.train.seed}-{stamp}"


def resolve_checkpoint(path: str | Path, which: str = "best") -> Path:
    """A run directory (its ``checkpoints/WHICH.pt``) or a checkpoint file, as a file path."""
    path = Path(path)
    if path.is_dir():
        candidate = RunDir(path).checkpoints() / f"{which}.pt"
        if not candidate.exists() and not candidate.with_name(f"{which}.prev.pt").exists():
            raise CheckpointError(f"{path} has no {CHECKPOINTS}/{which}.pt (is it a herkit run directory?)")
        return candidate
    if not path.exists():
        raise CheckpointError(f"no run directory or checkpoint at {path}")
    return path


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for name in ("herkit", "torch", "numpy", "gymnasium", "gymnasium-robotics", "mujoco"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_commit() -> str | None:
    """The commit herkit runs from, with ``-dirty`` if its tree has changes (None outside git)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        )
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None
