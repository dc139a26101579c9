"""End to end: `plumefleet run` and `plumefleet gcs` with real sitl processes over UDP."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mavclient import ROOT, SitlProcess, free_udp_port, pids_with_args, run_plumefleet, stop_process

from gcs.launcher import free_tcp_port
from gcs.live.recording_reader import read_recording
from gcs.search.starts import start_positions
from protocol.bus import DEFAULT_ENDPOINT
from protocol.scenario import load_scenario

SMALL = """
[fleet]
start_ned = [[1.0, 20.0, -25.0], [1.0, -15.0, -12.0], [1.0, 8.0, -35.0]]
[search]
min_ned = [1.0, -40.0, -50.0]
max_ned = [1.0, 40.0, -5.0]
[pso]
max_iterations = 120
"""


def plumefleet(*args, timeout=400):
    return run_plumefleet(*args, timeout=timeout)


def sitl_pids_for(out: Path) -> list[int]:
    """PIDs of live sitl processes whose parameter files live under ``out``."""
    return pids_with_args("sitl", str(out))


def bus() -> list[str]:
    """``--zenoh`` on a free loopback port: the default 7447 (protocol.bus.DEFAULT_ENDPOINT,
    checked below) stays free, and a port just closed lingers in TIME_WAIT."""
    return ["--zenoh", f"tcp/127.0.0.1:{free_tcp_port()}"]


def test_the_default_bus_endpoint_is_loopback_7447():
    assert DEFAULT_ENDPOINT == "tcp/127.0.0.1:7447"
    result = plumefleet("run", "--help", timeout=60)
    assert "7447" in result.stdout, result.stdout


def test_run_paper_converges_lands_and_leaves_its_outputs(tmp_path):
    out = tmp_path / "out"
    zenoh = bus()
    result = plumefleet("run", "--speedup", "10", "--out", str(out), *zenoh)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True
    assert summary["iterations"] <= 200
    assert summary["error_m"] <= 0.5
    assert summary["min_separation_m"] >= 0.5
    assert summary["true_max_position_ned"] == pytest.approx([1.0, 0.0, -20.0], abs=1e-3)
    assert summary["best_concentration"] == pytest.approx(1.7684e-3, rel=1e-3)
    est = summary["source_estimate"]
    assert est["max_error_m"] < 0.1 and est["q"] == pytest.approx(20.0, rel=0.01)
    assert set(summary["vehicles"]) == {str(i) for i in range(1, 7)}
    for v in summary["vehicles"].values():
        assert v["final_mode"] == "LAND" and v["armed"] is False and v["samples"] > 0
    with (out / "samples.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t", "sysid", "n", "e", "d", "concentration"]
    assert len(rows) == sum(v["samples"] for v in summary["vehicles"].values())
    assert "iteration" in result.stderr and "spread" in result.stderr
    assert "mission: converged" in result.stderr
    assert sitl_pids_for(out) == []
    # the defaults: --rerun auto with no display only saves; the bus was on its default port
    assert "-- rerun: auto, recording to" in result.stderr
    assert (out / "recording.rrd").stat().st_size > 100_000
    assert f"-- bus: plumefleet/default/** on {zenoh[1]}" in result.stderr
    assert not (out / "recording.rrd.tmp").exists()  # compacted and replaced


def test_ctrl_c_stops_every_process_it_started(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "run", "--speedup", "5", "--out",
                             str(out), *bus()],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        for line in proc.stderr:
            if "iteration    3/" in line or time.monotonic() > deadline:
                break
        assert len(sitl_pids_for(out)) == 6
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        stop_process(proc)
    assert proc.returncode == 1  # a failed mission: summary.json says why
    assert json.loads((out / "summary.json").read_text())["failure"] == "interrupted (SIGINT)"
    time.sleep(0.5)
    assert sitl_pids_for(out) == []
    # what was recorded is all there: the readings in samples.csv and in recording.rrd
    with (out / "samples.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["sysid"] == "1"]
    rec = read_recording(out / "recording.rrd")
    assert len(rows) > 0
    assert len(rec.rows["/metrics/concentration/1"]) == len(rows)
    assert "mission: search" in [r["TextLog:text"][0] for r in rec.rows["/events"]]


def test_listening_gcs_with_model_sensor_and_a_lost_vehicle_that_returns(tmp_path):
    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL)
    gcs_port = free_udp_port()
    starts = start_positions(load_scenario(str(scenario)), 3, 0)
    sitls = [
        SitlProcess(tmp_path, sysid=i + 1, speedup=5.0, extra=[
            "--mavlink", f"udpout:127.0.0.1:{gcs_port}", "--scenario", str(scenario),
            f"--spawn={s[0]},{s[1]},0"])
        for i, s in enumerate(starts)
    ]  # fmt: skip
    out = tmp_path / "out"
    gcs = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", "--vehicle", f"udpin:127.0.0.1:{gcs_port}",
         "--scenario", str(scenario), "--speedup", "5", "--sensor", "model", "--out", str(out),
         *bus()],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        for line in gcs.stderr:
            if "iteration    5/" in line:
                break
        os.kill(sitls[2].proc.pid, signal.SIGSTOP)  # vehicle 3 falls silent
        lines = []
        for line in gcs.stderr:
            lines.append(line)
            if "vehicle 3 lost" in line:
                break
        time.sleep(1.0)
        os.kill(sitls[2].proc.pid, signal.SIGCONT)
        rest = gcs.stderr.read()
        gcs.wait(timeout=300)
    finally:
        stop_process(gcs)
        for s in sitls:
            os.kill(s.proc.pid, signal.SIGCONT)
            s.close()
    text = "".join(lines) + rest
    assert "vehicle 3 is back: rejoins the swarm" in text, text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sensor"] == "model"
    assert summary["vehicles"]["3"]["lost"] >= 1
    assert summary["converged"] is True, text[-3000:]
    assert summary["error_m"] < 1.0
    assert gcs.returncode == 0


def test_mission_fails_cleanly_when_fewer_than_two_remain(tmp_path):
    scenario = tmp_path / "two.toml"
    scenario.write_text(SMALL.replace(", [1.0, 8.0, -35.0]]", "]"))
    sitls = []
    urls = []
    for i, s in enumerate(start_positions(load_scenario(str(scenario)), 2, 0)):
        sitl = SitlProcess(tmp_path, sysid=i + 1, speedup=5.0, extra=[
            "--scenario", str(scenario), f"--spawn={s[0]},{s[1]},0"])  # fmt: skip
        sitls.append(sitl)
        urls += ["--vehicle", f"udpout:127.0.0.1:{sitl.port}"]
    out = tmp_path / "out"
    gcs = subprocess.Popen([sys.executable, "-m", "gcs.cli", "gcs", *urls, "--scenario",
                            str(scenario), "--speedup", "5", "--out", str(out), *bus()],
                           cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        for line in gcs.stderr:
            if "iteration    3/" in line:
                break
        sitls[1].close()
        gcs.stderr.read()
        gcs.wait(timeout=120)
    finally:
        stop_process(gcs)
        for s in sitls:
            s.close()
    assert gcs.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is False
    assert "fewer than 2" in summary["failure"]
    assert (out / "samples.csv").read_text().count("\n") > 3


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("[mission]\nseparation = 2\n", "[mission] separation: unknown key"),
        ("[pso]\nmax_iterations = 'many'\n", "must be an integer"),
        ("[fleet]\nstart_ned = [[1.0, 0.0, -20.0], [1.0, 0.0, 20.0]]\n", "outside the search"),
        ("[fleet]\nstart_ned = [[1.0, 0.0, -20.0]]\n", "at least 2 drones"),
    ],
)
def test_run_refuses_bad_scenarios_with_file_key_and_reason(tmp_path, body, needle):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    result = plumefleet("run", "--scenario", str(path), "--out", str(tmp_path / "o"), timeout=60)
    assert result.returncode == 2
    assert str(path) in result.stderr and needle in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_run_refuses_bad_arguments(tmp_path):
    for args in (["--drones", "1"], ["--speedup", "0"], ["--sensor", "nose"]):
        result = plumefleet("run", *args, "--out", str(tmp_path), timeout=60)
        assert result.returncode == 2, args
        assert len(result.stderr.strip().splitlines()) == 1


def test_extra_drones_start_at_seeded_points_inside_the_volume():
    scenario = load_scenario("paper")
    starts = start_positions(scenario, 9, seed=4)
    assert starts[:6] == [tuple(p) for p in scenario.fleet.start_ned]
    assert starts == start_positions(scenario, 9, seed=4)
    assert starts[6:] != start_positions(scenario, 9, seed=5)[6:]
    for p in starts[6:]:
        assert scenario.search.contains(p) and p[2] <= -3.0


def _closest_columns(starts) -> float:
    cols = np.array(starts)[:, :2]
    gaps = np.linalg.norm(cols[:, None] - cols[None], axis=2)
    np.fill_diagonal(gaps, np.inf)
    return float(gaps.min())


def test_extra_drones_take_off_from_ground_spots_well_apart():
    # the paper's vertical plane: every column on one 200 m line (north fixed); 96 drones fit
    # 2.08 m apart at best, and uniform draws (one row from each of 96 seeds) came 0.17 m apart
    scenario = load_scenario("paper")
    rng = np.random.default_rng(7)
    uniform = [tuple(p) for p in scenario.fleet.start_ned]
    lo, hi = np.array(scenario.search.min_ned), np.array(scenario.search.max_ned)
    uniform += [tuple(rng.uniform(lo, hi)) for _ in range(90)]
    assert _closest_columns(uniform) < 0.5
    for seed in range(3):
        assert _closest_columns(start_positions(scenario, 96, seed)) >= 1.4


def test_a_scenario_without_start_rows_gets_drawn_starts(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text("[pso]\nmax_iterations = 4\n")
    scenario = load_scenario(str(path))
    assert scenario.fleet.start_ned == ()
    starts = start_positions(scenario, 4, 0)
    assert len(starts) == 4 and all(scenario.search.contains(p) for p in starts)
    assert _closest_columns(starts) >= 2.0
