"""``plumefleet screenshot``: render a recording in a headless Rerun viewer to a PNG.

Runs ``rerun analytics disable``, starts ``rerun --bind 127.0.0.1 --headless --window-size
WxH`` on a free port, opens the recording, waits until it has loaded, puts the time cursor
on the last PSO iteration (or ``--at`` sim seconds) and saves the viewer's picture
(rerun-sdk's ViewerClient; ``rerun --screenshot-to`` alone paints before the data has
arrived). Headless rendering needs a Vulkan driver; on Debian the software one is
``apt-get install mesa-vulkan-drivers``. Not for tests: it starts the real viewer.
"""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

from gcs.child_process import stop_process_group
from gcs.launcher import free_tcp_port
from gcs.live.rerun_output import viewer_executable, viewer_url, wait_for_port

__all__ = ["ScreenshotError", "ScreenshotInputError", "last_iteration_time", "screenshot"]


class ScreenshotError(RuntimeError):
    """The viewer is missing or could not render; the message says why."""


class ScreenshotInputError(ScreenshotError):
    """A bad ``--size`` or a recording that is not there (a user's error: exit 2)."""


def last_iteration_time(rrd: Path) -> float | None:
    """sim_time (s) of the mission's last PSO iteration (its last swarm-spread row)."""
    from gcs.live.recording_reader import read_recording

    times = [r["sim_time"] for r in read_recording(rrd).rows.get("/metrics/swarm/spread", [])]
    return max(times) if times else None


def screenshot(rrd: Path, png: Path, size: str = "1400x900", at_s: float | None = None,
               settle_s: float = 4.0) -> Path:  # fmt: skip
    """Render ``rrd`` to ``png`` at ``size`` (WIDTHxHEIGHT); returns the PNG's path."""
    if not re.fullmatch(r"\d{2,5}x\d{2,5}", size):
        raise ScreenshotInputError(f"--size {size}: expected WIDTHxHEIGHT, e.g. 1400x900")
    if not rrd.is_file():
        raise ScreenshotInputError(f"{rrd}: no such recording")
    exe = viewer_executable()
    if exe is None:
        raise ScreenshotError("the rerun viewer is not installed (pip install rerun-sdk)")
    from rerun.experimental import ViewerClient

    subprocess.run([exe, "analytics", "disable"], capture_output=True, timeout=60, check=False)
    at_s = at_s if at_s is not None else last_iteration_time(rrd)
    port = free_tcp_port()
    viewer = subprocess.Popen([exe, "--bind", "127.0.0.1", "--headless", "--window-size", size,
                               "--port", str(port)], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              start_new_session=True)  # fmt: skip
    try:
        if not wait_for_port(port, 30.0, viewer):
            if viewer.poll() is None:
                stop_process_group(viewer)
            err = viewer.stderr.read().decode(errors="replace") if viewer.stderr else ""
            last = err.strip().splitlines()[-1] if err.strip() else "no output"
            raise ScreenshotError(f"the headless viewer did not start: {last} (no Vulkan "
                                  "driver? apt-get install mesa-vulkan-drivers)")  # fmt: skip
        client = ViewerClient.connect(viewer_url(port))
        client.open(str(rrd.resolve()))
        deadline = time.monotonic() + 60.0
        while client.get_state().loading and time.monotonic() < deadline:
            time.sleep(0.2)
        if at_s is not None:
            client.set_time("sim_time", duration=at_s, play_state="paused")
        time.sleep(settle_s)  # let the viewer lay out and the start-up notices fade
        png.parent.mkdir(parents=True, exist_ok=True)
        client.save_screenshot(str(png.resolve()))
    finally:
        stop_process_group(viewer)
    if not png.is_file():
        raise ScreenshotError("the viewer wrote no image")
    return png
