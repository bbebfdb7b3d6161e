import sys

from herkit.cli import main

sys.exit(main())
