"""The generality benchmark (issue 35): goal envs beyond Fetch, herkit against SB3 at one env-step budget.

    python benchmarks/generality.py experiments/generality.toml -o docs/results/generality

See herkit.lab.generality for what it runs and every option (``--help``).
"""

from __future__ import annotations

import sys

from herkit.lab.generality import main

if __name__ == "__main__":
    sys.exit(main())
