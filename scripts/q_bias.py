"""A run's critic against the returns its own policy gets (issue 31's pessimism hypothesis): see
herkit.lab.q_bias.

    .venv/bin/python scripts/q_bias.py runs/sweeps/td3-pnp/FetchPickAndPlace-v4/TD3-noise0/s1 --episodes 40
"""

import sys

from herkit.lab.q_bias import main

if __name__ == "__main__":
    sys.exit(main())
