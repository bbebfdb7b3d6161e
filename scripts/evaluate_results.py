"""evaluate_results: see herkit.lab.reevaluate (the program lives in the package, so that its tests import it)."""

import sys

from herkit.lab.reevaluate import main

if __name__ == "__main__":
    sys.exit(main())
