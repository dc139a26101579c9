"""What the live outputs cost the ground station: PSO-tick lateness and CPU, Rerun + zenoh on
versus off, for 6 and for 24 drones (real sitl processes over MAVLink, in one command).

For each fleet size the same short mission (the paper scenario, at most 30 PSO iterations)
flies ``--repeats`` times with the outputs off and as often on, alternating (off, on, on,
off, ...), at a speed-up the 2-core machine sustains for that many vehicles; with the
outputs on, a subscriber process takes every bus message (so all are encoded and sent).
Per run:

- ``gcs_cpu_per_sim_s``: CPU seconds of the ground-station process (every thread: the
  mission loop, the bus's publishing thread and zenoh's own threads) per sim
  second flown; ``gcs_loop_thread_cpu_per_sim_s``: of that, the mission loop's thread;
  ``bus_thread_cpu_per_sim_s``: the bus's publishing thread (the rest is zenoh's own);
- ``rerun_child_cpu_per_sim_s``: the Rerun logger's own process (on: it runs beside the
  ground station, on the other core when one is free);
- ``tick_late_ms``: how late the search loop's guard ticks woke (mean, p99, max; wall ms).

``ratio_gcs_cpu`` = mean on / mean off in the same command is the figure to quote (the aim
is < 1.10), ``ratio_total_cpu`` adds the Rerun child; ``max_tick_late_ms`` the latest tick
(the aim: none beyond 5 ms with the outputs on). Prints one JSON object.

    python benchmarks/gcs_loop.py [--sizes 6,24] [--iterations 30] [--repeats 2]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.child_process import die_with_parent
from gcs.launcher import SitlFleet, free_tcp_port
from gcs.live.live_outputs import open_live_outputs
from gcs.live.rerun_output import RerunMode
from gcs.runner import fly
from gcs.search.starts import start_positions
from protocol.scenario import load_scenario

# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("6 drones at 2x: GCS CPU, outputs on / off", "results.6.ratio_gcs_cpu"),
    ("6 drones: latest tick, outputs off, ms", "results.6.max_tick_late_ms.off"),
    ("6 drones: latest tick, outputs on, ms", "results.6.max_tick_late_ms.on"),
    (
        "6 drones: Rerun child CPU-s per sim s (first run on)",
        "results.6.on.0.rerun_child_cpu_per_sim_s",
    ),
    ("6 drones: recording, bytes (first run on)", "results.6.on.0.recording_bytes"),
    ("24 drones at 0.5x: GCS CPU, outputs on / off", "results.24.ratio_gcs_cpu"),
    ("24 drones: latest tick, outputs off, ms", "results.24.max_tick_late_ms.off"),
    ("24 drones: latest tick, outputs on, ms", "results.24.max_tick_late_ms.on"),
    ("24 drones: recording, bytes (first run on)", "results.24.on.0.recording_bytes"),
]
# a consumer of everything on the bus, so that every message is encoded and sent
SUBSCRIBER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
sub = s.declare_subscriber("plumefleet/**", lambda sample: None)
time.sleep(3600)
"""

# sim seconds per wall second each fleet size can hold here (24 vehicles take about a core)
SPEEDUP = {6: 2.0, 24: 0.5}


def _cpu(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def _mean(runs: list[dict], key: str) -> float:
    return sum(r[key] for r in runs) / len(runs)


def fly_once(scenario_path: Path, drones: int, speedup: float, outputs_on: bool,
             tmp: Path) -> dict:  # fmt: skip
    scenario = load_scenario(str(scenario_path))
    out = tmp / f"{drones}-{'on' if outputs_on else 'off'}"
    fleet = SitlFleet(str(scenario_path), out, speedup, seed=0)
    subscriber = None
    if outputs_on:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        live = open_live_outputs(RerunMode("save"), endpoint, "bench", out)
        subscriber = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint],
                                      preexec_fn=die_with_parent)  # fmt: skip
    else:
        live = open_live_outputs(RerunMode("off"), "off", "bench", out)
    try:
        urls = fleet.start(start_positions(scenario, drones, 0))
        cpu0, main0 = _cpu(resource.RUSAGE_SELF), time.thread_time()
        flight = fly(scenario, urls, out, speedup, "vehicle", drones, 0, listeners=live.listeners)
        summary = asyncio.run(fleet.watch_start(flight))
        gcs_cpu = _cpu(resource.RUSAGE_SELF) - cpu0
        main_cpu = time.thread_time() - main0
        bus_cpu = live.bus.thread_cpu_s if live.bus is not None else 0.0
        children0 = _cpu(resource.RUSAGE_CHILDREN)
        live.close()  # reaps the Rerun child before any sitl process is reaped
        rerun_cpu = _cpu(resource.RUSAGE_CHILDREN) - children0
    finally:
        live.close()
        fleet.stop()
        if subscriber is not None:
            subscriber.terminate()
            subscriber.wait(10)
    sim_s = summary["sim_time_s"]
    return {
        "outputs": "on" if outputs_on else "off",
        "iterations": summary["iterations"],
        "sim_time_s": sim_s,
        "gcs_cpu_per_sim_s": round(gcs_cpu / sim_s, 5),
        "gcs_loop_thread_cpu_per_sim_s": round(main_cpu / sim_s, 5),
        "bus_thread_cpu_per_sim_s": round(bus_cpu / sim_s, 5),
        "rerun_child_cpu_per_sim_s": round(rerun_cpu / sim_s, 5),
        "tick_late_ms": summary["gcs_tick_late_ms"],
        "recording_bytes": (out / "recording.rrd").stat().st_size if outputs_on else 0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="6,24")
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=2, help="runs of each, alternating")
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        scenario_path = tmp / "bench.toml"
        scenario_path.write_text(f"[pso]\nmax_iterations = {args.iterations}\n")
        for drones in tqdm([int(s) for s in args.sizes.split(",")], desc="fleet sizes",
                           unit="size"):  # fmt: skip
            speedup = SPEEDUP.get(drones, 1.0)
            runs: dict[bool, list[dict]] = {False: [], True: []}
            for k in range(args.repeats):  # off, on, on, off, ...: drift hits both alike
                for on in (False, True) if k % 2 == 0 else (True, False):
                    runs[on].append(fly_once(scenario_path, drones, speedup, on, tmp))
            gcs_off, gcs_on = (_mean(runs[on], "gcs_cpu_per_sim_s") for on in (False, True))
            child_on = _mean(runs[True], "rerun_child_cpu_per_sim_s")
            results[str(drones)] = {
                "speedup": speedup,
                "off": runs[False],
                "on": runs[True],
                "ratio_gcs_cpu": round(gcs_on / gcs_off, 3),
                "ratio_total_cpu": round((gcs_on + child_on) / gcs_off, 3),
                "max_tick_late_ms": {
                    "off": max(r["tick_late_ms"]["max"] for r in runs[False]),
                    "on": max(r["tick_late_ms"]["max"] for r in runs[True]),
                },
            }
            print(json.dumps({drones: results[str(drones)]}), file=sys.stderr, flush=True)
    print(json.dumps({"benchmark": "gcs_loop", "results": results}, indent=2))


if __name__ == "__main__":
    main()
