"""Stock PX4 SITL (its built-in simulator SIH, airframe 10040 sihsim_quadx, one ``px4 -i N``
per vehicle) under ``plumefleet gcs --sensor model`` (issue 22 items 1, 2 and 5): three PX4
vehicles fly the paper scenario in OFFBOARD, and a mixed fleet of two of our sitl, two stock
ArduCopter SITL and two PX4 flies it in one mission, each in its own dialect.

Claims: the mission converged (the estimate within 0.5 m of the true maximum) and every
vehicle landed and disarmed; PX4's link-loss actions were set to Hold and read back; summary
names each vehicle's autopilot; no two vehicles came within 0.5 m, judged by the vehicles' own
positions (each one's LOCAL_POSITION_NED, its own estimate as it sent it, recorded in the
ground station's flight.tlog and put in the scenario's frame through its own
GPS_GLOBAL_ORIGIN), not by the GCS's figure.

Needs PX4 (``PLUMEFLEET_PX4``) and, for the mixed fleet, ArduCopter (``PLUMEFLEET_ARDUCOPTER``):
tests/real_autopilots.py says how to build them; skipped, saying why, without them. Every
process runs in a private network namespace whose only link is its loopback. SIH runs in
lockstep with PX4's own clock at about real time here: each mission takes 4-6 wall minutes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from mavclient import ROOT, stop_process
from pymavlink import mavutil
from real_autopilots import (
    arducopter_or_skip,
    closest_pair,
    in_namespace,
    namespace_or_skip,
    px4_or_skip,
    start_px4,
    wait_for_px4_standby,
)

from gcs.search.starts import start_positions
from protocol.frames import geodetic_from_ned, ned_from_geodetic
from protocol.scenario import load_scenario

pytestmark = [
    pytest.mark.xdist_group("real-px4"),  # PX4's instance numbers are machine-wide
    pytest.mark.timeout(1800),  # a real-time mission: 4-6 wall minutes, more on a busy machine
]

MIN_SEPARATION_M = 0.5
FOUND_M = 0.5
TRACEBACK = "Traceback (most recent call"


def own_tracks(flight_tlog: Path, origin) -> dict[int, np.ndarray]:
    """Per sysid, rows (wall s, n, e, d) of its LOCAL_POSITION_NED (its own estimate, the
    stream every autopilot here sends the GCS) while it was in the air (more than 1 m above
    where it was first heard), put in the scenario's frame through its GPS_GLOBAL_ORIGIN."""
    log = mavutil.mavlink_connection(str(flight_tlog))
    offsets: dict[int, tuple[float, float, float]] = {}
    rows: dict[int, list] = {}
    ground: dict[int, float] = {}
    while (msg := log.recv_match(type=["GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED"])) is not None:
        sysid = msg.get_srcSystem()
        if msg.get_type() == "GPS_GLOBAL_ORIGIN":
            offsets.setdefault(
                sysid,
                ned_from_geodetic(
                    origin, msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
                ),
            )
        elif sysid in offsets and msg.z < ground.setdefault(sysid, msg.z) - 1.0:
            n0, e0, d0 = offsets[sysid]
            rows.setdefault(sysid, []).append((msg._timestamp, n0 + msg.x, e0 + msg.y, d0 + msg.z))
    log.close()
    return {s: np.array(v) for s, v in rows.items()}


