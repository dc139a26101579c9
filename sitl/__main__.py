"""``python -m sitl``: the same as ``plumefleet sitl``. Started by ``plumefleet run``, it
first asks to die with the launcher (protocol/parent_death.py), before its imports."""

import sys

from protocol.parent_death import die_with_launcher

die_with_launcher()

from sitl.cli import main  # noqa: E402  (after: the launcher may die while this imports)

sys.exit(main())
