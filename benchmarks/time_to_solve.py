"""Time to solve (the performance protocol): herkit.lab.solve with this directory's SB3 epoch as the clock.

    python benchmarks/time_to_solve.py experiments/time-to-solve-push.toml --baseline fp32 \
        -o docs/benchmarks/time-to-solve-push

See herkit.lab.solve for the protocol and every option (``--help``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # epoch_bench, beside this program

from herkit.lab.solve import main  # noqa: E402


def time_sb3_epoch(env_id: str, seed: int) -> float:
    """One SB3 TD3+HER paper epoch of ``env_id``, in seconds: the machine's clock."""
    from epoch_bench import time_sb3

    return float(time_sb3(env_id, 50, seed)["seconds"])


if __name__ == "__main__":
    sys.exit(main(clock=time_sb3_epoch))
