"""herkit: goal-conditioned RL with Hindsight Experience Replay (TD3, DDPG, SAC, TQC + HER).

``herkit.Policy`` and ``herkit.load_policy`` are imported on first use, so that
``import herkit.core.config`` (or any light module) does not pull in torch and gymnasium.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
__all__ = ["Policy", "load_policy", "__version__"]

if TYPE_CHECKING:
    from herkit.agents.policy import Policy, load_policy


def __getattr__(name: str) -> Any:
    if name in ("Policy", "load_policy"):
        from herkit.agents import policy

        return getattr(policy, name)
    raise AttributeError(f"module 'herkit' has no attribute {name!r}")
