"""End to end: one `plumefleet gcs --sensor model` flies a mixed fleet, each vehicle in its own
autopilot's dialect (gcs/link/autopilot_dialect.py), learnt from its heartbeat: two of our
sitl, two that play stock ArduCopter (`--stock-arducopter`) and two that play stock PX4
(`--stock-px4`: OFFBOARD under a setpoint stream, NAV_TAKEOFF above sea level, PX4's
parameters). The same command line flies all three, here in lockstep (the clock over the
ground station's bus), so that a busy machine cannot starve its separation guard; the real PX4
and ArduCopter SITL are flown free-running in tests/test_real_px4.py (skipped without them)."""

import json
import os

os.environ.setdefault("MAVLINK20", "1")

from mavclient import SitlProcess, fly_model_sensor_gcs
from pymavlink import mavutil

from gcs.launcher import free_tcp_port
from gcs.search.starts import start_positions
from gcs.truth_separation import closest_approach, describe
from protocol.px4_modes import Px4Main, split_px4_mode
from protocol.scenario import load_scenario

PROFILES = ([], [], ["--stock-arducopter"], ["--stock-arducopter"], ["--stock-px4"],
            ["--stock-px4"])  # fmt: skip


def test_one_ground_station_flies_our_sitl_arducopter_and_px4_each_in_its_dialect(tmp_path):
    starts = start_positions(load_scenario("paper"), len(PROFILES), 0)
    sitls, urls = [], []
    out = tmp_path / "out"
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"
    try:
        for i, (profile, s) in enumerate(zip(PROFILES, starts, strict=True)):
            truth = f"--tlog={out / 'logs' / f'vehicle-{i + 1}.tlog'}"
            extra = [*profile, f"--spawn={s[0]},{s[1]},0", truth, "--lockstep", "--zenoh", bus]
            sitl = SitlProcess(tmp_path, sysid=i + 1, extra=extra)
            sitls.append(sitl)
            urls += ["--vehicle", f"udpout:127.0.0.1:{sitl.port}"]
        gcs = fly_model_sensor_gcs(urls, out, bus)
    finally:
        for s in sitls:
            s.close()
    assert gcs.returncode == 0, gcs.stderr[-4000:]
    assert "Traceback" not in gcs.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True and summary["failure"] is None
    assert summary["error_m"] <= 1.0, summary["error_m"]
    # kept apart by the vehicles' own truth, and as the ground station saw them
    truth = closest_approach(out, summary)
    assert truth["min_separation_m"] >= 0.5, describe(truth)
    assert summary["min_separation_m"] >= 0.5, (summary["min_separation_pair"], describe(truth))
    autopilots = {s: v["autopilot"] for s, v in summary["vehicles"].items()}
    assert autopilots == {"1": "ArduPilot", "2": "ArduPilot", "3": "ArduPilot",
                          "4": "ArduPilot", "5": "PX4", "6": "PX4"}  # fmt: skip
    for sysid, vehicle in summary["vehicles"].items():
        assert vehicle["armed"] is False and vehicle["samples"] > 0, (sysid, vehicle)
    fs = summary["gcs_failsafe"]
    for sysid in ("5", "6"):  # PX4's link-loss action, set and read back: Hold
        assert (fs[sysid]["NAV_DLL_ACT"], fs[sysid]["COM_OBL_RC_ACT"]) == (1, 5), fs[sysid]
    for sysid in ("1", "3"):
        assert fs[sysid]["FS_GCS_ENABLE"] == 7, fs[sysid]
    # the PX4 ones searched in OFFBOARD (their own heartbeats, in the GCS's flight log), and
    # were never sent ArduCopter's GUIDED; the others never heard of OFFBOARD
    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    offboard, set_modes = set(), []
    while (msg := log.recv_match(type=["HEARTBEAT", "COMMAND_LONG"])) is not None:
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() != 255:
            if split_px4_mode(msg.custom_mode)[0] == Px4Main.OFFBOARD and msg.autopilot == 12:
                offboard.add(msg.get_srcSystem())
        elif msg.get_type() == "COMMAND_LONG" and msg.command == 176:  # DO_SET_MODE
            set_modes.append((msg.target_system, int(msg.param2)))
    log.close()
    assert offboard == {5, 6}
    assert {mode for sysid, mode in set_modes if sysid in (5, 6)} == {Px4Main.OFFBOARD}
    assert {mode for sysid, mode in set_modes if sysid <= 4} == {4}  # GUIDED only
