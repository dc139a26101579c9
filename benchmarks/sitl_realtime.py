"""How fast one sitl process can run, and what one real-time vehicle costs.

1. Highest sustained speedup (``max_sustained_speedup``, median of ``SPEEDUP_RUNS``): a
   vehicle started with a speedup it cannot reach runs as fast as the machine lets it (it
   slows sim time instead of skipping physics); sim seconds per wall second over
   ``SPEEDUP_SIM_S`` sim seconds from its SYSTEM_TIME messages, with the default telemetry
   streaming to a pymavlink client that heart-beats as a GCS, while the vehicle hovers in
   GUIDED (so the flight controller runs).
2. CPU share at speedup 1 (user + system CPU seconds of the process per wall second, from
   /proc, over ``SHARE_WALL_S``): idle on the ground and hovering, once with only ATTITUDE and
   LOCAL_POSITION_NED at 10 Hz (every other stream stopped by SET_MESSAGE_INTERVAL -1: what the
   issue compares with stock ArduCopter SITL) and once with the default streams.
Both are also given per CPU second of the sitl process (``sim_s_per_cpu_s``): on a busy
machine the wall figure measures the scheduler. Baseline in the same command: the bare plant +
controller loop in sim seconds per CPU second, so ``mavlink_overhead`` = 1 - sitl's / bare's.
Stock ArduCopter is not on this machine; ``arducopter_realtime_cpu_share`` is issue 10's figure
for it (measured beside ours that day), and ``share_vs_arducopter`` our 10 Hz shares over it.

``--baseline TREE`` (a checkout of another commit, e.g. ``git worktree add /tmp/base HEAD``):
that tree's ``python -m sitl`` is measured alternately with ours in the same run (each of the
``--runs`` speedup runs and each share, one after the other), and ``vs_baseline`` gives our
figure over its for each: on a machine whose load swings, only such same-run ratios compare.
``--sim-rate-hz R``: our vehicle is also measured with its ``SIM_RATE_HZ`` parameter at R
(physics steps per sim second; 1000 by default) in the same alternation, as ``at_sim_rate``
with its ratios to ours at the default in ``vs_default_rate``.
``load_average`` is the machine's 1-minute load at the start and the end. Prints one JSON
object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from mavclient import Gcs, sitl_and_gcs

from protocol.mavlink import mavlink as mav
from sitl.control import Setpoint
from sitl.simulation import Simulation
from sitl.telemetry import MSG_IDS
from sitl.vehicle import SERVICE_S

ROOT = Path(__file__).resolve().parents[1]
RUN_ALL_ARGS = ["--sim-rate-hz", "500"]  # benchmarks/run_all.py: the lower SIM_RATE_HZ too
# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("free-running: sustained speedup", "max_sustained_speedup"),
    ("free-running at SIM_RATE_HZ 500: sustained speedup", "at_sim_rate.max_sustained_speedup"),
    ("sim s per CPU s", "sim_s_per_cpu_s"),
    ("bare batched plant + controller: sim s per CPU s", "bare_loop_sim_s_per_cpu_s"),
    ("MAVLink and telemetry: share of a vehicle's CPU", "mavlink_overhead"),
    ("real time, 10 Hz streams: share of a core, idle", "realtime_cpu_share_10hz.idle"),
    ("real time, 10 Hz streams: share of a core, hovering", "realtime_cpu_share_10hz.hover"),
    ("hovering, against ArduCopter SITL's share", "share_vs_arducopter.hover"),
    ("vehicles per core at real time", "vehicles_per_core_at_speedup_1"),
]
SPEEDUP_RUNS = 3
SPEEDUP_SIM_S = 120.0
SHARE_WALL_S = 15.0
ARDUCOPTER_SHARE = 0.093  # issue 10: 0.092-0.094 of a core, idle, 10 Hz position + attitude
TEN_HZ = ("ATTITUDE", "LOCAL_POSITION_NED")


def bare_realtime_factor(sim_seconds: float = 20.0, rate_hz: float = 1000.0) -> float:
    """Sim seconds per CPU second of plant + controller holding a hover, no MAVLink, with
    physics at ``rate_hz``, in the vehicle's batches (``SERVICE_S`` of sim time each, through
    :meth:`Simulation.advance`: compiled where sitl/_flight.c is built)."""
    sim = Simulation(physics_rate_hz=rate_hz, initial_state=(0.0, 0.0, -10.0) + (0.0,) * 9)
    hold = Setpoint.hold((0.0, 0.0, -10.0), 0.0)
    batch = max(1, round(SERVICE_S * sim.physics_rate_hz))
    batches = round(sim_seconds / SERVICE_S)
    t0 = time.process_time()
    for _ in range(batches):
        sim.advance(batch, hold)
    return batches * batch * sim.dt / (time.process_time() - t0)


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def take_off(gcs: Gcs, altitude_m: float, tries: int = 3) -> None:
    """GUIDED, arm, take off; again if the vehicle disarmed meanwhile (at full speed its 10
    sim s of idle before disarming can be shorter than the ground station's round trip)."""
    for attempt in range(tries):
        try:
            gcs.takeoff(altitude_m)
            return
        except AssertionError:
            if attempt == tries - 1:
                raise


def _sitl(tmp: Path, sysid: int, speedup: float, tree: Path, rate_hz: int | None):
    """A vehicle of ``tree`` and its client; ``rate_hz``: its SIM_RATE_HZ (None: default)."""
    if rate_hz is not None:
        (tmp / f"params-{sysid}.json").write_text(json.dumps({"SIM_RATE_HZ": rate_hz}))
    return sitl_and_gcs(tmp, sysid=sysid, speedup=speedup, cwd=tree)


def max_speedup(tmp: Path, sysid: int, tree: Path, rate_hz: int | None) -> tuple[float, float]:
    """Sim seconds per wall second, and per CPU second of the sitl process (what it would
    reach on a core of its own: on a busy machine the wall figure is the scheduler's)."""
    with _sitl(tmp, sysid, 10_000.0, tree, rate_hz) as (sitl, gcs):
        gcs.connect()
        take_off(gcs, 10.0)
        first = gcs.recv("SYSTEM_TIME", 10)
        t0, c0 = time.monotonic(), cpu_seconds(sitl.proc.pid)
        last = first
        while (last.time_boot_ms - first.time_boot_ms) / 1000.0 < SPEEDUP_SIM_S:
            last = gcs.recv("SYSTEM_TIME", 10) or last
        sim_s = (last.time_boot_ms - first.time_boot_ms) / 1000.0
        return sim_s / (time.monotonic() - t0), sim_s / (cpu_seconds(sitl.proc.pid) - c0)


def share(pid: int, gcs: Gcs) -> float:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    while time.monotonic() - t0 < SHARE_WALL_S:
        gcs.recv("HEARTBEAT", 1)
    return (cpu_seconds(pid) - c0) / (time.monotonic() - t0)


def realtime_cpu_shares(
    tmp: Path, sysid: int, only_ten_hz: bool, tree: Path, rate_hz: int | None
) -> dict[str, float]:
    """CPU share idle on the ground, then hovering at 5 m, at speedup 1."""
    with _sitl(tmp, sysid, 1.0, tree, rate_hz) as (sitl, gcs):
        gcs.connect()
        if only_ten_hz:
            for name, msg_id in MSG_IDS.items():
                if name != "HEARTBEAT":
                    interval = 100_000 if name in TEN_HZ else -1
                    gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval)
        time.sleep(1.0)
        idle = share(sitl.proc.pid, gcs)
        take_off(gcs, 5.0)
        time.sleep(1.0)
        hover = share(sitl.proc.pid, gcs)
    return {"idle": round(idle, 4), "hover": round(hover, 4)}


