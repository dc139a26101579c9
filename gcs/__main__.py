"""``python -m gcs``: the same as ``plumefleet gcs``."""

import sys

from gcs.cli import main

if __name__ == "__main__":
    sys.exit(main(["gcs", *sys.argv[1:]]))
