"""scripted_pnp_demos: see herkit.lab.scripted_pnp (the program lives in the package, so that its tests import it)."""

import sys

from herkit.lab.scripted_pnp import main

if __name__ == "__main__":
    sys.exit(main())
