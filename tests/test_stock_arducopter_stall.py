"""Stock ArduCopter SITL under `plumefleet gcs`, the ground station stopped 5 s mid-search
(issue 20 item 8, the last bullet): three real ArduCopter SITL vehicles fly the paper
scenario with ``--sensor model``, free-running (stock ArduCopter has no lockstep clock).
Once the GCS prints search iteration 20 (the swarm a few metres across) it is stopped with
SIGSTOP for 5 s of wall time (5 x speedup s of the vehicles' time, less on a busy machine)
and resumed with SIGCONT.

Claims: the GCS set FS_GCS_ENABLE 7 ("Brake or Land") on every vehicle and read it back
(summary.json ``gcs_failsafe``); each vehicle braked during the stop (BRAKE, custom_mode 17,
in its heartbeats; never before it), stopped and held there (its positions in BRAKE within
1.5 m of one another), and went from BRAKE straight back to GUIDED after the stop; the
mission converged, or ran to its iteration limit with no failure, and all vehicles landed
and disarmed; no two vehicles came within 0.5 m over the whole flight; no process printed a
traceback. The vehicles are judged by an independent observer (tests/arducopter_observer.py)
on each vehicle's second MAVLink port (SERIAL1, tcp 5762 + 10 I), not by the GCS: their
modes from their heartbeats, their positions from the simulator's truth (SIM_STATE) and, as
a second figure, their EKF's GLOBAL_POSITION_INT, both put in the scenario's NED frame
(protocol/frames.py) and compared on the observer's wall clock.

Needs an ArduCopter SITL binary: ``PLUMEFLEET_ARDUCOPTER`` names it (ArduPilot's
``build/sitl/bin/arducopter``, built with ``./waf configure --board sitl`` and
``./waf copter``); its defaults, ``Tools/autotest/default_params/copter.parm``, are found in
the tree the binary was built in, or under ``PLUMEFLEET_ARDUPILOT_DIR``. Skipped, saying
why, without them.

ArduCopter SITL listens on every interface (TCP 5760/5762/5763 + 10 I, UDP 5501 + 10 I for
RC input, AP_HAL_SITL/UARTDriver.cpp and AP_RCProtocol_UDP.cpp; no option makes them
loopback-only), so the vehicles, the GCS and the observer all run in a private network
namespace of their own (``unshare -rn``, joined with ``nsenter``) whose only link is its
loopback: nothing is reachable from outside it, and the default ports never clash with
another run. Each instance runs in its own directory (eeprom.bin, logs/).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from mavclient import ROOT, stop_process
from real_autopilots import arducopter_or_skip, closest_pair, in_namespace, namespace_or_skip

from gcs.search.starts import start_positions
from protocol.frames import geodetic_from_ned, ned_from_geodetic
from protocol.scenario import load_scenario

VEHICLES = 3
SPEEDUP = 5
STOP_WALL_S = 5.0
MID_SEARCH_ITERATION = 20  # the stop comes at this search iteration (the swarm a few m across)
BRAKE, GUIDED = 17, 4  # ArduCopter custom_mode (ArduCopter/mode.h)
FS_BRAKE_OR_LAND = 7  # FS_GCS_ENABLE (ArduCopter/defines.h)
MIN_SEPARATION_M = 0.5
BRAKE_HOLD_M = 1.5  # BRAKE's stop from the search's speeds, then a hold (mode_brake.cpp)
HOME_YAW_DEG = 353
TRACEBACK = "Traceback (most recent call"


def _wait_for_iteration(gcs: subprocess.Popen, log: Path, k: int, wall_s: float) -> None:
    """Until the GCS's progress shows search iteration ``k`` (it prints one line each)."""
    line = re.compile(r"^iteration +(\d+)/", re.M)
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        text = log.read_text(errors="replace")
        if any(int(n) >= k for n in line.findall(text)):
            return
        assert gcs.poll() is None, f"the GCS ended before iteration {k}:\n{text[-3000:]}"
        time.sleep(0.1)
    raise AssertionError(f"no iteration {k} within {wall_s} s wall:\n{text[-3000:]}")


