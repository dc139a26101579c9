"""Unit tests of the bus schema, the zenoh publisher, the Rerun logger and its helpers."""

import contextlib
import json
import math
import queue
import threading
import time
import types

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from gcs.launcher import free_tcp_port
from gcs.live.bus_publisher import BusPublisher
from gcs.live.bus_view import BusFollower
from gcs.live.plume_slice import colour_ramp, plume_slice
from gcs.live.recording_reader import read_recording
from gcs.live.rerun_blueprint import default_blueprint
from gcs.live.rerun_logger import RerunLogger, quaternion_xyzw
from gcs.live.rerun_output import RerunModeError, parse_rerun_mode
from gcs.live.rerun_process import RerunProcess, log_batches, read_frames
from gcs.live.zenoh_session import BusError, bus_config, open_session
from protocol.bus import BusPayloadError, check_fleet_name, decode, encode, key_for
from protocol.plume import plume_from_section
from protocol.scenario import load_scenario, parse_scenario, scenario_to_dict

STATE = {"t": 1.5, "sysid": 3, "position_ned": [1.0, 2.0, -20.0], "velocity_ned": [0, 0, 0],
         "attitude_rpy": [0.1, -0.2, 0.3], "armed": True, "mode": 4, "concentration": 0.0017,
         "battery": None, "rotor_speeds": [300.0] * 4, "target_ned": [1.0, 0.0, -20.0]}  # fmt: skip


# -- protocol/bus.py -------------------------------------------------------------------------
def test_bus_payload_round_trip_carries_the_version_and_nulls_non_finite_numbers():
    iteration = {"iteration": 1, "t": 3.0, "gbest_position_ned": [1, 0, -20],
                 "gbest_concentration": -math.inf, "spread_m": 4.0,
                 "min_separation_m": math.inf, "status": "search"}  # fmt: skip
    data = encode("iteration", iteration)
    assert json.loads(data)["version"] == 1
    msg = decode(key_for("f1", "iteration"), data)
    assert (msg.kind, msg.fleet) == ("iteration", "f1")
    assert msg.payload["gbest_concentration"] is None and msg.payload["min_separation_m"] is None
    state = decode("plumefleet/f1/vehicle/3/state", encode("vehicle", STATE))
    assert state.kind == "vehicle" and state.payload == STATE


@pytest.mark.parametrize(
    "key, data, needle",
    [
        ("plumefleet/f/unknown", b"{}", "not a plumefleet key"),
        ("other/f/events", b"{}", "not a plumefleet key"),
        ("plumefleet/f/events", b"{not json", "not JSON"),
        ("plumefleet/f/events", b"\xff\xfe", "not JSON"),
        ("plumefleet/f/events", b"[1, 2]", "JSON object"),
        ("plumefleet/f/events", b'{"version": 2, "t": 0, "text": "x"}', "version 2"),
        ("plumefleet/f/events", b'{"t": 0, "text": "x"}', "version None"),
        ("plumefleet/f/events", b'{"version": 1, "t": 0}', "lacks text"),
        ("plumefleet/f/vehicle/2/samples",
         b'{"version": 1, "sysid": 3, "t": [], "position_ned": [], "concentration": []}',
         "differs from the key"),
    ],
)  # fmt: skip
def test_bus_decode_names_what_is_wrong(key, data, needle):
    with pytest.raises(BusPayloadError, match=needle):
        decode(key, data)


def test_encode_refuses_a_payload_missing_a_field_and_fleet_names_are_key_safe():
    with pytest.raises(BusPayloadError, match="lacks"):
        encode("vehicle", {"t": 0})
    assert check_fleet_name("lab-2_a") == "lab-2_a"
    for bad in ("", "a/b", "a*", "x" * 65, "ü"):
        with pytest.raises(ValueError):
            check_fleet_name(bad)


@pytest.mark.parametrize("name", ["paper", "scenarios/elsewhere-3d.toml"])
def test_scenario_survives_the_bus_as_json(name):
    from mavclient import ROOT

    scenario = load_scenario(name if name == "paper" else str(ROOT / name))
    back = parse_scenario(json.loads(json.dumps(scenario_to_dict(scenario))), scenario.source)
    assert back == scenario


# -- the zenoh session and publisher ---------------------------------------------------------
def test_bus_config_refuses_bad_specs_and_a_taken_port_is_explained(tmp_path):
    with pytest.raises(BusError, match="expected off"):
        bus_config("udp:1.2.3.4", "listen")
    with pytest.raises(BusError, match="no such config file"):
        bus_config(str(tmp_path / "none.json5"), "listen")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    first = open_session(endpoint, "listen")
    try:
        with pytest.raises(BusError, match="port is taken"):
            open_session(endpoint, "listen")
    finally:
        first.close()


