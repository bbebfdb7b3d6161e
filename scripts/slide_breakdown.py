"""slide_breakdown: see herkit.lab.slide_breakdown (the program lives in the package, so that its tests import it)."""

import sys

from herkit.lab.slide_breakdown import main

if __name__ == "__main__":
    sys.exit(main())
