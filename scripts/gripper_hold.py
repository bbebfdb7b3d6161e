"""How hard a PickAndPlace policy holds the block while it is lifted: see herkit.lab.gripper_hold (the
program lives in the package, so that its tests import it).

    .venv/bin/python scripts/gripper_hold.py docs/results/*/FetchPickAndPlace-v4/*/s1/policy.pt --episodes 40
"""

import sys

from herkit.lab.gripper_hold import main

if __name__ == "__main__":
    sys.exit(main())
