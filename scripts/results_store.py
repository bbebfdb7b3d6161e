"""results_store: see herkit.lab.store (the program lives in the package, so that its tests import it)."""

import sys

from herkit.lab.store import main

if __name__ == "__main__":
    sys.exit(main())
