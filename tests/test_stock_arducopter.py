"""End to end: `plumefleet gcs --sensor model` flies the paper scenario with vehicles that
behave like stock ArduCopter SITL (no gas sensor, ArduCopter's refusals, its long wait for a
position estimate, its parameter types, an EKF origin of its own), three over TCP (as
ArduCopter SITL's tcp:5760) and three over UDP, from one ground station."""

import json

from mavclient import SitlProcess, fly_model_sensor_gcs

from gcs.launcher import free_tcp_port
from gcs.search.starts import start_positions
from protocol.scenario import load_scenario


def test_gcs_flies_stock_arducopter_like_vehicles_over_tcp_and_udp(tmp_path):
    starts = start_positions(load_scenario("paper"), 6, 0)
    sitls, urls = [], []
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"  # the lockstep clock's
    try:
        for i, s in enumerate(starts):
            sysid = i + 1
            extra = ["--stock-arducopter", f"--spawn={s[0]},{s[1]},0", "--lockstep", "--zenoh", bus]
            if sysid <= 3:
                port = free_tcp_port()
                sitl = SitlProcess(
                    tmp_path,
                    sysid=sysid,
                    port=port,
                    extra=[*extra, "--mavlink", f"tcpin:127.0.0.1:{port}"],
                )
                urls += ["--vehicle", f"tcp:127.0.0.1:{port}"]
            else:
                sitl = SitlProcess(tmp_path, sysid=sysid, extra=extra)
                urls += ["--vehicle", f"udpout:127.0.0.1:{sitl.port}"]
            sitls.append(sitl)
        out = tmp_path / "out"
        gcs = fly_model_sensor_gcs(urls, out, bus, timeout=400)
    finally:
        for s in sitls:
            s.close()
    assert gcs.returncode == 0, gcs.stderr[-4000:]
    assert "Traceback" not in gcs.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True and summary["failure"] is None
    # one search: near the maximum, not the accuracy figure (that is measured over seeds,
    # benchmarks/planners.py); free-running runs here ended 0.006-0.045 m off, and once 0.52 m
    assert summary["error_m"] <= 1.0, {k: summary.get(k) for k in (
        "error_m", "iterations", "best_position_ned", "planner_estimate_ned", "gcs_tick_late_ms",
        "gcs_loop_stall_max_ms",
        "sim_wall_ratio", "heartbeat_gap_max_wall_s", "strangers", "link_decode")}  # fmt: skip
    assert summary["min_separation_m"] >= 0.5
    for sysid in map(str, range(1, 7)):
        vehicle = summary["vehicles"][sysid]
        assert vehicle["final_mode"] == "LAND" and vehicle["armed"] is False, (sysid, vehicle)
        assert vehicle["samples"] > 0
    # a stock vehicle has no gas sensor: the GCS asked for none and was refused nothing
    assert "NAMED_VALUE_FLOAT" not in gcs.stderr
    assert "refused" not in gcs.stderr.lower()
    for s in sitls:  # each set its own EKF origin late, as ArduCopter does, and the GCS waited
        assert "origin set" in s.log.read_text()
