"""The GCS flies two sitl vehicles through ONE MAVProxy acting as a router, as a telemetry
radio or mavlink-router puts several vehicles on one link.

MAVProxy (1.8.75) routes this way: every message from a ``--master`` goes to every
``--out``; a message from an ``--out`` goes to the master on which a HEARTBEAT from its
``target_system`` was last heard (one without a target, or with target 0, to the first
master). ``--streamrate=-1`` keeps MAVProxy from sending its own REQUEST_DATA_STREAM to the
vehicles every few seconds, which would override the rates the GCS sets.

So the GCS's own HEARTBEAT reaches only the first vehicle; the others hear MAVProxy's, which
it sends to every master at ``heartbeat`` Hz of wall time (default 1). With vehicles at
speedup 5 that is one per 5 sim s, right at ArduCopter's FS_GCS_TIMEOUT (5 s): the router
is told ``set heartbeat 5`` (one per sim second), as a sped-up simulation needs.
"""

import json
import shutil
import subprocess

from mavclient import (
    TWO_DRONES,
    SitlProcess,
    free_udp_port,
    run_plumefleet,
    spawn_args,
    stop_process,
)


def test_gcs_flies_two_vehicles_through_one_mavproxy_router(tmp_path):
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy, "MAVProxy is part of the test install (see README)"
    scenario = tmp_path / "two.toml"
    scenario.write_text(TWO_DRONES)
    sitls = [SitlProcess(tmp_path, sysid=i + 1, extra=["--scenario", str(scenario), spawn])
             for i, spawn in enumerate(spawn_args(scenario, 2))]  # fmt: skip
    gcs_port = free_udp_port()
    router_log = (tmp_path / "mavproxy.log").open("w")
    router = subprocess.Popen(
        [mavproxy, *(f"--master=udpout:127.0.0.1:{s.port}" for s in sitls),
         f"--out=udpout:127.0.0.1:{gcs_port}", "--non-interactive", "--nodtr",
         "--streamrate=-1", "--cmd=set heartbeat 5", "--default-modules=link",
         f"--state-basedir={tmp_path / 'mp'}"],
        stdin=subprocess.DEVNULL, stdout=router_log, stderr=subprocess.STDOUT)  # fmt: skip
    out = tmp_path / "out"
    try:
        result = run_plumefleet(
            "gcs", "--vehicle", f"udpin:127.0.0.1:{gcs_port}", "--vehicles", "2",
            "--scenario", str(scenario), "--speedup", "5", "--sensor", "model",
            "--rerun", "off", "--zenoh", "off", "--out", str(out), timeout=400)  # fmt: skip
    finally:
        stop_process(router)
        router_log.close()
        for s in sitls:
            s.close()
    said = (tmp_path / "mavproxy.log").read_text()
    assert result.returncode == 0, result.stderr[-3000:] + said[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True and summary["error_m"] <= 0.5
    assert set(summary["vehicles"]) == {"1", "2"}
    assert "Detected vehicle 1:1 on link 0" in said and "Detected vehicle 2:1 on link 1" in said
    # each vehicle took its own commands, and never lost its GCS in flight (once the GCS has
    # ended, a vehicle left waiting on the ground to be stopped may time out)
    for s in sitls:
        text = s.log.read_text()
        flown = text.partition("Land complete, disarming")[0]
        assert "Arming motors" in flown and "Land complete" in text, text[-2000:]
        assert "GCS failsafe" not in flown, text[-2000:]
