"""Failing gas sensors (issue 11 item 6): drones whose sensor is stuck, reports NaN, negative
values or nothing are left out of the fitness, named in the event log and summary.json, and fly on
safely in the swarm while the others find the maximum. Real sitl processes on 127.0.0.1, in
lockstep (the clock over a zenoh bus the ground station hosts): the outcome is the same run
after run, whatever else the machine is doing. (Free-running at 5x, a CI run on the loaded
machine once saw every vehicle's heartbeats stop for 2.8 wall s at once, after which the
swarm converged 1 m off and two drones came within 0.3 m.)"""

import csv
import json
import math
import subprocess
import sys

import pytest
from mavclient import ROOT, SitlProcess, spawn_args, stop_process

from gcs.launcher import free_tcp_port

SIX_DRONES = """
[fleet]
start_ned = [[1.0, 20.0, -25.0], [1.0, -15.0, -12.0], [1.0, 30.0, -40.0], [1.0, -30.0, -30.0],
             [1.0, 0.0, -45.0], [1.0, 10.0, -8.0]]
[search]
min_ned = [1.0, -40.0, -50.0]
max_ned = [1.0, 40.0, -5.0]
[pso]
max_iterations = 150
"""
# vehicle 2's sensor fails as the search begins, vehicle 3's from boot; per case: the two
# SIM_GAS_FAULT values, the reasons summary.json gives and what the events say
CASES = {
    "stuck+nan": ((4, 2), ("stuck", "non-finite"), ("stuck at ", "reports nan")),
    "negative+silent": ((3, 1), ("negative", "missing"), ("reports -", "no reading for 5")),
}
LATE, EARLY = 2, 3


@pytest.mark.parametrize("case", CASES)
def test_failing_sensors_are_left_out_and_fly_on(tmp_path, case):
    kinds, reasons, texts = CASES[case]
    faults = {LATE: {"SIM_GAS_FAULT": kinds[0], "SIM_GAS_FAULT_T": 30.0},
              EARLY: {"SIM_GAS_FAULT": kinds[1], "SIM_GAS_FAULT_T": 0.0}}  # fmt: skip
    scenario = tmp_path / "six.toml"
    scenario.write_text(SIX_DRONES)
    sitls = []
    gcs = None
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"
    try:
        for i, spawn in enumerate(spawn_args(scenario, 6)):
            sysid = i + 1
            if sysid in faults:
                (tmp_path / f"params-{sysid}.json").write_text(json.dumps(faults[sysid]))
            sitls.append(SitlProcess(tmp_path, sysid=sysid, extra=[
                "--scenario", str(scenario), spawn, "--lockstep", "--zenoh", bus]))  # fmt: skip
        urls = [a for s in sitls for a in ("--vehicle", f"udpout:127.0.0.1:{s.port}")]
        gcs = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "gcs", *urls, "--scenario", str(scenario),
             "--sensor", "vehicle", "--lockstep", "--speedup", "max",
             "--out", str(tmp_path / "out"), "--rerun", "off", "--zenoh", bus],
            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
        _, err = gcs.communicate(timeout=150)
    finally:
        if gcs is not None:
            stop_process(gcs)
        for s in sitls:
            s.close()
    assert gcs.returncode == 0, err[-3000:]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    print(json.dumps({k: summary[k] for k in ("iterations", "sim_time_s", "wall_time_s",
                                               "error_m", "min_separation_m")}))  # fmt: skip
    print(json.dumps(summary["vehicles"], indent=1))
    print("\n".join(ln for ln in err.splitlines() if "gas sensor" in ln))
    assert summary["converged"] and summary["error_m"] < 0.5
    assert summary["min_separation_m"] >= 0.5
    vehicles = summary["vehicles"]
    flagged = {int(k): v["sensor_fault"] for k, v in vehicles.items() if v["sensor_fault"]}
    assert sorted(flagged) == [LATE, EARLY]
    assert (flagged[LATE]["reason"], flagged[EARLY]["reason"]) == reasons
    assert flagged[LATE]["recovered_s"] is None and flagged[EARLY]["recovered_s"] is None
    for sysid, text in zip((LATE, EARLY), texts, strict=True):
        lines = [ln for ln in err.splitlines() if f"vehicle {sysid}: gas sensor fault: " in ln]
        assert len(lines) == 1 and text in lines[0], lines  # flagged once
    assert "gas sensor recovered" not in err
    # the drone failing from boot never measured anything: never the best
    assert vehicles[str(EARLY)]["best_iterations"] == 0
    # the other may have led before its fault, never after it was flagged: its personal
    # best is forgotten then and it adds no fitness any more
    assert vehicles[str(LATE)]["best_iterations"] < flagged[LATE]["iteration"]
    # the swarm's best is a healthy drone's reading: the sample taken there, by whom
    with (tmp_path / "out" / "samples.csv").open() as f:
        rows = list(csv.DictReader(f))
    best = [r for r in rows
            if math.dist([float(r[k]) for k in "ned"], summary["best_position_ned"]) < 1e-3
            and math.isclose(float(r["concentration"]), summary["best_concentration"],
                             rel_tol=1e-6)]  # fmt: skip
    assert best and all(int(r["sysid"]) not in faults for r in best), best
