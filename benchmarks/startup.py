"""Start-up (issue 10 item 7): wall seconds from ``plumefleet run --drones N`` being started
to the ground station having heard every vehicle heart-beat, and what each kind of
process imports before it can work.

Each repeat starts ``plumefleet run`` as a user would (a new process, so the ground
station's own imports count), reads its stderr until the line ``-- vehicles: 1, ..., N``
(the mission's connect step: every vehicle has heart-beaten), takes that time, then stops
the run with SIGINT (it lands nothing: nothing has taken off yet) and waits for it to
exit. ``--outputs on`` keeps the default Rerun recording and zenoh bus, ``off`` passes
``--rerun off --zenoh off``; both are measured, alternating, in the same run.
``import_s``: ``python -X importtime`` for one vehicle's and the ground station's imports
(cumulative seconds of the top-level modules), the same run. Prints one JSON object.

    python benchmarks/startup.py [--drones 6] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.launcher import free_tcp_port

PLUMEFLEET = str(Path(sys.executable).with_name("plumefleet"))  # the console script
CONNECTED = re.compile(r"^-- vehicles: ")
TIMEOUT_S = 120.0

# what a vehicle process and the ground station import before they can work
IMPORTS = {
    "sitl": "import sitl.cli, sitl.vehicle",
    "gcs": "import gcs.cli, gcs.launcher, gcs.live.live_outputs",
}


def time_to_connected(drones: int, outputs_on: bool, out: Path) -> float:
    """Wall seconds from starting ``plumefleet run`` to its "-- vehicles:" line."""
    cmd = [PLUMEFLEET, "run", "--drones", str(drones), "--speedup", "1",
           "--out", str(out), "--seed", "0"]  # fmt: skip
    if outputs_on:
        cmd += ["--rerun", f"save:{out / 'copy.rrd'}", "--zenoh",
                f"tcp/127.0.0.1:{free_tcp_port()}"]  # fmt: skip
    else:
        cmd += ["--rerun", "off", "--zenoh", "off"]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if CONNECTED.match(line):
                return time.monotonic() - start
            if time.monotonic() - start > TIMEOUT_S:
                break
        raise RuntimeError(f"plumefleet run never connected its {drones} vehicles")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def import_seconds(statement: str) -> float:
    """Cumulative import time (s) of the top-level modules ``statement`` imports."""
    env = {**os.environ, "MAVLINK20": "1"}
    result = subprocess.run([sys.executable, "-X", "importtime", "-c", statement], env=env,
                            capture_output=True, text=True, check=True)  # fmt: skip
    total_us = 0
    for line in result.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit() and not parts[2].startswith("  "):
            total_us += int(parts[1])  # a top-level import (no indent): cumulative us
    return total_us / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    runs: dict[str, list[float]] = {"off": [], "on": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):  # off, on, on, off, ...: drift hits both alike
            for on in (False, True) if k % 2 == 0 else (True, False):
                out = Path(tmp) / f"{k}-{on}"
                runs["on" if on else "off"].append(
                    round(time_to_connected(args.drones, on, out), 3)
                )
    imports = {name: round(import_seconds(stmt), 3) for name, stmt in IMPORTS.items()}
    print(json.dumps({
        "benchmark": "startup",
        "drones": args.drones,
        "connected_wall_s": runs,
        "median_connected_wall_s": {k: statistics.median(v) for k, v in runs.items()},
        "import_s": imports,
        "load_average_1min": round(os.getloadavg()[0], 2),
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