def measure(variants: dict[str, tuple[Path, int | None]], runs: int) -> dict[str, dict]:
    """Every figure for each (tree, SIM_RATE_HZ) variant, taking turns (module docstring)."""
    got: dict[str, dict] = {name: {"runs": []} for name in variants}
    sysids = iter(range(1, 255))  # a fresh parameter file for every vehicle
    with tempfile.TemporaryDirectory() as tmp:
        for _ in tqdm(range(runs), desc="runs", unit="run"):
            for name, (tree, rate) in variants.items():
                got[name]["runs"].append(max_speedup(Path(tmp), next(sysids), tree, rate))
        for key, only_ten_hz in (("10hz", True), ("default", False)):
            for name, (tree, rate) in variants.items():
                got[name][key] = realtime_cpu_shares(Path(tmp), next(sysids), only_ten_hz,
                                                     tree, rate)  # fmt: skip
    return got


def ratios(ours: dict, other: dict) -> dict[str, float]:
    """``ours`` over ``other`` for each figure of :func:`figures`."""
    return {
        "sim_s_per_cpu_s": round(ours["sim_s_per_cpu_s"] / other["sim_s_per_cpu_s"], 2),
        "max_sustained_speedup": round(
            ours["max_sustained_speedup"] / other["max_sustained_speedup"], 2
        ),
        **{
            f"share_{streams}_{k}": round(ours[key][k] / other[key][k], 2)
            for streams, key in (("10hz", "realtime_cpu_share_10hz"),
                                 ("default", "realtime_cpu_share_default_streams"))
            for k in ("idle", "hover")
        },
    }  # fmt: skip


