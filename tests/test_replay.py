"""``plumefleet replay`` (issue 21 item 2): flight logs become the live run's Rerun view.

Real processes, real files. A small two-drone run at ``--speedup max`` is replayed from its
vehicle's truth log (logs/vehicle-1.tlog) and from the ground station's flight.tlog: the
replay's recording holds every per-vehicle entity of the live recording (flight.tlog: every
entity but those drawn from the scenario and the summary, which no log holds), the vehicles'
last positions agree within 0.5 m, and the PSO iterations and the mission's event lines come
back. Public logs (tests/data/README.md: a real ArduCopter flight's tlog, a PX4 SITL ULog)
give their vehicle, a track that moves, and events with mode names. Every entity is on
``log_time`` beside ``sim_time``. Bad input (missing, random bytes, empty, cut short) is one
line on stderr and exit code 2, no recording. The progress line of a long replay off a
terminal says how far and how long is left.
"""

import io
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from mavclient import TWO_DRONES, run_plumefleet

from gcs import progress as progress_module
from gcs.live.recording_reader import Recording, read_recording
from gcs.progress import Progress
from protocol.tlog import STAMP, read_records

DATA = Path(__file__).parent / "data"
PUBLIC_TLOG = DATA / "dronekit_flight.tlog"
PUBLIC_ULOG = DATA / "pyulog_sample_px4_events.ulg"
VEHICLE_ENTITY = re.compile(r"^/(?:world/vehicles|metrics/[a-z_]+|map/vehicles)/(\d+)(?:/.*)?$")
# drawn from the scenario and the summary, which neither log holds
NOT_IN_LOGS = {"/world/plume", "/world/search_volume", "/world/true_maximum",
               "/world/source_estimate", "/map/search_volume", "/map/plume_source",
               "/map/true_maximum", "/map/source_estimate"}  # fmt: skip


