"""Start-up (issue 10 item 7): wall seconds from ``plumefleet run --drones N`` being started
to the ground station having heard every vehicle heart-beat, and what each kind of
process imports before it can work.

Each repeat starts ``plumefleet run`` as a user would (a new process, so the ground
station's own imports count), reads its stderr until the line ``-- vehicles: 1, ..., N``
(the mission's connect step: every vehicle has heart-beaten), takes that time, then stops
the run with SIGINT (it lands nothing: nothing has taken off yet) and waits for it to
exit. ``--outputs on`` keeps the default Rerun recording and zenoh bus, ``off`` passes
``--rerun off --zenoh off``; both are measured, alternating, in the same run.
``--baseline DIR``: another source tree (e.g. the last commit's: ``git archive HEAD | tar -x
-C DIR``) is measured too, its runs alternating with this tree's, and the ratio of the
medians reported (same run, same load). ``gcs_ready_wall_s``: to the line ``-- mission:
connect`` (the ground station has opened its links). ``cpu_to_connected_s``: CPU seconds
the ground station and its vehicles had spent at the "-- vehicles:" line (on a loaded
machine far steadier than wall time; on 2 idle cores the wall time cannot be below half).
``import_s``: ``python -X importtime``
for one vehicle's and the ground station's imports (cumulative seconds of the top-level
modules), the same run. Prints one JSON object.

    python benchmarks/startup.py [--drones 6] [--repeats 3] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.launcher import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
CONNECTED = re.compile(r"^-- vehicles: ")
GCS_READY = re.compile(r"^-- mission: connect")
# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("drones", "drones"),
    ("to every vehicle heard, outputs off, s (median)", "median_connected_wall_s.off"),
    ("to every vehicle heard, outputs on, s (median)", "median_connected_wall_s.on"),
    ("to the ground station's first line, outputs off, s", "median_gcs_ready_wall_s.off"),
    ("to the ground station's first line, outputs on, s", "median_gcs_ready_wall_s.on"),
    ("CPU to every vehicle heard, outputs off, s", "median_cpu_to_connected_s.off"),
    ("a vehicle's imports, s", "import_s.sitl"),
    ("the ground station's imports, s", "import_s.gcs"),
]
TIMEOUT_S = 120.0

# what a vehicle process and the ground station import before they can work
IMPORTS = {
    "sitl": "import sitl.cli, sitl.vehicle",
    "gcs": "import gcs.cli, gcs.launcher, gcs.live.live_outputs",
}


def time_to_connected(drones: int, outputs_on: bool, out: Path, tree: Path) -> dict[str, float]:
    """Wall seconds from starting ``plumefleet run`` (of source tree ``tree``) to its
    "-- mission: connect" (``ready``) and its "-- vehicles:" line (``connected``), and the
    CPU seconds (user + system) the ground station and its vehicles had spent by then
    (``cpu``: what start-up costs, far less sensitive to the machine's load than wall time)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}  # its vehicles inherit it
    cmd = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main())",
           "run", "--drones", str(drones), "--speedup", "1", "--out", str(out),
           "--seed", "0"]  # fmt: skip
    if outputs_on:
        cmd += ["--rerun", f"save:{out / 'copy.rrd'}", "--zenoh",
                f"tcp/127.0.0.1:{free_tcp_port()}"]  # fmt: skip
    else:
        cmd += ["--rerun", "off", "--zenoh", "off"]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            env=env, cwd=out.parent)  # fmt: skip
    times = {"ready": math.nan}
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if GCS_READY.match(line):
                times["ready"] = time.monotonic() - start
            if CONNECTED.match(line):
                times["connected"] = time.monotonic() - start
                times["cpu"] = sum(_cpu_s(pid) for pid in [proc.pid, *_children(proc.pid)])
                break
            if time.monotonic() - start > TIMEOUT_S:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    if "connected" not in times:
        raise RuntimeError(f"plumefleet run never connected its {drones} vehicles")
    return times


def _stat(pid: int) -> list[str]:
    """/proc/PID/stat's fields after the command name (field 3 on: state, ppid, ...)."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of live process ``pid`` so far (0 if it has gone)."""
    try:
        fields = _stat(pid)
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    """The live child processes of ``pid``."""
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int(_stat(int(entry.name))[1]) == pid:
                    kids.append(int(entry.name))
            except OSError:
                continue
    return kids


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
    parser.add_argument("--baseline", type=Path, default=None, metavar="DIR")
    args = parser.parse_args()
    trees = {"this": ROOT}
    if args.baseline is not None:
        trees["baseline"] = args.baseline.resolve()
    kinds = ("connected", "ready", "cpu")
    runs = {t: {k: {"off": [], "on": []} for k in kinds} for t in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for k in tqdm(range(args.repeats), desc="repeats", unit="repeat"):  # off, on, on, off
            for on in (False, True) if k % 2 == 0 else (True, False):
                for name in trees if k % 2 == 0 else reversed(trees):
                    out = Path(tmp) / f"{k}-{on}-{name}"
                    times = time_to_connected(args.drones, on, out, trees[name])
                    for kind in kinds:
                        runs[name][kind]["on" if on else "off"].append(round(times[kind], 3))
    imports = {name: round(import_seconds(stmt), 3) for name, stmt in IMPORTS.items()}

    def report(name: str) -> dict:
        r = runs[name]
        return {
            "connected_wall_s": r["connected"],
            "median_connected_wall_s": _medians(r["connected"]),
            "median_gcs_ready_wall_s": _medians(r["ready"]),
            "median_cpu_to_connected_s": _medians(r["cpu"]),
        }

    result = {"benchmark": "startup", "drones": args.drones, **report("this"),
              "import_s": imports}  # fmt: skip
    if args.baseline is not None:
        this, base = result, report("baseline")
        result["baseline"] = {"tree": str(trees["baseline"]), **base}
        result["baseline_over_this"] = {
            key: {o: round(base[key][o] / this[key][o], 2) for o in ("off", "on")}
            for key in ("median_connected_wall_s", "median_cpu_to_connected_s")
        }
    result["load_average_1min"] = round(os.getloadavg()[0], 2)
    result["cpus"] = os.cpu_count()
    print(json.dumps(result, indent=2))


def _medians(by_outputs: dict[str, list[float]]) -> dict[str, float]:
    return {k: statistics.median(v) for k, v in by_outputs.items()}


if __name__ == "__main__":
    main()
