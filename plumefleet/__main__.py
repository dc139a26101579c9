"""``python -m plumefleet``: the same as ``plumefleet``."""

import sys

from plumefleet.cli import main

if __name__ == "__main__":
    sys.exit(main())
