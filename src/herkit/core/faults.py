"""Deterministic fault injection, for the fault matrix (tests/test_faults.py, docs/reliability.md).

Off unless the environment variable ``HERKIT_FAULT`` names a point; then the N-th time this process
passes that point, it does what the variable says:

    HERKIT_FAULT=checkpoint.replaced@3          SIGKILL this process the 3rd time it gets there
    HERKIT_FAULT=checkpoint.tmp@1:enospc        raise OSError(ENOSPC) there (a full disk)
    HERKIT_FAULT=checkpoint.tmp@1:erofs         raise OSError(EROFS) there (a read-only file system)
    HERKIT_FAULT=env.step@7:raise               raise RuntimeError there (an env that fails)
    HERKIT_FAULT=env.step@7:segv                die of SIGSEGV there (a crashing env in a worker)
    HERKIT_FAULT_RANK=1                         only in rank 1 of a multi-process run

The variable is inherited by every process a run starts (rollout workers, ranks, a sweep's runs),
so a point in a worker fires in the worker. Each point is named once in :data:`POINTS`.
"""

from __future__ import annotations

import errno
import os
import signal
from collections import Counter

POINTS = {
    "checkpoint.tmp": "a checkpoint file written and fsynced under its temp name, not yet renamed",
    "checkpoint.rotated": "the previous latest.pt renamed to latest.prev.pt, the new one not yet in place",
    "checkpoint.replaced": "the new checkpoint renamed into place, the manifest not yet updated",
    "buffer.tmp": "a replay buffer snapshot written under its temp name, not yet renamed",
    "checkpoint.latest": "latest.pt (with its buffer snapshot) written, best.pt not yet",
    "epoch.checkpointed": "an epoch's checkpoints written, its progress.csv row not yet",
    "cycle.collected": "a cycle's episodes collected, not yet stored in the buffer",
    "cycle.update": "between two learner updates of a cycle",
    "test.round": "between two rounds of an epoch's test episodes",
    "demos.saving": "an epoch's successful test episodes about to be written to the demo set",
    "env.step": "an env about to step (in the process that steps it: the learner's or a rollout worker)",
}
ACTIONS = ("kill", "segv", "enospc", "erofs", "raise")

_hits: Counter[str] = Counter()


def point(name: str) -> None:
    """A fault-injection point: nothing unless ``HERKIT_FAULT`` names it (one dictionary lookup)."""
    spec = os.environ.get("HERKIT_FAULT")
    if not spec:
        return
    target, _, action = spec.partition(":")
    where, _, count = target.partition("@")
    if where != name:
        return
    rank = os.environ.get("HERKIT_FAULT_RANK")
    if rank is not None and os.environ.get("RANK", "0") != rank:
        return
    _hits[name] += 1
    if _hits[name] != int(count or 1):
        return
    action = action or "kill"
    if action in ("kill", "segv"):
        os.kill(os.getpid(), signal.SIGKILL if action == "kill" else signal.SIGSEGV)
    if action == "enospc":
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if action == "erofs":
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))
    if action == "raise":
        raise RuntimeError(f"injected fault at {name}")
    raise ValueError(f"HERKIT_FAULT action must be one of {', '.join(ACTIONS)}, got {action!r}")