def _tracks(records: list[dict], kind: str, origin) -> dict[int, np.ndarray]:
    """Per sysid, rows (wall s, n, e, d) of the ``kind`` positions in the scenario's frame."""
    rows: dict[int, list] = {}
    for r in records:
        if r["kind"] == kind:
            rows.setdefault(r["sysid"], []).append(
                (r["t"], *ned_from_geodetic(origin, r["lat"], r["lon"], r["alt"]))
            )
    return {s: np.array(sorted(v)) for s, v in rows.items()}


def _modes_between(records: list[dict], sysid: int, t0: float, t1: float) -> list[int]:
    """The custom_modes of ``sysid``'s heartbeats that arrived in [t0, t1], in order."""
    return [r["mode"] for r in records
            if r["kind"] == "hb" and r["sysid"] == sysid and t0 <= r["t"] <= t1]  # fmt: skip


def _brake_extent(records: list[dict], tracks: dict[int, np.ndarray], sysid: int) -> float:
    """How far apart (m) any two of ``sysid``'s positions are between its first and last
    BRAKE heartbeat: its stop, then its hold."""
    brake = [r["t"] for r in records
             if r["kind"] == "hb" and r["sysid"] == sysid and r["mode"] == BRAKE]  # fmt: skip
    track = tracks[sysid]
    held = track[(track[:, 0] >= brake[0]) & (track[:, 0] <= brake[-1]), 1:]
    return float(max(np.linalg.norm(held - p, axis=1).max() for p in held))


def _transitions(records: list[dict], sysid: int, t_ref: float) -> list[tuple[float, int]]:
    """(wall s after ``t_ref``, mode) at each mode change of ``sysid``, for the messages."""
    out: list[tuple[float, int]] = []
    for r in records:
        if r["kind"] == "hb" and r["sysid"] == sysid and (not out or out[-1][1] != r["mode"]):
            out.append((round(r["t"] - t_ref, 2), r["mode"]))
    return out


