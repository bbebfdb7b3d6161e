"""pnp_breakdown: see herkit.lab.pnp_breakdown (the program lives in the package, so that its tests import it)."""

import sys

from herkit.lab.pnp_breakdown import main

if __name__ == "__main__":
    sys.exit(main())
