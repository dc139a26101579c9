"""Lockstep against free-running, on one scenario in one command (issue 10 items 1-3).

Flies the same small mission (three drones, ``ITERATIONS`` PSO iterations of the paper's
plume, start-up and landing included) with ``plumefleet run``, alternating ``ROUNDS`` times:
``--lockstep --speedup max``, free-running at the default speedup (1), and ``--lockstep
--speedup PACE`` (the clock paced). For each: the whole command's wall time, the mission's
sim time, the sim/wall ratio the ground station measured from the vehicles' clocks, and for
lockstep the barrier's figures (rounds, wall time per round, the largest spread of the
vehicles' clocks at a barrier). ``lockstep_vs_free`` is the free run's wall time over the
lockstep run's, median of the same-round ratios; ``repeats`` says whether every lockstep
run, ``max`` and paced, left byte-identical samples.csv (pacing must change nothing).
Prints one JSON object.
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.launcher import free_tcp_port  # noqa: E402

# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("lockstep `--speedup max`: whole command, s (run 1)", "runs.lockstep_max.0.command_wall_s"),
    ("lockstep `--speedup max`: whole command, s (run 2)", "runs.lockstep_max.1.command_wall_s"),
    (
        "free-running `--speedup 1`: whole command, s (run 1)",
        "runs.free_speedup_1.0.command_wall_s",
    ),
    ("free over lockstep wall time", "lockstep_vs_free"),
    (
        "lockstep: a round's median wall time, ms (run 1)",
        "runs.lockstep_max.0.clock.round_wall_ms.median",
    ),
    ("lockstep paced at 5: sim s per wall s (run 1)", "runs.lockstep_paced_5.0.sim_wall_ratio"),
    ("lockstep: largest clock skew at a barrier, s", "runs.lockstep_max.0.clock.skew_max_s"),
    ("lockstep: messages lost", "runs.lockstep_max.0.clock.lost_messages"),
    ("every lockstep run wrote the same samples.csv", "repeats"),
]
ROUNDS = 2
ITERATIONS = 12
PACE = 5.0
SCENARIO = f"""
[fleet]
start_ned = [[1.0, 15.0, -20.0], [1.0, -12.0, -12.0], [1.0, 5.0, -30.0]]
[search]
min_ned = [1.0, -30.0, -40.0]
max_ned = [1.0, 30.0, -5.0]
[pso]
max_iterations = {ITERATIONS}
"""


def fly(scenario: Path, out: Path, *clock: str) -> dict:
    """One ``plumefleet run`` with ``clock`` options; its figures."""
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"
    cmd = [sys.executable, "-m", "gcs.cli", "run", "--drones", "3", "--scenario", str(scenario),
           "--rerun", "off", "--zenoh", bus, "--out", str(out), *clock]  # fmt: skip
    start = time.monotonic()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    wall = time.monotonic() - start
    summary = json.loads((out / "summary.json").read_text())
    figures = {
        "exit": done.returncode,
        "command_wall_s": round(wall, 2),
        "sim_time_s": summary["sim_time_s"],
        "sim_wall_ratio": summary["sim_wall_ratio"],
        "samples_sha1": hashlib.sha1((out / "samples.csv").read_bytes()).hexdigest()[:12],
    }
    if summary["clock"]["lockstep"]:
        figures["clock"] = summary["clock"]
    else:
        figures["vehicle_max_lag_s"] = max(v["clock"]["max_lag_s"]
                                           for v in summary["vehicles"].values())  # fmt: skip
    return figures


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        scenario = Path(tmp) / "three.toml"
        scenario.write_text(SCENARIO)
        runs: dict[str, list[dict]] = {"lockstep_max": [], "free_speedup_1": [],
                                       f"lockstep_paced_{PACE:g}": []}  # fmt: skip
        options = {"lockstep_max": ("--lockstep", "--speedup", "max"),
                   "free_speedup_1": ("--free-running",),
                   f"lockstep_paced_{PACE:g}": ("--lockstep", "--speedup", str(PACE))}  # fmt: skip
        for i in tqdm(range(ROUNDS), desc="rounds", unit="round"):
            for name, clock in options.items():
                runs[name].append(fly(scenario, Path(tmp) / f"{name}-{i}", *clock))
    pairs = zip(runs["lockstep_max"], runs["free_speedup_1"], strict=True)
    ratios = [free["command_wall_s"] / ls["command_wall_s"] for ls, free in pairs]
    print(json.dumps({
        "machine": {"cpus": os.cpu_count(), "load_1min_at_end": os.getloadavg()[0]},
        "scenario": f"3 drones, {ITERATIONS} PSO iterations, take-off and landing included",
        "runs": runs,
        "lockstep_vs_free": round(statistics.median(ratios), 2),
        "repeats": len({r["samples_sha1"] for name, rs in runs.items() if "lockstep" in name
                        for r in rs}) == 1,
    }))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
