"""The vehicle's truth log (``plumefleet sitl --tlog``, sitl/truth_log.py, protocol/tlog.py):
MAVProxy's tlog layout that pymavlink's mavutil reads, every frame sent and received as on
the wire (signed ones with their signature), the true state at 25 Hz of sim time from
component 200, and a log that survives SIGKILL up to about the last second."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from mavclient import ROOT, Gcs, SitlProcess, free_udp_port
from pymavlink import mavutil

from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav
from protocol.tlog import STAMP, TRUTH_COMPONENT_ID, read_records
from sitl.truth_log import TruthLog

ORIGIN = (-35.363261, 149.165230, 584.0)  # the paper scenario's
KEY = bytes(range(32))


def read_all(path: Path) -> list:
    """Every message mavutil reads from the tlog ``path`` (as mavutil.mavlink_connection
    opens it: pymavlink's mavmmaplog), each with its ``_timestamp``."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (msg := log.recv_match()) is not None:
            out.append(msg)
    finally:
        log.close()
    return out


def test_the_writer_lays_out_records_as_mavproxy_and_mavutil_reads_them_back(tmp_path):
    path = tmp_path / "deep" / "dir" / "v.tlog"  # the directory is made
    log = TruthLog(path, 7)
    sent = mav.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3).pack(mav.MAVLink(None, 7, 1))
    log.write(sent, wall_s=1_700_000_000.25)
    state = (10.0, -20.0, -30.0, 1.0, 2.0, -0.5, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03)
    log.sample(12.34, state, ORIGIN, mav.MAV_LANDED_STATE_IN_AIR, wall_s=1_700_000_001.5)
    log.close()
    data = path.read_bytes()
    assert STAMP.unpack_from(data, 0)[0] == 1_700_000_000_250_000  # big-endian microseconds
    assert data[8 : 8 + len(sent)] == sent  # then the frame, byte for byte
    starts, lengths = read_records(data)
    assert len(starts) == 4 and starts[0] == 8 and lengths[0] == len(sent)
    msgs = read_all(path)
    assert [m.get_type() for m in msgs] == [
        "HEARTBEAT", "SIM_STATE", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"]  # fmt: skip
    assert msgs[0].get_srcComponent() == 1
    assert all(m.get_srcComponent() == TRUTH_COMPONENT_ID for m in msgs[1:])
    assert all(m.get_srcSystem() == 7 for m in msgs)
    assert abs(msgs[0]._timestamp - 1_700_000_000.25) < 1e-6
    assert all(abs(m._timestamp - 1_700_000_001.5) < 1e-6 for m in msgs[1:])
    sim, local, landed = msgs[1:]
    lat, lon, alt = geodetic_from_ned(ORIGIN, 10.0, -20.0, -30.0)
    assert (sim.lat_int, sim.lon_int) == (round(lat * 1e7), round(lon * 1e7))
    assert abs(sim.alt - alt) < 1e-3 and abs(sim.alt - 614.0) < 1e-3
    assert abs(sim.yaw - 1.5) < 1e-6 and abs(sim.vd + 0.5) < 1e-6 and abs(sim.zgyro - 0.03) < 1e-6
    # q1..q4 = w, x, y, z of R_Z(yaw) R_Y(pitch) R_X(roll): a unit quaternion
    assert abs(sim.q1**2 + sim.q2**2 + sim.q3**2 + sim.q4**2 - 1.0) < 1e-6
    assert local.time_boot_ms == 12340
    assert (local.x, local.y, local.z, local.vx) == (10.0, -20.0, -30.0, 1.0)
    assert landed.landed_state == mav.MAV_LANDED_STATE_IN_AIR


def test_a_tlog_whose_directory_cannot_be_made_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    tlog = tmp_path / "file" / "x" / "v.tlog"
    result = subprocess.run(
        [sys.executable, "-m", "sitl", "--sysid", "1", "--mavlink",
         f"udpin:127.0.0.1:{free_udp_port()}", "--params", str(tmp_path / "p.json"),
         "--tlog", str(tlog)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("plumefleet sitl: error: ")
    assert "v.tlog" in lines[0] and "Traceback" not in result.stderr


def fly(gcs: Gcs, altitude_m: float) -> None:
    """GUIDED, arm, take off (retried: at speedup the vehicle may disarm while idle)."""
    for attempt in range(3):
        try:
            gcs.takeoff(altitude_m)
            return
        except AssertionError:
            if attempt == 2:
                raise


def test_a_vehicle_logs_what_it_sends_and_receives_signed_and_its_truth_at_25_hz(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)
    tlog = tmp_path / "logs" / "vehicle-4.tlog"
    sitl = SitlProcess(tmp_path, sysid=4, speedup=20.0,
                       extra=("--tlog", str(tlog), "--signing-key", str(key_file)))  # fmt: skip
    gcs = Gcs(sitl.port, signing_key=KEY)
    try:
        gcs.connect()
        fly(gcs, 5.0)
        assert gcs.recv("SYSTEM_TIME", 10, lambda m: m.time_boot_ms > 30_000) is not None
    finally:
        gcs.close()
        assert sitl.close() == 0  # SIGTERM: the log is closed cleanly
    data = tlog.read_bytes()
    starts, lengths = read_records(data)
    assert starts[-1] + lengths[-1] == len(data)  # a clean close leaves no cut record
    by_source = Counter((data[s + 5], data[s + 6]) for s in starts)
    assert by_source[(4, 1)] > 100  # what the vehicle sent
    assert by_source[(255, 190)] > 10  # what it received from the test's ground station
    signed = [data[s + 2] & 1 for s in starts if data[s + 6] in (1, 190)]
    assert all(signed), "every frame on the signed link is logged with its signature"
    assert not any(data[s + 2] & 1 for s in starts if data[s + 6] == TRUTH_COMPONENT_ID)
    msgs = read_all(tlog)
    truth = [m for m in msgs if m.get_srcComponent() == TRUTH_COMPONENT_ID]
    kinds = Counter(m.get_type() for m in truth)
    assert set(kinds) == {"SIM_STATE", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"}
    assert len(set(kinds.values())) == 1
    times = [m.time_boot_ms for m in truth if m.get_type() == "LOCAL_POSITION_NED"]
    assert all(b - a == 40 for a, b in itertools.pairwise(times))  # 25 Hz of sim time
    assert kinds["SIM_STATE"] == len(times) and times[0] == 40 and len(times) >= 25 * 30
    landed = [m.landed_state for m in truth if m.get_type() == "EXTENDED_SYS_STATE"]
    assert landed[0] == mav.MAV_LANDED_STATE_ON_GROUND
    assert mav.MAV_LANDED_STATE_IN_AIR in landed
    top = min(m.z for m in truth if m.get_type() == "LOCAL_POSITION_NED")
    assert -5.5 < top < -4.5
    heard = [m for m in msgs if m.get_srcSystem() == 255]
    assert {"HEARTBEAT", "COMMAND_LONG"} <= {m.get_type() for m in heard}
    stamps = [m._timestamp for m in msgs]
    assert all(abs(t - time.time()) < 600 for t in stamps)  # the wall clock, Unix seconds


def test_a_vehicle_killed_mid_flight_leaves_a_log_read_to_within_a_second_of_the_kill(tmp_path):
    tlog = tmp_path / "vehicle-1.tlog"
    sitl = SitlProcess(tmp_path, sysid=1, speedup=5.0, extra=("--tlog", str(tlog)))
    gcs = Gcs(sitl.port)
    try:
        gcs.connect()
        fly(gcs, 8.0)
        gcs.recv("HEARTBEAT", 2.0)  # flying a little longer
        killed_at = time.time()
        os.kill(sitl.proc.pid, signal.SIGKILL)
        sitl.proc.wait(timeout=10)
    finally:
        gcs.close()
        sitl.close()
    assert sitl.proc.returncode == -signal.SIGKILL
    msgs = read_all(tlog)  # a record cut by the kill does not stop mavutil
    truth = [m for m in msgs if m.get_srcComponent() == TRUTH_COMPONENT_ID]
    assert truth, "nothing of the flight survived the kill"
    last = truth[-1]._timestamp
    assert killed_at - 1.2 < last <= killed_at + 0.01, (killed_at, last)
    heights = [m.alt - ORIGIN[2] for m in truth if m.get_type() == "SIM_STATE"]
    assert heights[-1] > 7.0  # the log reaches into the flight, not only its start
    assert len(read_records(tlog.read_bytes())[0]) >= len(msgs)


def test_the_log_is_flushed_while_a_lockstep_vehicle_waits_for_a_grant(tmp_path):
    """The bus is there but no clock grants (a bare zenoh router), so the vehicle never
    steps: the heartbeats it receives are on disk within about a second all the same."""
    import zenoh

    from gcs.launcher import free_tcp_port
    from gcs.live.zenoh_router import router_config

    tlog = tmp_path / "v.tlog"
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = zenoh.open(router_config([bus]))
    sitl = SitlProcess(tmp_path, sysid=2, extra=("--tlog", str(tlog), "--lockstep",
                                                 "--zenoh", bus))  # fmt: skip
    gcs = Gcs(sitl.port)
    try:
        deadline = time.monotonic() + 30.0  # heart-beating until the vehicle has logged some
        while time.monotonic() < deadline and not received(tlog):
            gcs.recv("HEARTBEAT", 0.5)
        sent_until = time.time()
        assert received(tlog), "no heartbeat the vehicle received reached its log"
        time.sleep(1.5)  # nothing more is sent; what was received is on disk by now
        stamps = [m._timestamp for m in read_all(tlog) if m.get_srcSystem() == 255]
        assert sitl.proc.poll() is None  # still waiting for its first grant
        assert max(stamps) > sent_until - 1.2
    finally:
        gcs.close()
        sitl.close()
        router.close()


def received(tlog: Path) -> bool:
    """Whether the log on disk holds a frame from system 255 (the test's ground station)."""
    if not tlog.exists():
        return False
    data = tlog.read_bytes()
    return any(data[s + 5] == 255 for s in read_records(data)[0])