def test_default_config_is_peer_mode_without_multicast_on_loopback():
    conf = json.loads(str(bus_config("tcp/127.0.0.1:7447", "listen")))
    assert conf["mode"] == "peer"
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert conf["connect"]["endpoints"] == []
    viewer = json.loads(str(bus_config("tcp/127.0.0.1:7447", "connect")))
    assert (
        viewer["listen"]["endpoints"] == [] and viewer["scouting"]["multicast"]["enabled"] is False
    )


@pytest.fixture
def bus_pair():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    gcs = open_session(endpoint, "listen")
    reader = open_session(endpoint, "connect")
    yield gcs, reader
    reader.close()


def test_nothing_is_encoded_for_keys_nobody_subscribes_to(bus_pair):
    gcs, _ = bus_pair
    pub = BusPublisher(gcs, "t4")
    for k in range(5):
        pub.listener("vehicle", {**STATE, "t": float(k)})
    pub.listener("summary", {"converged": True, "iterations": 1})  # kept for the queryable
    pub.close(linger_s=0.0)
    assert (pub.unheard, pub.published) == (5, 1)


def test_publisher_caps_the_state_rate_and_answers_the_summary_query(bus_pair):
    gcs, reader = bus_pair
    got: queue.Queue = queue.Queue()
    sub = reader.declare_subscriber("plumefleet/t1/**", lambda s: got.put(str(s.key_expr)))
    pub = BusPublisher(gcs, "t1", state_rate_hz=10.0)
    time.sleep(0.5)  # let the two sessions meet
    for k in range(100):  # 10 sim seconds at 10 ms: 100 states, at most 10 per second pass
        pub.listener("vehicle", {**STATE, "t": k * 0.01})
    pub.listener("summary", {"converged": True, "iterations": 7})
    deadline = time.monotonic() + 5
    keys = []
    while time.monotonic() < deadline and "plumefleet/t1/mission/summary" not in keys:
        with contextlib.suppress(queue.Empty):
            keys.append(got.get(timeout=0.5))
    assert keys.count("plumefleet/t1/vehicle/3/state") == 10
    replies = [r.ok for r in reader.get("plumefleet/t1/mission/summary", timeout=3.0) if r.ok]
    assert json.loads(replies[0].payload.to_string())["iterations"] == 7
    sub.undeclare()
    pub.close(linger_s=0.0)


def test_the_bus_lingers_for_summary_queries_only_when_someone_heard_the_summary(bus_pair):
    gcs, reader = bus_pair
    alone = BusPublisher(open_session(f"tcp/127.0.0.1:{free_tcp_port()}", "listen"), "t5")
    # nobody subscribes: its close does not wait its linger out
    alone.listener("summary", {"converged": True, "iterations": 3})
    started = time.monotonic()
    alone.close(linger_s=120.0)
    assert time.monotonic() - started < 60.0
    heard: queue.Queue = queue.Queue()
    sub = reader.declare_subscriber("plumefleet/t6/mission/summary", heard.put)
    pub = BusPublisher(gcs, "t6")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # until the two sessions have met and it is heard
        pub.listener("summary", {"converged": True, "iterations": 4})
        with contextlib.suppress(queue.Empty):
            heard.get(timeout=0.5)
            break
    closing = threading.Thread(target=pub.close, kwargs={"linger_s": 8.0})
    closing.start()  # lingers: a subscriber that heard the summary may ask for it
    replies = [r.ok for r in reader.get("plumefleet/t6/mission/summary", timeout=10.0) if r.ok]
    assert json.loads(replies[0].payload.to_string())["iterations"] == 4
    assert closing.is_alive()
    sub.undeclare()
    closing.join(60)


def test_a_stalled_bus_drops_messages_and_never_blocks_the_caller(bus_pair):
    gcs, _ = bus_pair
    release = threading.Event()
    entered = threading.Event()

    class StalledPublisher:  # stands in for a zenoh put stuck on a congested link
        matching_status = types.SimpleNamespace(matching=True)

        def put(self, _data):
            entered.set()
            release.wait(10)

        def undeclare(self):
            pass

    pub = BusPublisher(gcs, "t2", queue_size=1)
    pub._publishers[key_for("t2", "event")] = StalledPublisher()
    pub.listener("event", {"t": 0.0, "text": "stalls the publishing thread"})
    assert entered.wait(5)
    for k in range(50):  # one fits in the queue, the rest are dropped at once
        pub.listener("event", {"t": float(k), "text": "x"})
    assert pub.dropped == 49
    release.set()
    pub.close(linger_s=0.0)


