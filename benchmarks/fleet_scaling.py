"""Fleet scaling (issue 10 item 6): drone-seconds simulated per wall second against the
fleet size N, in lockstep at ``--speedup max``, and the ground station's tick lateness
against N with free-running vehicles at real time; a PNG plot of both.

Every figure comes from a whole ``plumefleet run`` as a user starts it (real sitl
processes, MAVLink over UDP on 127.0.0.1, the bus on a free port, ``--rerun off``), on a
short mission (``--iterations`` PSO iterations, then hold). A run still going after
``--max-wall`` seconds is stopped with SIGINT; its summary.json (written on the way out)
still holds how far it got. Per N:

- ``lockstep``: ``plumefleet run --drones N --lockstep --speedup max``;
  ``drone_s_per_wall_s`` = N x sim_time_s / wall_time_s of the summary (the whole mission
  from connect on, start-up and configure included), ``completed`` whether it got to the
  end before ``--max-wall``;
- ``free``: ``plumefleet run --drones N --speedup 1``; ``sim_wall_ratio`` as the ground
  station measured it from the vehicles' own clocks (1.0: real time held),
  ``tick_late_ms`` its search loop's lateness (wall ms: mean, p99, max), ``lost`` how often
  any vehicle was dropped as silent, ``drone_s_per_wall_s`` as above.

Sizes run in the order given, lockstep then free for each N; the load average before each
run is kept beside it (this machine is shared: compare figures within one run). Prints one
JSON object; ``--plot FILE`` also draws it.

    python benchmarks/fleet_scaling.py [--sizes 6,24,48,96] [--iterations 10]
        [--max-wall 150] [--modes lockstep,free] [--free-max 48] [--plot docs/fleet-scaling.png]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.launcher import free_tcp_port

RUN_ALL_ARGS = ["--plot", "docs/fleet-scaling.png"]  # benchmarks/run_all.py: the docs' figure
# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    (
        "6 drones, lockstep `--speedup max`: drone-s per wall s",
        "results.6.lockstep.drone_s_per_wall_s",
    ),
    ("24 drones, lockstep: drone-s per wall s", "results.24.lockstep.drone_s_per_wall_s"),
    ("48 drones, lockstep: drone-s per wall s", "results.48.lockstep.drone_s_per_wall_s"),
    ("96 drones, lockstep: drone-s per wall s", "results.96.lockstep.drone_s_per_wall_s"),
    ("96 drones, lockstep: wall s of the whole mission", "results.96.lockstep.wall_time_s"),
    ("48 drones, free at `--speedup 1`: sim/wall measured", "results.48.free.sim_wall_ratio"),
    ("48 drones, free: GCS tick lateness p99, ms", "results.48.free.tick_late_ms.p99"),
    ("48 drones, free: GCS tick lateness max, ms", "results.48.free.tick_late_ms.max"),
    ("48 drones, free: vehicles lost", "results.48.free.lost"),
    ("48 drones, free: closest pair, m", "results.48.free.min_separation_m"),
]
RUN_ALL_PLOT = "docs/fleet-scaling.png"  # benchmarks/run_all.py: the plot it writes
PLUMEFLEET = str(Path(sys.executable).with_name("plumefleet"))  # the console script


def lockstep_available() -> bool:
    """Whether this ``plumefleet run`` has ``--lockstep`` (issue 10 item 1)."""
    result = subprocess.run([PLUMEFLEET, "run", "--help"], capture_output=True, text=True)
    return "--lockstep" in result.stdout


def fly(drones: int, mode: str, scenario: Path, max_wall_s: float, out: Path) -> dict:
    """One ``plumefleet run``; the figures of its summary.json."""
    cmd = [PLUMEFLEET, "run", "--drones", str(drones), "--scenario", str(scenario),
           "--out", str(out), "--seed", "0", "--rerun", "off",
           "--zenoh", f"tcp/127.0.0.1:{free_tcp_port()}"]  # fmt: skip
    free = ["--free-running", "--speedup", "1"]
    cmd += ["--lockstep", "--speedup", "max"] if mode == "lockstep" else free
    load = os.getloadavg()[0]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=max_wall_s)
        completed = True
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the mission ends, lands nothing, writes its summary
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        completed = False
    wall_total = time.monotonic() - start
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return {"error": (err or "").strip().splitlines()[-3:], "load_average_1min": load}
    sim_s, wall_s = summary["sim_time_s"], summary["wall_time_s"]
    vehicles = summary.get("vehicles", {}).values()
    return {
        "completed": completed,
        "failure": summary.get("failure"),
        "iterations": summary["iterations"],
        "sim_time_s": sim_s,
        "wall_time_s": wall_s,
        "process_wall_s": round(wall_total, 2),
        "drone_s_per_wall_s": round(drones * sim_s / wall_s, 3) if wall_s > 0 else None,
        "sim_wall_ratio": summary.get("sim_wall_ratio"),
        "tick_late_ms": summary.get("gcs_tick_late_ms"),
        "lost": sum(v.get("lost", 0) for v in vehicles),
        "min_separation_m": summary.get("min_separation_m"),
        "load_average_1min": round(load, 2),
    }


def plot(results: dict, path: Path, lockstep: bool) -> None:
    """Drone-seconds per wall second (left) and tick lateness p99 (right) against N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted(int(n) for n in results)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for mode, style in (("lockstep", "o-"), ("free", "s--")):
        pts = [(n, results[str(n)][mode].get("drone_s_per_wall_s")) for n in sizes
               if mode in results[str(n)]]  # fmt: skip
        pts = [(n, v) for n, v in pts if v is not None]
        for n, v in pts:  # the machine is shared: each point carries its load average
            left.annotate(f"{results[str(n)][mode]['load_average_1min']:.0f}", (n, v),
                          textcoords="offset points", xytext=(4, 4), fontsize=7)  # fmt: skip
        if pts:
            label = ("lockstep, --speedup max" if mode == "lockstep"
                     else "free-running, --speedup 1")  # fmt: skip
            left.plot(*zip(*pts, strict=True), style, label=label)
    left.plot(sizes, sizes, ":", color="grey", label="N (every drone in real time)")
    left.set_xlabel("drones N")
    left.set_ylabel("drone-seconds simulated per wall second")
    title = "fleet throughput, 2-core machine" + ("" if lockstep else " (no lockstep)")
    left.set_title(title + "\n(numbers: load average when the run started)", fontsize=9)
    left.legend(fontsize=8)
    pts = [(n, results[str(n)]["free"]["tick_late_ms"]["p99"]) for n in sizes
           if (results[str(n)].get("free") or {}).get("tick_late_ms")]  # fmt: skip
    if pts:
        right.plot(*zip(*pts, strict=True), "s-", label="p99 (numbers: load average)")
        for n, v in pts:
            load = results[str(n)]["free"]["load_average_1min"]
            right.annotate(f"{load:.0f}", (n, v), textcoords="offset points", xytext=(4, 4),
                           fontsize=7)  # fmt: skip
        right.axhline(20.0, color="grey", linestyle=":", label="aim: 20 ms")
    right.set_xlabel("drones N")
    right.set_ylabel("GCS search-tick lateness, wall ms")
    right.set_title("ground station at --speedup 1")
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="6,24,48,96")
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--max-wall", type=float, default=150.0, help="s per run at most")
    parser.add_argument("--modes", default="lockstep,free")
    parser.add_argument("--free-max", type=int, default=48,
                        help="free-running runs only up to this N (beyond, real time is out "
                        "of reach on 2 cores and the run only starves the machine)")  # fmt: skip
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    lockstep = lockstep_available()
    modes = [m for m in args.modes.split(",") if m != "lockstep" or lockstep]
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        scenario = tmp / "scaling.toml"
        scenario.write_text(f'[pso]\nmax_iterations = {args.iterations}\n'
                            '[mission]\nfinal_action = "hold"\n')  # fmt: skip
        for n in tqdm([int(s) for s in args.sizes.split(",")], desc="fleet sizes", unit="size"):
            results[str(n)] = {}
            for mode in modes:
                if mode == "free" and n > args.free_max:
                    continue
                res = fly(n, mode, scenario, args.max_wall, tmp / f"{n}-{mode}")
                results[str(n)][mode] = res
                print(json.dumps({n: {mode: res}}), file=sys.stderr, flush=True)
    report = {
        "benchmark": "fleet_scaling",
        "lockstep": lockstep,
        "note": None if lockstep else "this plumefleet has no --lockstep: free-running only",
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "kernel": platform.release(),
        },
        "iterations": args.iterations,
        "max_wall_s": args.max_wall,
        "results": results,
    }
    if args.plot is not None:
        plot(results, args.plot, lockstep)
        report["plot"] = str(args.plot)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
