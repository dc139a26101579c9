import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

# `--rerun auto` spawns a viewer when a display exists; tests never do (DESIGN.md): with no
# display in the environment every child process only saves its recording.
for _name in ("DISPLAY", "WAYLAND_DISPLAY"):
    os.environ.pop(_name, None)