def test_publisher_survives_a_payload_it_cannot_encode(bus_pair):
    gcs, reader = bus_pair
    got: queue.Queue = queue.Queue()
    sub = reader.declare_subscriber("plumefleet/t3/**", lambda s: got.put(str(s.key_expr)))
    pub = BusPublisher(gcs, "t3")
    time.sleep(0.5)
    pub.listener("event", {"t": 0.0})  # no text: refused by the schema, logged
    pub.listener("event", {"t": 1.0, "text": "still publishing"})
    assert got.get(timeout=5) == "plumefleet/t3/events"
    sub.undeclare()
    pub.close(linger_s=0.0)


# -- the view's follower -------------------------------------------------------------------
def test_follower_skips_malformed_messages_and_other_fleets_and_ends_after_the_summary():
    f = BusFollower(fleet=None)
    f.on_message("plumefleet/a/events", b"garbage")
    f.on_message("plumefleet/a/events", encode("event", {"t": 1.0, "text": "first"}))
    f.on_message("plumefleet/b/events", encode("event", {"t": 1.0, "text": "other fleet"}))
    f.on_message("plumefleet/a/mission/summary", encode("summary", {"converged": True,
                                                                     "iterations": 3}))  # fmt: skip
    f.on_message("plumefleet/a/events", encode("event", {"t": 9.0, "text": "after the end"}))
    items = []
    while not f.events.empty():
        items.append(f.events.get())
    assert [batch[0][0] for batch in items[:-1]] == ["event", "summary"] and items[-1] is None
    assert (f.fleet, f.rejected, f.received) == ("a", 1, 2)


# -- Rerun helpers ---------------------------------------------------------------------------
def test_quaternion_matches_an_independent_zyx_rotation():
    rng = np.random.default_rng(3)
    rpy = rng.uniform([-1, -1.4, -3], [1, 1.4, 3], size=(50, 3))
    ours = quaternion_xyzw(*rpy.T)
    ref = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_quat()  # xyzw, yaw-pitch-roll
    sign = np.sign(np.sum(ours * ref, axis=1))[:, None]
    assert ours == pytest.approx(ref * sign, abs=1e-12)
    # and the rotation matrix printed under thesis (2.4)
    phi, theta, psi = rpy[0]
    c, s = np.cos, np.sin
    printed = np.array([
        [c(theta) * c(psi), s(phi) * s(theta) * c(psi) - c(phi) * s(psi),
         c(phi) * s(theta) * c(psi) + s(phi) * s(psi)],
        [c(theta) * s(psi), s(phi) * s(theta) * s(psi) + c(phi) * c(psi),
         c(phi) * s(theta) * s(psi) - s(phi) * c(psi)],
        [-s(theta), s(phi) * c(theta), c(phi) * c(theta)],
    ])  # fmt: skip
    assert Rotation.from_quat(ours[0]).as_matrix() == pytest.approx(printed, abs=1e-12)


@pytest.mark.parametrize("name", ["paper", "scenarios/elsewhere-3d.toml"])
def test_plume_slice_contains_the_true_maximum_as_its_peak(name):
    from mavclient import ROOT

    scenario = load_scenario(name if name == "paper" else str(ROOT / name))
    field = plume_slice(scenario, cells=40)
    truth, value = plume_from_section(scenario.plume).true_maximum(
        scenario.search.min_ned, scenario.search.max_ned
    )
    peak = int(np.argmax(field.concentration))
    assert field.concentration[peak] == pytest.approx(value, rel=1e-12)
    assert field.vertices_ned[peak] == pytest.approx(truth, abs=1e-9)
    assert field.triangles.max() < len(field.vertices_ned)
    colours = colour_ramp(field.concentration)
    assert colours.shape == (len(field.vertices_ned), 3) and colours.dtype == np.uint8
    assert list(colours[peak]) == [253, 231, 37]  # the ramp's top colour at the peak