def figures(got: dict, bare: float) -> dict:
    runs = got["runs"]
    per_cpu = statistics.median(cpu for _wall, cpu in runs)
    return {
        "max_sustained_speedup": round(statistics.median(wall for wall, _cpu in runs), 1),
        "speedup_runs": [round(wall, 1) for wall, _cpu in runs],
        "sim_s_per_cpu_s": round(per_cpu, 1),
        "sim_s_per_cpu_s_runs": [round(cpu, 1) for _wall, cpu in runs],
        "mavlink_overhead": round(1.0 - per_cpu / bare, 3),
        "realtime_cpu_share_10hz": got["10hz"],
        "realtime_cpu_share_default_streams": got["default"],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", type=Path, help="another checkout, measured alternately")
    parser.add_argument("--runs", type=int, default=SPEEDUP_RUNS, help="max-speedup runs")
    parser.add_argument("--sim-rate-hz", type=int, help="also ours at this SIM_RATE_HZ")
    args = parser.parse_args(argv)
    variants: dict[str, tuple[Path, int | None]] = {"ours": (ROOT, None)}
    if args.baseline is not None:
        if not (args.baseline / "sitl" / "vehicle.py").is_file():
            parser.error(f"--baseline {args.baseline}: no sitl/vehicle.py there")
        variants["baseline"] = (args.baseline.resolve(), None)
    if args.sim_rate_hz is not None:
        variants["at_sim_rate"] = (ROOT, args.sim_rate_hz)
    load0 = os.getloadavg()[0]
    bare = bare_realtime_factor()
    got = measure(variants, args.runs)
    ours = figures(got["ours"], bare)
    ten_hz = ours["realtime_cpu_share_10hz"]
    out = {
        "benchmark": "sitl_realtime",
        **ours,
        "bare_loop_sim_s_per_cpu_s": round(bare, 1),
        "arducopter_realtime_cpu_share": ARDUCOPTER_SHARE,
        "share_vs_arducopter": {k: round(v / ARDUCOPTER_SHARE, 2) for k, v in ten_hz.items()},
        "vehicles_per_core_at_speedup_1": round(1.0 / ten_hz["hover"], 1),
        "load_average": [round(load0, 1), round(os.getloadavg()[0], 1)],
        "cpus": os.cpu_count(),
    }
    if "baseline" in got:
        base = figures(got["baseline"], bare)
        out["baseline"] = {"tree": str(variants["baseline"][0]), **base}
        out["vs_baseline"] = ratios(ours, base)
    if "at_sim_rate" in got:
        rated = figures(got["at_sim_rate"], bare_realtime_factor(rate_hz=args.sim_rate_hz))
        out["at_sim_rate"] = {"sim_rate_hz": args.sim_rate_hz, **rated}
        out["vs_default_rate"] = ratios(rated, ours)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