def fly(tmp_path: Path, kinds: list[str]) -> dict:
    """Fly the paper scenario with one vehicle of each of ``kinds`` ("px4", "arducopter",
    "ours"), sysids 1, 2, ... in that order; PX4 instances first (their sysid is instance + 1).
    Returns the GCS's summary, the vehicles' own tracks and the logs."""
    scenario = load_scenario("paper")
    origin = (scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
    starts = start_positions(scenario, len(kinds), 0)
    build = px4_or_skip() if "px4" in kinds else None
    arducopter = arducopter_or_skip() if "arducopter" in kinds else None
    holder = namespace_or_skip()
    where = Path(tempfile.mkdtemp(prefix="plumefleet-px4-", dir="/var/tmp"))  # not /tmp
    procs, logs, urls = [], [], []
    out = tmp_path / "out"
    try:
        for i, (kind, (n, e, _)) in enumerate(zip(kinds, starts, strict=True)):
            home = geodetic_from_ned(origin, n, e, 0.0)  # each takes off below its start
            log = tmp_path / f"vehicle-{i + 1}.log"
            if kind == "px4":
                procs.append(start_px4(holder, build, i, home, where))
                logs.append(where / str(i) / "px4.log")
            elif kind == "arducopter":
                binary, defaults = arducopter
                cwd = tmp_path / f"arducopter-{i}"
                cwd.mkdir()
                procs.append(
                    in_namespace(
                        holder,
                        [
                            str(binary),
                            "-I",
                            str(i),
                            "--model",
                            "quad",
                            "--speedup",
                            "1",
                            "--sysid",
                            str(i + 1),
                            "-w",
                            "--defaults",
                            str(defaults),
                            "--home",
                            f"{home[0]:.8f},{home[1]:.8f},{home[2]:.2f},0",
                        ],
                        log,
                        cwd=cwd,
                    )
                )
                urls += ["--vehicle", f"tcp:127.0.0.1:{5760 + 10 * i}"]
                logs.append(log)
            else:
                port = 15000 + i
                procs.append(
                    in_namespace(
                        holder,
                        [
                            sys.executable,
                            "-m",
                            "sitl",
                            "--sysid",
                            str(i + 1),
                            "--speedup",
                            "1",
                            "--mavlink",
                            f"udpin:127.0.0.1:{port}",
                            "--spawn",
                            f"{n},{e},0",
                            "--params",
                            str(tmp_path / f"params-{i + 1}.json"),
                        ],
                        log,
                        cwd=ROOT,
                    )
                )
                urls += ["--vehicle", f"udpout:127.0.0.1:{port}"]
                logs.append(log)
        if build is not None:  # the ground station starts once every PX4 is ready
            px4s = [i + 1 for i, kind in enumerate(kinds) if kind == "px4"]
            wait_for_px4_standby(holder, px4s, tmp_path / "standby.log")
            urls += ["--vehicle", "udpin:127.0.0.1:14550"]
        gcs_log = tmp_path / "gcs.log"
        gcs = in_namespace(holder, [
            sys.executable, "-m", "gcs.cli", "gcs", *urls, "--vehicles", str(len(kinds)),
            "--sensor", "model", "--scenario", "paper", "--rerun", "off", "--zenoh", "off",
            "--out", str(out)], gcs_log, cwd=ROOT)  # fmt: skip
        gcs.wait(timeout=1500)
        texts = {log: log.read_text(errors="replace") for log in (gcs_log, *logs)}
    finally:
        for proc in (*procs, holder):
            stop_process(proc)
        with contextlib.suppress(OSError):  # PX4's own logs outlive the run (not its ULogs)
            shutil.copytree(where, tmp_path / "px4",
                            ignore=shutil.ignore_patterns("tmp-*", "*.ulg"))  # fmt: skip
        shutil.rmtree(where, ignore_errors=True)
    for log, text in texts.items():
        assert TRACEBACK not in text, log
    text = texts[gcs_log]
    summary = json.loads((out / "summary.json").read_text())
    return {"summary": summary, "returncode": gcs.returncode, "text": text,
            "tracks": own_tracks(out / "flight.tlog", origin)}  # fmt: skip


def check(run: dict, kinds: list[str]) -> dict:
    """The claims of the module docstring; returns the figures (printed)."""
    summary = run["summary"]
    assert run["returncode"] == 0, run["text"][-4000:]
    closest = closest_pair(run["tracks"])
    figures = {
        k: summary.get(k)
        for k in (
            "converged",
            "iterations",
            "error_m",
            "min_separation_m",
            "wall_time_s",
            "sim_time_s",
        )
    }
    figures["own_closest"] = closest
    print(json.dumps(figures))
    assert summary["converged"] and summary["error_m"] <= FOUND_M, figures
    names = {"px4": "PX4", "arducopter": "ArduPilot", "ours": "ArduPilot"}
    for i, kind in enumerate(kinds):
        vehicle = summary["vehicles"][str(i + 1)]
        assert vehicle["autopilot"] == names[kind] and vehicle["armed"] is False, vehicle
        if kind == "px4":
            fs = summary["gcs_failsafe"][str(i + 1)]
            assert (fs["NAV_DLL_ACT"], fs["COM_OBL_RC_ACT"]) == (1, 5), fs
    assert sorted(run["tracks"]) == list(range(1, len(kinds) + 1))
    assert closest[0] >= MIN_SEPARATION_M, figures
    assert summary["min_separation_m"] >= MIN_SEPARATION_M, figures
    return figures


def test_three_stock_px4_vehicles_search_in_offboard_converge_and_land(tmp_path):
    kinds = ["px4"] * 3
    check(fly(tmp_path, kinds), kinds)


def test_a_mixed_fleet_of_ours_arducopter_and_px4_flies_one_mission(tmp_path):
    kinds = ["px4", "px4", "arducopter", "arducopter", "ours", "ours"]
    check(fly(tmp_path, kinds), kinds)