def replay(log: Path, to: Path):
    """``plumefleet replay LOG --to TO``, checked to succeed; returns the recording."""
    result = run_plumefleet("replay", str(log), "--to", str(to), timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip() == str(to)
    assert "Traceback" not in result.stderr
    assert result.stderr.startswith("-- replay: "), result.stderr
    return read_recording(to)


def timelines(path: Path) -> dict[str, set[str]]:
    """The timelines of every entity's temporal data in a recording."""
    found: dict[str, set[str]] = defaultdict(set)
    for chunk in rr.chunk.RrdReader(path).stream():
        if not chunk.is_static:
            names = chunk.to_record_batch().schema.names
            found[chunk.entity_path] |= {n for n in names if n in ("sim_time", "log_time")}
    return found


def log_times(path: Path, entity: str) -> np.ndarray:
    """An entity's ``log_time`` values (s), in file order."""
    values = []
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            col = chunk.to_record_batch().column("log_time").cast(pa.int64())
            values += col.to_pylist()
    return np.array(values) / 1e9


def texts(rec: Recording) -> list[str]:
    """The event log's lines."""
    return [line for row in rec.rows["/events"] for line in row["TextLog:text"]]


def positions(rec: Recording, sysid: int) -> np.ndarray:
    """(n, 3) NED positions of a vehicle's transforms, in sim_time order."""
    return np.array(
        [p[0] for p in rec.column(f"/world/vehicles/{sysid}", "Transform3D:translation")]
    )


def assert_all_on_log_time(path: Path) -> None:
    """Every entity's temporal data is on sim_time and log_time."""
    missing = {e: t for e, t in timelines(path).items() if t != {"sim_time", "log_time"}}
    assert not missing, missing


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A two-drone run, its own recording saved, no bus."""
    tmp = tmp_path_factory.mktemp("replay")
    scenario = tmp / "two.toml"
    scenario.write_text(TWO_DRONES)
    out = tmp / "out"
    run = run_plumefleet("run", "--drones", "2", "--scenario", str(scenario), "--speedup", "max",
                         "--zenoh", "off", "--rerun", f"save:{out / 'recording.rrd'}",
                         "--out", str(out), timeout=400)  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    return {"tmp": tmp, "out": out, "live": read_recording(out / "recording.rrd")}


@pytest.mark.xdist_group("replay_live_run")  # one worker, one run for both
@pytest.mark.parametrize(("log", "sysids"), [("logs/vehicle-1.tlog", [1]), ("flight.tlog", [1, 2])])
def test_a_runs_logs_replay_as_its_live_view(live_run, log, sysids):
    path = live_run["out"] / log
    assert path.is_file(), f"the run wrote no {log}"
    to = live_run["tmp"] / (path.stem + ".rrd")
    rec, live = replay(path, to), live_run["live"]
    wanted = {e for e in live.entities() if (m := VEHICLE_ENTITY.match(e)) and int(m[1]) in sysids}
    assert {f"/world/vehicles/{s}" for s in sysids} <= wanted
    assert wanted <= rec.entities(), wanted - rec.entities()
    for s in sysids:
        mine, theirs = positions(rec, s), positions(live, s)
        assert len(mine) > 100
        assert np.linalg.norm(mine[-1] - theirs[-1]) < 0.5, (mine[-1], theirs[-1])
    lines = texts(rec)
    assert "vehicle 1: mode GUIDED" in lines and "vehicle 1: armed" in lines
    assert "vehicle 1: mode LAND" in lines and "vehicle 1: disarmed" in lines
    assert len(rec.column("/metrics/concentration/1", "Scalars:scalars")) > 100
    assert_all_on_log_time(to)
    stamps = log_times(to, "/world/vehicles/1")
    assert 0.0 <= stamps.min() < stamps.max()
    if log == "flight.tlog":  # the ground station's own frames: the search and its events
        missing = live.entities() - rec.entities()
        assert missing <= NOT_IN_LOGS, missing - NOT_IN_LOGS
        assert len(rec.rows["/metrics/swarm/spread"]) == len(live.rows["/metrics/swarm/spread"])
        gbest = rec.column("/world/pso/gbest", "Points3D:positions")[-1][0]
        assert np.allclose(gbest, live.column("/world/pso/gbest", "Points3D:positions")[-1][0])
        assert {"mission: search", "mission: done"} <= set(lines)


def test_b_a_public_arducopter_tlog(tmp_path):
    to = tmp_path / "flight.rrd"
    rec = replay(PUBLIC_TLOG, to)
    assert {e for e in rec.entities() if e.startswith("/world/vehicles/")} == {
        "/world/vehicles/1", "/world/vehicles/1/trail", "/world/vehicles/1/target"}  # fmt: skip
    track = positions(rec, 1)
    assert len(track) > 2000  # its GLOBAL_POSITION_INT with a fix
    north_east = np.ptp(track[:, :2], axis=0)
    assert (north_east > 20.0).all() and np.ptp(track[:, 2]) > 5.0, np.ptp(track, axis=0)
    assert np.abs(track).max() < 200.0  # one field: no fix-less (0, 0) among them
    lines = texts(rec)
    for mode in ("STABILIZE", "LOITER", "AUTO", "RTL"):
        assert f"vehicle 1: mode {mode}" in lines
    assert "vehicle 1: armed" in lines and "vehicle 1: Initialising APM..." in lines
    assert "/map/vehicles/1" in rec.entities()
    assert_all_on_log_time(to)
    assert log_times(to, "/world/vehicles/1").max() > 1000.0  # 17 minutes on, after reboots


def test_c_a_public_px4_ulog(tmp_path):
    to = tmp_path / "px4.rrd"
    rec = replay(PUBLIC_ULOG, to)
    track = positions(rec, 1)
    assert len(track) == 313  # vehicle_local_position's samples
    assert -track[:, 2].max() < 0.5 < 2.0 < -track[:, 2].min()  # on the ground, up 2.5 m
    lines = texts(rec)
    for line in ("mode TAKEOFF", "mode LOITER", "mode RTL", "armed", "disarmed",
                 "[commander] Takeoff detected"):  # fmt: skip
        assert f"vehicle 1: {line}" in lines, lines
    attitude = rec.column("/metrics/yaw/1", "Scalars:scalars")
    assert len(attitude) == len(track)
    latlon = rec.column("/map/vehicles/1", "GeoPoints:positions")[0][0]
    assert np.allclose(latlon, (47.3977, 8.5456), atol=1e-3)  # PX4 SITL's Zurich home
    assert_all_on_log_time(to)
    assert 30.0 < log_times(to, "/world/vehicles/1").max() < 32.0


def test_a_tlog_damaged_midway_is_replayed_up_to_the_damage_and_says_where(tmp_path):
    data = PUBLIC_TLOG.read_bytes()
    starts, _ = read_records(data)
    cut = starts[len(starts) // 2] - STAMP.size  # a record's stamp, half way through
    damaged = tmp_path / "damaged.tlog"
    damaged.write_bytes(data[:cut] + STAMP.pack(0) + b"\x00" * 64 + data[cut:])
    result = run_plumefleet("replay", str(damaged), "--to", str(tmp_path / "d.rrd"), timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"damaged at byte {cut + STAMP.size}" in result.stderr
    whole = len(positions(replay(PUBLIC_TLOG, tmp_path / "whole.rrd"), 1))
    half = len(positions(read_recording(tmp_path / "d.rrd"), 1))
    assert 0.2 * whole < half < 0.8 * whole, (half, whole)


def _random_bytes(path: Path) -> None:
    """4 kB of (seeded) noise."""
    path.write_bytes(np.random.default_rng(21).bytes(4096))


def _cut_ulog(path: Path) -> None:
    """The public ULog's first 5000 bytes."""
    path.write_bytes(PUBLIC_ULOG.read_bytes()[:5000])  # its definitions, no data


def _cut_tlog(path: Path) -> None:
    """The public tlog's first 20 bytes."""
    path.write_bytes(PUBLIC_TLOG.read_bytes()[:20])  # a stamp and part of one frame


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (None, "No such file"),
        (_random_bytes, "neither a ULog nor a tlog"),
        (Path.touch, "empty file"),
        (_cut_ulog, "a ULog without vehicle positions (cut short?)"),
        (_cut_tlog, "not one whole tlog record"),
    ],
)
def test_d_bad_input_is_one_line_and_exit_2(tmp_path, make, needle):
    log = tmp_path / "bad.log"
    if make is not None:
        make(log)
    result = run_plumefleet("replay", str(log), timeout=60)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert result.stderr.startswith("plumefleet replay: error: ") and needle in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "bad.rrd").exists()


def test_progress_off_a_terminal_is_a_periodic_line(monkeypatch):
    monkeypatch.setattr(progress_module, "LINE_EVERY_S", 0.0)
    stream = io.StringIO()  # not a terminal
    bar = Progress("x.tlog (tlog)", 2_000_000, "B", stream)
    bar.update(500_000)
    bar.close()
    line = stream.getvalue().strip()
    assert re.fullmatch(r"-- replay: x\.tlog \(tlog\): +25% 500k/2\.00M \[\d\d:\d\d<.+\]", line), (
        line
    )
