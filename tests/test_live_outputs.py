"""End to end: a real `plumefleet run` streams to Rerun (read back from recording.rrd), the
zenoh bus (a separate plain-zenoh subscriber process) and `plumefleet view`."""

import csv
import json
import math
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from mavclient import ROOT, pids_with_args, run_plumefleet, stop_process

from gcs.launcher import free_tcp_port
from gcs.live.recording_reader import read_recording

HERE = Path(__file__).parent
VEHICLE_METRICS = ("concentration", "altitude", "roll", "pitch", "yaw", "rotor_speeds")


def plumefleet(*args, timeout=60):
    return run_plumefleet(*args, timeout=timeout)


def entity_paths(rec) -> set[str]:
    return {e for e in rec.entities() if e not in ("/__properties",)}


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """One paper run at speed-up 10 with a bus subscriber and a view following it."""
    tmp = tmp_path_factory.mktemp("live")
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    sub_result = tmp / "subscriber.json"
    cmd = [sys.executable, str(HERE / "bus_subscriber.py"), endpoint, str(sub_result), "300"]
    subscriber = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    view = subprocess.Popen([sys.executable, "-m", "gcs.cli", "view", "--zenoh", endpoint,
                             "--rerun", f"save:{tmp / 'view.rrd'}", "--out", str(tmp / "view")],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    try:
        assert subscriber.stdout.readline().strip() == "subscribed"
        run = plumefleet("run", "--speedup", "10", "--out", str(tmp / "out"), "--zenoh", endpoint,
                         "--rerun", "save:" + str(tmp / "copy.rrd"), timeout=400)  # fmt: skip
        subscriber.wait(timeout=60)
        view_out, view_err = view.communicate(timeout=60)
    finally:
        stop_process(subscriber)
        stop_process(view)
    assert run.returncode == 0, run.stderr[-3000:]
    return {
        "tmp": tmp,
        "run": run,
        "summary": json.loads((tmp / "out" / "summary.json").read_text()),
        "subscriber": json.loads(sub_result.read_text()),
        "view_code": view.returncode,
        "view_text": view_out + view_err,
    }


def test_recording_has_the_design_entities(live_run):
    rec = read_recording(live_run["tmp"] / "out" / "recording.rrd")
    sysids = sorted(int(s) for s in live_run["summary"]["vehicles"])
    expected = {"/world", "/world/pso/gbest", "/world/source_estimate", "/world/plume",
                "/metrics/swarm/spread", "/metrics/swarm/gbest",
                "/metrics/swarm/min_separation", "/events"}  # fmt: skip
    for s in sysids:
        expected |= {f"/world/vehicles/{s}", f"/world/vehicles/{s}/trail",
                     f"/world/vehicles/{s}/target"}  # fmt: skip
        expected |= {f"/metrics/{m}/{s}" for m in VEHICLE_METRICS}
    assert expected <= entity_paths(rec), expected - entity_paths(rec)
    # altitude up: the world is declared NED (z down); poses carry the attitude
    forward, right, down = 5, 3, 2  # rerun's ViewDir codes: x north, y east, z down
    assert rec.static["/world"]["ViewCoordinates:xyz"] == [[forward, right, down]]
    pose = rec.rows["/world/vehicles/1"][-1]
    assert len(pose["Transform3D:quaternion"][0]) == 4
    assert {"sim_time", "pso_iteration"} <= set(pose)
    # the marker moves with the pose, the trail and target are drawn in the world frame
    assert rec.static["/world/vehicles/1/trail"]["CoordinateFrame:frame"] == ["tf#/world"]
    texts = [r["TextLog:text"][0] for r in rec.rows["/events"]]
    assert "mission: search" in texts and any(t.startswith("summary:") for t in texts)


def test_the_map_shows_each_vehicle_where_its_pose_is(live_run):
    """map/vehicles/<n>: one GeoPoint per pose, at the pose's NED offset from the scenario's
    origin on a sphere of radius 6378137 m (worked out here, not by protocol/frames.py)."""
    rec = read_recording(live_run["tmp"] / "out" / "recording.rrd")
    lat0, lon0 = -35.363261, 149.165230  # the paper scenario's origin
    metres_per_deg = math.pi * 6378137.0 / 180.0
    for sysid in live_run["summary"]["vehicles"]:
        poses, geo = rec.rows[f"/world/vehicles/{sysid}"], rec.rows[f"/map/vehicles/{sysid}"]
        assert len(geo) == len(poses) > 10
        n, e, _ = poses[-1]["Transform3D:translation"][0]
        lat, lon = geo[-1]["GeoPoints:positions"][0]
        assert (lat - lat0) * metres_per_deg == pytest.approx(n, abs=1e-6)
        assert (lon - lon0) * metres_per_deg * math.cos(math.radians(lat0)) == pytest.approx(
            e, abs=1e-6)  # fmt: skip
        trail = rec.rows[f"/map/vehicles/{sysid}/trail"][-1]["GeoLineStrings:line_strings"][0]
        assert len(trail) > 10  # a point per metre moved: take-off, approach and search
    assert {"/map/search_volume", "/map/plume_source", "/map/true_maximum"} <= set(rec.static)


def test_concentration_series_equal_samples_csv(live_run):
    rec = read_recording(live_run["tmp"] / "out" / "recording.rrd")
    rows = defaultdict(list)
    with open(live_run["tmp"] / "out" / "samples.csv") as f:
        for row in csv.DictReader(f):
            rows[int(row["sysid"])].append((float(row["t"]), float(row["concentration"])))
    assert len(rows) == 6
    for sysid, csv_rows in rows.items():
        series = [(r["sim_time"], r["Scalars:scalars"][0])
                  for r in rec.rows[f"/metrics/concentration/{sysid}"]]  # fmt: skip
        assert len(series) == len(csv_rows)
        for (t, c), (t_csv, c_csv) in zip(series, sorted(csv_rows), strict=True):
            assert t == pytest.approx(t_csv, abs=6e-4)  # the CSV keeps 3 decimals
            assert c == pytest.approx(c_csv, rel=1e-8)  # the CSV keeps 9 digits


def test_trails_grow_one_point_per_iteration(live_run):
    rec = read_recording(live_run["tmp"] / "out" / "recording.rrd")
    iterations = live_run["summary"]["iterations"]
    for sysid in live_run["summary"]["vehicles"]:
        trail = rec.rows[f"/world/vehicles/{sysid}/trail"]
        assert len(trail) == iterations
        assert len(trail[-1]["LineStrips3D:strips"][0]) == iterations
        assert [r["pso_iteration"] for r in trail] == list(range(1, iterations + 1))
    gbest = rec.rows["/world/pso/gbest"][-1]["Points3D:positions"][0]
    assert gbest == pytest.approx(live_run["summary"]["best_position_ned"], abs=1e-4)


def test_plume_slice_peaks_at_the_scenario_maximum(live_run):
    rec = read_recording(live_run["tmp"] / "out" / "recording.rrd")
    plume = rec.static["/world/plume"]
    values = plume["concentration"]
    vertices = plume["Mesh3D:vertex_positions"]
    peak = max(range(len(values)), key=values.__getitem__)
    summary = live_run["summary"]
    assert values[peak] == pytest.approx(summary["true_max_concentration"], rel=1e-6)
    assert vertices[peak] == pytest.approx(summary["true_max_position_ned"], abs=1e-3)
    assert len(plume["Mesh3D:vertex_colors"]) == len(vertices)
    # the paper's search plane is n = 1: the slice lies in it
    assert {v[0] for v in vertices} == {1.0}


def test_save_mode_also_writes_its_own_file(live_run):
    assert (live_run["tmp"] / "copy.rrd").stat().st_size > 100_000
    assert "recording to" in live_run["run"].stderr


def test_a_separate_subscriber_hears_every_vehicle_and_queries_the_summary(live_run):
    sub = live_run["subscriber"]
    summary = live_run["summary"]
    assert sorted(sub["states"]) == sorted(summary["vehicles"])
    assert min(sub["states"].values()) > 100  # 10 Hz over the whole mission
    assert sub["keys"]["mission/state"] == summary["iterations"]
    assert {"events", "vehicle/1/samples"} <= set(sub["keys"])
    # the scenario is put once at the start: heard, or (connected later) asked for
    heard = "mission/scenario" in sub["keys"]
    assert heard or sub["queried_scenario"]["scenario"]["search"], sub["keys"]
    queried = sub["queried_summary"]
    assert queried is not None, "the mission/summary queryable did not answer"
    assert queried["version"] == 1
    assert queried["converged"] == summary["converged"]
    assert queried["iterations"] == summary["iterations"]
    assert queried["error_m"] == pytest.approx(summary["error_m"])


def test_view_fed_by_the_bus_records_the_same_entities(live_run):
    assert live_run["view_code"] == 0, live_run["view_text"][-2000:]
    assert "mission converged: True" in live_run["view_text"]
    gcs_rec = read_recording(live_run["tmp"] / "out" / "recording.rrd")
    view_rec = read_recording(live_run["tmp"] / "view" / "recording.rrd")
    assert entity_paths(view_rec) == entity_paths(gcs_rec)
    assert (live_run["tmp"] / "view.rrd").is_file()
    # the same readings reached the view over the bus
    for sysid in live_run["summary"]["vehicles"]:
        key = f"/metrics/concentration/{sysid}"
        assert view_rec.column(key, "Scalars:scalars") == gcs_rec.column(key, "Scalars:scalars")
    trail = view_rec.rows["/world/vehicles/1/trail"]
    assert len(trail) == live_run["summary"]["iterations"]


def test_a_taken_bus_port_is_one_clear_line_and_nothing_flies(tmp_path):
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        result = plumefleet("run", "--zenoh", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "port is taken" in lines[0], result.stderr
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--rerun", "sideways"], "expected one of auto"),
        (["--rerun", "save:"], "name the .rrd file"),
        (["--rerun", "serve:99999"], "port must be"),
        (["--rerun", "connect:http://x"], "rerun+http://"),
        (["--zenoh", "nowhere.txt"], "expected off, tcp/HOST:PORT"),
        (["--zenoh", "missing.json5"], "no such config file"),
        (["--zenoh", "tcp/127.0.0.1:70000"], "port must be"),
        (["--fleet", "a/b"], "fleet name"),
        (["--bus-rate", "0"], "must be positive"),
    ],
)
def test_bad_live_output_arguments_are_one_line_exit_2(tmp_path, args, needle):
    result = plumefleet("run", *args, "--out", str(tmp_path))
    assert result.returncode == 2, result.stderr
    assert needle in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.stderr