@pytest.mark.parametrize(
    "text, kind, extra",
    [
        ("auto", "auto", {}),
        ("off", "off", {}),
        ("serve", "serve", {"port": 9876}),
        ("serve:9100", "serve", {"port": 9100}),
        ("connect", "connect", {"url": "rerun+http://127.0.0.1:9876/proxy"}),
        ("connect:rerun+http://10.0.0.2:9877/proxy", "connect",
         {"url": "rerun+http://10.0.0.2:9877/proxy"}),
    ],
)  # fmt: skip
def test_rerun_modes_parse(text, kind, extra):
    mode = parse_rerun_mode(text)
    assert mode.kind == kind
    for key, value in extra.items():
        assert getattr(mode, key) == value
    assert parse_rerun_mode("save:x.rrd").path.name == "x.rrd"
    with pytest.raises(RerunModeError):
        parse_rerun_mode("spawn:now")


def test_logger_batches_states_into_columns_and_grows_trails(tmp_path):
    rrd = tmp_path / "t.rrd"
    rec = rr.RecordingStream("plumefleet-test", recording_id="unit")
    rec.set_sinks(rr.FileSink(str(rrd)))
    events: queue.Queue = queue.Queue()
    for k in range(1, 4):
        for step in range(10):
            t = k + step * 0.1
            for sysid in (1, 2):
                pos = [1.0, float(sysid), -20.0 + t]
                events.put([("vehicle", {**STATE, "sysid": sysid, "t": t, "position_ned": pos})])
        samples = {"sysid": 1, "t": [k + 0.1, k + 0.3], "position_ned": [[1, 1, -20]] * 2,
                   "concentration": [k * 1.0, k * 2.0]}  # fmt: skip
        state = {"iteration": k, "t": k + 1.0, "gbest_position_ned": [1, 0, -20],
                 "gbest_concentration": k * 2.0, "spread_m": 5.0 / k, "min_separation_m": None,
                 "status": "search"}  # fmt: skip
        events.put([("samples", samples), ("iteration", state)])  # one batch of two
    events.put(None)
    log_batches(iter(events.get, None), RerunLogger(rec, flush_s=1000.0))  # one flush, at end
    rec.flush()
    rec.set_sinks()  # closes the file and writes its footer
    out = read_recording(rrd)
    assert len(out.rows["/world/vehicles/1"]) == 30
    assert out.column("/metrics/altitude/2", "Scalars:scalars")[0] == [pytest.approx(19.0)]
    assert out.column("/metrics/roll/1", "Scalars:scalars")[0] == [pytest.approx(5.729578, 1e-6)]
    assert out.column("/metrics/rotor_speeds/1", "Scalars:scalars")[0] == [300.0] * 4
    assert [r["Scalars:scalars"][0] for r in out.rows["/metrics/concentration/1"]] == [
        1.0, 2.0, 2.0, 4.0, 3.0, 6.0]  # fmt: skip
    trail = out.rows["/world/vehicles/2/trail"]
    assert [len(r["LineStrips3D:strips"][0]) for r in trail] == [1, 2, 3]
    assert "/metrics/swarm/min_separation" not in out.rows  # None is not plotted
    assert [r["pso_iteration"] for r in out.rows["/metrics/swarm/spread"]] == [1, 2, 3]


def test_map_draws_the_fleet_at_its_geodetic_positions_once_the_origin_is_known(tmp_path):
    """map/vehicles/<n> GeoPoints at the spherical-earth position of each NED state (worked
    out here independently: 1 m north is 1/111319.49 degrees of latitude at R = 6378137 m),
    nothing before the origin is told, a trail point per metre moved, the search box."""
    rrd = tmp_path / "map.rrd"
    rec = rr.RecordingStream("plumefleet-test", recording_id="map")
    rec.set_sinks(rr.FileSink(str(rrd)))
    logger = RerunLogger(rec, flush_s=1000.0)
    logger.log_batch([("vehicle", {**STATE, "sysid": 1, "t": 0.5})])
    logger.flush()  # no origin yet: no map
    lat0, lon0 = 47.397742, 8.545594
    logger.log_batch([("origin", {"lat": lat0, "lon": lon0, "alt": 488.0})])
    for step in range(5):
        pos = [10.0 + 0.5 * step, -20.0, -15.0]  # 2 m north over five states
        logger.log_batch([("vehicle", {**STATE, "sysid": 1, "t": 1.0 + step, "position_ned": pos})])
    logger.flush()
    scenario = load_scenario("paper")
    logger.log_batch([("scenario", {"scenario": scenario_to_dict(scenario), "source": "paper"})])
    with pytest.raises(ValueError, match="not a WGS-84"):
        logger.map.set_origin(math.nan, 0.0, 0.0)
    rec.flush()
    rec.set_sinks()
    out = read_recording(rrd)
    rows = out.rows["/map/vehicles/1"]
    assert len(rows) == 5  # the state before the origin was not drawn
    deg_per_m = 180.0 / (math.pi * 6378137.0)
    lat, lon = rows[-1]["GeoPoints:positions"][0]
    assert lat == pytest.approx(lat0 + 12.0 * deg_per_m, abs=1e-12)
    assert lon == pytest.approx(lon0 - 20.0 * deg_per_m / math.cos(math.radians(lat0)), abs=1e-12)
    trail = out.rows["/map/vehicles/1/trail"][-1]["GeoLineStrings:line_strings"][0]
    assert len(trail) == 3  # at 10 m, 11 m and 12 m north: a point per metre moved
    assert logger.map.origin == (lat0, lon0, 488.0)  # the first origin stays
    assert "/map/search_volume" in out.static and "/map/plume_source" in out.static


