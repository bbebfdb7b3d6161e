"""A run's policy as a file: :func:`load_policy` (``herkit.load_policy``) from a run directory, a
checkpoint or an exported policy, and :func:`export_policy` (``herkit export``)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from herkit.agents.policy import Policy
from herkit.core.files import atomic_write
from herkit.runtime import checkpoint
from herkit.runtime.rundir import resolve_checkpoint


def load_policy(path: str | Path, which: str = "best", device: str = "cpu") -> Policy:
    """Load the deterministic Policy of a run directory (``best`` or ``latest``), a checkpoint file,
    or a policy file written by ``herkit export``."""
    state = checkpoint.load(resolve_checkpoint(path, which))
    return Policy.from_state_dict(state["policy"], device)


def export_policy(path: Path, which: str, out: Path) -> Path:
    """Write the policy of a run's ``which`` checkpoint (or of a checkpoint file) to ``out``: actor,
    normaliser statistics, env spec and where it came from; no optimiser state, no buffer."""

    from herkit import __version__

    ckpt = resolve_checkpoint(path, which)
    state = checkpoint.load(ckpt)
    progress = state.get("progress", {})
    rows = progress.get("rows") or []
    epoch = progress.get("epoch")
    row: dict[str, Any] = next((r for r in rows if r.get("epoch") == epoch), {})
    exported = {
        "format_version": checkpoint.FORMAT_VERSION,
        "herkit_version": __version__,
        "env_id": state["policy"]["spec"]["env_id"],
        "policy": state["policy"],
        "progress": {"epoch": epoch},
        "config": {"agent": {"algo": state.get("config", {}).get("agent", {}).get("algo", "?")}},
        "exported_from": {
            "checkpoint": str(ckpt),
            "epoch": epoch,
            "test_success_rate": row.get("test/success_rate"),
            "herkit_version": state.get("herkit_version"),
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(exported, buf)
    atomic_write(out, lambda f: f.write(buf.getvalue()))
    return out