def fly_and_stall(tmp_path: Path) -> dict:
    """Fly the mission with the GCS stopped mid-search; returns what the claims are judged
    on: the GCS process, OUT, the observer's records, the stop's wall times and the logs."""
    binary, defaults = arducopter_or_skip()
    scenario = load_scenario("paper")
    origin = (scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
    starts = start_positions(scenario, VEHICLES, 0)
    out = tmp_path / "out"
    holder = namespace_or_skip()
    vehicles: list[subprocess.Popen] = []
    gcs = observer = None
    t_stop = t_cont = math.nan
    wall_start = time.monotonic()
    try:
        for i, (n, e, _) in enumerate(starts):  # each takes off below its start position
            lat, lon, alt = geodetic_from_ned(origin, n, e, 0.0)
            cwd = tmp_path / f"arducopter-{i}"
            cwd.mkdir()
            vehicles.append(in_namespace(holder, [
                str(binary), "-I", str(i), "--model", "quad", "--speedup", str(SPEEDUP),
                "--sysid", str(i + 1), "-w",
                "--defaults", str(defaults),
                "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{HOME_YAW_DEG}",
            ], cwd / "arducopter.log", cwd=cwd))  # fmt: skip
        urls = [a for i in range(VEHICLES) for a in ("--vehicle", f"tcp:127.0.0.1:{5760 + 10 * i}")]
        log = tmp_path / "gcs.log"  # its progress lines (stderr) and its last words
        gcs = in_namespace(holder, [
            sys.executable, "-m", "gcs.cli", "gcs", *urls, "--sensor", "model", "--speedup",
            str(SPEEDUP), "--scenario", "paper", "--rerun", "off", "--zenoh", "off",
            "--out", str(out),
        ], log, cwd=ROOT)  # fmt: skip
        observed = tmp_path / "observed.jsonl"
        observer = in_namespace(holder, [
            sys.executable, str(Path(__file__).with_name("arducopter_observer.py")),
            str(observed), *[f"tcp:127.0.0.1:{5762 + 10 * i}" for i in range(VEHICLES)],
        ], tmp_path / "observer.log", cwd=ROOT)  # fmt: skip
        _wait_for_iteration(gcs, log, MID_SEARCH_ITERATION, wall_s=600.0)
        os.kill(gcs.pid, signal.SIGSTOP)
        t_stop = time.time()
        time.sleep(STOP_WALL_S)
        os.kill(gcs.pid, signal.SIGCONT)
        t_cont = time.time()
        gcs.wait(timeout=900)
    finally:
        if gcs is not None and gcs.poll() is None:
            os.kill(gcs.pid, signal.SIGCONT)  # a stopped process would not hear SIGTERM
        for proc in (gcs, observer, *vehicles, holder):
            if proc is not None:
                stop_process(proc)
    records = [json.loads(line) for line in observed.read_text().splitlines() if line]
    return {
        "gcs": gcs, "out": out, "records": records, "origin": origin, "t_stop": t_stop,
        "t_cont": t_cont, "wall_s": time.monotonic() - wall_start,
        "logs": [log, tmp_path / "observer.log",
                 *(tmp_path / f"arducopter-{i}" / "arducopter.log" for i in range(VEHICLES))],
    }  # fmt: skip


def test_stock_arducopter_brakes_while_the_gcs_is_stopped_and_rejoins(tmp_path):
    run = fly_and_stall(tmp_path)
    gcs, records, t_stop, t_cont = run["gcs"], run["records"], run["t_stop"], run["t_cont"]
    for log in run["logs"]:
        assert TRACEBACK not in log.read_text(errors="replace"), log
    summary = json.loads((run["out"] / "summary.json").read_text())
    converged = summary["converged"]
    assert gcs.returncode == (0 if converged else 1), run["logs"][0].read_text()[-3000:]
    # converged, or a clean end: the search ran to its iteration limit (a free-running search
    # on a busy machine: 1 run in 8 here, 0.29 m off) and no failure; then all landed
    max_iterations = load_scenario("paper").pso.max_iterations
    assert converged or (summary["iterations"] == max_iterations and summary["failure"] is None), {
        k: summary.get(k) for k in ("iterations", "failure", "error_m", "sim_wall_ratio")
    }
    for sysid, vehicle in summary["vehicles"].items():
        assert vehicle["final_mode"] == "LAND" and vehicle["armed"] is False, (sysid, vehicle)
    sysids = range(1, VEHICLES + 1)
    for sysid in sysids:  # set at configure and read back
        fs = summary["gcs_failsafe"][str(sysid)]
        assert fs["FS_GCS_ENABLE"] == FS_BRAKE_OR_LAND and "warning" not in fs, (sysid, fs)
        # the stop must outlast the vehicle's timeout, or no failsafe is due
        assert fs["FS_GCS_TIMEOUT"] + 1.0 < STOP_WALL_S * SPEEDUP, fs
    seen = {s: _transitions(records, s, t_stop) for s in sysids}  # for the messages
    for sysid in sysids:
        before = _modes_between(records, sysid, 0.0, t_stop)
        during = _modes_between(records, sysid, t_stop, t_cont)
        after = _modes_between(records, sysid, t_cont, math.inf)
        assert GUIDED in before and BRAKE not in before, (sysid, seen[sysid])
        assert BRAKE in during, (sysid, seen[sysid])  # braked in the stop
        assert GUIDED in after, (sysid, seen[sysid])  # taken back
        back = after.index(GUIDED)
        assert set(after[:back]) <= {BRAKE}, (sysid, seen[sysid])  # no LAND, RTL on the way
    truth = _tracks(records, "sim", run["origin"])
    ekf = _tracks(records, "gpi", run["origin"])
    assert sorted(truth) == sorted(ekf) == list(sysids), (sorted(truth), sorted(ekf))
    closest = closest_pair(truth)
    held = {s: round(_brake_extent(records, truth, s), 3) for s in sysids}
    report = {"converged": converged, "iterations": summary["iterations"],
              "error_m": summary["error_m"], "sim_wall_ratio": summary["sim_wall_ratio"],
              "gcs_min_separation_m": summary["min_separation_m"], "truth_closest": closest,
              "ekf_closest": closest_pair(ekf), "wall_s": round(run["wall_s"], 1),
              "brake_extent_m": held, "modes": seen}  # fmt: skip
    print(json.dumps(report))
    assert max(held.values()) <= BRAKE_HOLD_M, report  # stopped and held where it braked
    assert closest[0] >= MIN_SEPARATION_M, report
    assert report["ekf_closest"][0] >= MIN_SEPARATION_M, report