def test_the_default_blueprint_puts_the_map_beside_the_3d_world():
    def views(item):
        if isinstance(item, rrb.View):
            return [item]
        return [v for child in item.contents for v in views(child)]

    found = views(default_blueprint(load_scenario("paper")).root_container)
    maps = [v for v in found if isinstance(v, rrb.MapView)]
    worlds = [v for v in found if isinstance(v, rrb.Spatial3DView)]
    assert len(maps) == 1 and len(worlds) == 1
    assert str(maps[0].origin) == "/map"


def test_the_example_zenoh_config_is_the_loopback_default():
    from mavclient import ROOT

    conf = json.loads(str(bus_config(str(ROOT / "docs" / "zenoh-example.json5"), "listen")))
    assert conf["mode"] == "peer" and conf["scouting"]["multicast"]["enabled"] is False
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]


def test_frames_read_back_and_a_cut_stream_just_ends():
    import io
    import pickle
    import struct

    def frame(obj):
        data = pickle.dumps(obj)
        return struct.pack("<I", len(data)) + data

    batches = [[("event", {"t": 0.0, "text": "a"})], [("event", {"t": 1.0, "text": "b"})]]
    stream = b"".join(frame(b) for b in batches)
    assert list(read_frames(io.BytesIO(stream + struct.pack("<I", 0)))) == batches
    assert list(read_frames(io.BytesIO(stream[:-3]))) == batches[:1]  # a parent killed mid-frame


def test_a_stopped_rerun_child_never_blocks_the_mission_and_loses_nothing(tmp_path):
    import os
    import signal

    from gcs.live.rerun_output import RerunMode

    rrd = tmp_path / "recording.rrd"
    child = RerunProcess(RerunMode("save"), rrd, "unit")
    os.kill(child.process.pid, signal.SIGSTOP)  # a child that reads nothing for a while
    child.BATCH_S = 0.0  # a frame per event
    try:
        for k in range(6000):  # far more than a pipe holds (about 3 MB pickled)
            child.listener("vehicle", {**STATE, "sysid": 1 + k % 3, "t": k * 0.01})
        assert len(child._out) > 65536  # it buffered instead of waiting
    finally:
        os.kill(child.process.pid, signal.SIGCONT)
    child.close()
    assert child.process.returncode == 0
    rows = read_recording(rrd).rows
    assert sum(len(rows[f"/world/vehicles/{s}"]) for s in (1, 2, 3)) == 6000


def test_logger_skips_payloads_with_wrong_contents_and_keeps_going(tmp_path):
    rrd = tmp_path / "t.rrd"
    rec = rr.RecordingStream("plumefleet-test", recording_id="bad")
    rec.set_sinks(rr.FileSink(str(rrd)))
    logger = RerunLogger(rec)
    logger.log_batch([
        ("vehicle", {**STATE, "position_ned": "north-ish"}),
        ("vehicle", {**STATE, "rotor_speeds": ["fast"] * 4}),
        ("samples", {"sysid": 3, "t": [1.0], "position_ned": [[1, 2, 3]], "concentration": ["x"]}),
        ("samples", {"sysid": 3, "t": [1.0, 2.0], "position_ned": [[1, 2, 3]],
                     "concentration": [1.0]}),
        ("iteration", {"iteration": "first", "t": 0.0}),
        ("vehicle", STATE),
    ])  # fmt: skip
    logger.flush()
    rec.flush()
    rec.set_sinks()  # closes the file and writes its footer
    assert logger.rejected == 5
    assert len(read_recording(rrd).rows["/world/vehicles/3"]) == 1