def test_a_bad_zenoh_config_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', bogus: 1 }")
    result = plumefleet("run", "--zenoh", str(bad), "--out", str(tmp_path))
    assert result.returncode == 2
    assert str(bad) in result.stderr and "unknown field" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_view_refuses_to_run_without_bus_or_output():
    for args, needle in (
        (["--zenoh", "off"], "reads the bus"),
        (["--rerun", "off"], "only output"),
    ):
        result = plumefleet("view", *args)
        assert result.returncode == 2 and needle in result.stderr


def test_every_bus_time_is_finite_in_the_summary(live_run):
    assert all(math.isfinite(v) for v in live_run["summary"]["gcs_tick_late_ms"].values())


def test_python_dash_m_gcs_is_the_gcs_command():
    result = subprocess.run([sys.executable, "-m", "gcs", "--rerun", "sideways"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.startswith("usage: plumefleet gcs") or "plumefleet gcs:" in result.stderr


def test_a_killed_ground_station_leaves_a_readable_recording(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "gcs.cli", "run", "--speedup", "5", "--out", str(out),
           "--zenoh", "off"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if "iteration    3/" in line:
                break
        proc.kill()  # no clean-up of its own: the children get SIGTERM from the kernel
        proc.wait(timeout=30)
        deadline = time.monotonic() + 60
        while logger_pids(out) and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        stop_process(proc)
    assert logger_pids(out) == []
    rec = read_recording(out / "recording.rrd")
    texts = [r["TextLog:text"][0] for r in rec.rows["/events"]]
    assert "mission: search" in texts
    assert len(rec.rows["/metrics/concentration/1"]) > 0
    assert len(rec.rows["/world/vehicles/1"]) > 10


def logger_pids(out: Path) -> list[int]:
    """PIDs of live Rerun logger children writing under ``out``."""
    return pids_with_args("gcs.live.rerun_process", str(out))


def test_screenshot_refuses_a_missing_recording_and_a_bad_size(tmp_path):
    missing = str(tmp_path / "none.rrd")
    for args, needle in (([missing], "no such recording"), ([missing, "--size", "big"], "WIDTHx")):
        result = plumefleet("screenshot", *args, "--to", str(tmp_path / "s.png"))
        assert result.returncode == 2 and needle in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
