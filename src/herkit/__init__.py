"""herkit: goal-conditioned RL with Hindsight Experience Replay (DDPG+HER, TD3+HER)."""

from __future__ import annotations

from pathlib import Path

__version__ = "0.1.0"


def resolve_checkpoint(path: str | Path, which: str = "best") -> Path:
    """A run directory (its ``checkpoints/WHICH.pt``) or a checkpoint file, as a file path."""
    from herkit.checkpoint import CheckpointError

    path = Path(path)
    if path.is_dir():
        candidate = path / "checkpoints" / f"{which}.pt"
        if not candidate.exists() and not candidate.with_name(f"{which}.prev.pt").exists():
            raise CheckpointError(f"{path} has no checkpoints/{which}.pt (is it a herkit run directory?)")
        return candidate
    if not path.exists():
        raise CheckpointError(f"no run directory or checkpoint at {path}")
    return path


def load_policy(path: str | Path, which: str = "best", device: str = "cpu") -> Policy:
    """Load the deterministic Policy of a run directory (``best`` or ``latest``) or a checkpoint file."""
    from herkit import checkpoint
    from herkit.policy import Policy

    state = checkpoint.load(resolve_checkpoint(path, which))
    return Policy.from_state_dict(state["policy"], device)


from herkit.policy import Policy  # noqa: E402

__all__ = ["Policy", "load_policy", "__version__"]
