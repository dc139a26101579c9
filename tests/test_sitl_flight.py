"""The SITL vehicle over real MAVLink 2 on loopback: what a GCS sees and can do."""

import json
import math
import time

import pytest
from mavclient import Gcs, SitlProcess, free_udp_port, mav, sitl_and_gcs

GUIDED, LAND, RTL = 4, 9, 6


def test_heartbeat_says_quadrotor_ardupilot_standby(tmp_path):
    with sitl_and_gcs(tmp_path) as (_sitl, gcs):
        hb = gcs.connect()
        assert hb.type == mav.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == 0  # STABILIZE on boot, as ArduCopter
        assert hb.system_status == mav.MAV_STATE_STANDBY
        assert hb.get_srcSystem() == 1 and hb.mavlink_version == 3
        assert gcs.conn.WIRE_PROTOCOL_VERSION == "2.0"


def test_guided_takeoff_targets_and_land(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        assert gcs.takeoff(10.0) is not None
        hb = gcs.recv("HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == GUIDED
        assert hb.system_status == mav.MAV_STATE_ACTIVE
        # holds 10 +- 0.2 m after the climb
        samples = [gcs.position() for _ in range(20)]
        assert all(abs(m.z + 10.0) < 0.2 for m in samples)
        # a position target, echoed, then reached and held
        gcs.goto(6.0, -4.0, -12.0, 0.5)
        echo = gcs.recv("POSITION_TARGET_LOCAL_NED", 5, lambda m: abs(m.x - 6.0) < 1e-3)
        assert echo is not None and echo.y == pytest.approx(-4.0) and echo.yaw == pytest.approx(0.5)
        held = gcs.recv(
            "LOCAL_POSITION_NED",
            40,
            lambda m: (
                math.dist((m.x, m.y, m.z), (6, -4, -12)) < 0.05 and math.hypot(m.vx, m.vy) < 0.05
            ),
        )
        assert held is not None
        att = gcs.recv("ATTITUDE", 5)
        assert att.yaw == pytest.approx(0.5, abs=0.02)
        # a velocity target moves the vehicle, then times out after 3 s to a stop
        gcs.velocity(2.0, 0.0, 0.0)
        moving = gcs.recv("LOCAL_POSITION_NED", 5, lambda m: m.vx > 1.5)
        assert moving is not None
        assert gcs.statustext("velocity target timed out", 10) is not None
        stopped = gcs.recv("LOCAL_POSITION_NED", 20, lambda m: abs(m.vx) < 0.05)
        assert stopped is not None and stopped.x > 8.0
        # land: landed state, then disarmed
        ack = gcs.command(mav.MAV_CMD_NAV_LAND)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        landed = gcs.recv(
            "EXTENDED_SYS_STATE", 60, lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        )
        assert landed is not None
        disarmed = gcs.recv(
            "HEARTBEAT",
            20,
            lambda m: m.get_srcSystem() == 1 and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
        )
        assert disarmed is not None and disarmed.custom_mode == LAND
        final = gcs.position()
        assert final.z == pytest.approx(0.0, abs=0.01)


def test_refusals_are_truthful_and_explained(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        # take-off while disarmed
        ack = gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
        assert ack.result == mav.MAV_RESULT_FAILED
        assert gcs.statustext("Takeoff") is not None
        # RTL needs flying; LAND mode refuses arming (ArduCopter)
        assert gcs.set_mode(RTL).result == mav.MAV_RESULT_FAILED
        assert gcs.set_mode(LAND).result == mav.MAV_RESULT_ACCEPTED
        ack = gcs.arm()
        assert ack.result == mav.MAV_RESULT_FAILED
        assert gcs.statustext("Arm: Mode not armable") is not None
        # an unknown command
        ack = gcs.command(mav.MAV_CMD_DO_DIGICAM_CONTROL, 1)
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        # a mode that does not exist
        assert gcs.set_mode(42).result == mav.MAV_RESULT_FAILED
        # in flight: NaN and out-of-fence targets are refused, the last good target stays
        gcs.takeoff(8.0)
        gcs.goto(2.0, 2.0, -8.0)
        gcs.recv(
            "LOCAL_POSITION_NED",
            30,
            lambda m: (
                math.dist((m.x, m.y, m.z), (2, 2, -8)) < 0.05 and math.hypot(m.vx, m.vy) < 0.05
            ),
        )
        gcs.goto(float("nan"), 1.0, -8.0)
        assert gcs.statustext("not a finite number") is not None
        gcs.goto(5000.0, 0.0, -8.0)
        assert gcs.statustext("outside the fence") is not None
        gcs.goto(0.0, 0.0, 5.0)
        assert gcs.statustext("below home") is not None
        for _ in range(10):
            m = gcs.position()
            assert math.dist((m.x, m.y, m.z), (2, 2, -8)) < 0.1
        echo = gcs.recv("POSITION_TARGET_LOCAL_NED", 5)
        assert (echo.x, echo.y) == (pytest.approx(2.0), pytest.approx(2.0))
        # disarm in the air is refused without force
        ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack.result == mav.MAV_RESULT_FAILED


def test_parameters_are_checked_and_survive_a_restart(tmp_path):
    port = free_udp_port()
    sitl = SitlProcess(tmp_path, port=port)
    gcs = Gcs(port)
    try:
        gcs.connect()
        assert gcs.param("PSC_KP").param_value == pytest.approx(2.0)
        assert gcs.set_param("PSC_KP", 1.5).param_value == pytest.approx(1.5)
        # out of range: refused, the standing value is reported back
        answer = gcs.set_param("FS_GCS_TIMEOUT", 1e9)
        assert answer.param_value == pytest.approx(5.0)
        assert gcs.statustext("outside") is not None
        # a fraction for an integer parameter is stored as ArduPilot casts it (0.5 -> 0)
        assert gcs.set_param("FENCE_ENABLE", 0.5).param_value == 0.0
        # unknown: refused with a reason
        gcs.conn.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 3.0, mav.MAV_PARAM_TYPE_REAL32)
        assert gcs.statustext("unknown parameter") is not None
        gcs.conn.mav.param_request_list_send(1, 1)
        names = set()
        while True:
            msg = gcs.recv("PARAM_VALUE", 3)
            if msg is None:
                break
            names.add(msg.param_id)
            if len(names) == msg.param_count:
                break
        assert {"FS_GCS_ENABLE", "FENCE_RADIUS", "ANGLE_MAX", "SYN_LAM_Z", "PSC_KD"} <= names
    finally:
        gcs.close()
        sitl.close()
    sitl = SitlProcess(tmp_path, port=port)
    gcs = Gcs(port)
    try:
        gcs.connect()
        assert gcs.param("PSC_KP").param_value == pytest.approx(1.5)
    finally:
        gcs.close()
        sitl.close()


def test_physics_rate_is_sim_rate_hz_read_at_boot(tmp_path):
    # ArduPilot SITL's SIM_RATE_HZ: physics at the controller's own 500 Hz (the controller
    # holds its output between its updates, so the flight is the same to 1e-9 rad, at
    # about 1.5x less CPU); a rate the controller's cannot divide is refused with a reason
    (tmp_path / "params-1.json").write_text(json.dumps({"SIM_RATE_HZ": 500}))
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        assert gcs.param("SIM_RATE_HZ").param_value == 500
        assert gcs.set_param("SIM_RATE_HZ", 700).param_value == 500
        assert gcs.statustext("not a whole multiple of 500") is not None
        assert gcs.takeoff(10.0) is not None
        gcs.goto(3.0, -2.0, -12.0, 0.0)

        def arrived(m) -> bool:
            return math.dist((m.x, m.y, m.z), (3, -2, -12)) < 0.05 and math.hypot(m.vx, m.vy) < 0.05

        assert gcs.recv("LOCAL_POSITION_NED", 40, arrived) is not None
        # time stamps still move in whole physics steps of 2 ms
        stamps = [gcs.recv("ATTITUDE", 5).time_boot_ms for _ in range(10)]
        assert all(t % 2 == 0 for t in stamps) and stamps == sorted(stamps)


def test_set_message_interval_rate_is_measured_true(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=2.0) as (_sitl, gcs):
        gcs.connect()
        ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 40_000)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        gcs.recv("ATTITUDE", 2)
        first = gcs.recv("ATTITUDE", 2)
        count, last = 0, first
        while last.time_boot_ms - first.time_boot_ms < 5000:
            last = gcs.recv("ATTITUDE", 2)
            count += 1
        rate = count / ((last.time_boot_ms - first.time_boot_ms) / 1000.0)
        assert rate == pytest.approx(25.0, rel=0.10)
        # wall-clock rate at speedup 2: twice that
        t0, n = time.monotonic(), 0
        while time.monotonic() - t0 < 3.0:
            if gcs.recv("ATTITUDE", 1):
                n += 1
        assert n / (time.monotonic() - t0) == pytest.approx(50.0, rel=0.15)
        # off, and back to the default
        gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1)
        gcs.recv("HEARTBEAT", 1)
        assert gcs.recv("ATTITUDE", 2) is None
        ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000)
        assert ack.result == mav.MAV_RESULT_FAILED
        # REQUEST_MESSAGE and capabilities
        ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        origin = gcs.recv("GPS_GLOBAL_ORIGIN", 3)
        assert origin.latitude == round(-35.363261 * 1e7)
        gcs.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        version = gcs.recv("AUTOPILOT_VERSION", 3)
        assert version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        gcs.conn.mav.timesync_send(0, 777)
        sync = gcs.recv("TIMESYNC", 3, lambda m: m.ts1 == 777)
        assert sync is not None and sync.tc1 > 1e9  # sim time in ns, seconds after boot


def test_gcs_failsafe_lands_and_disarms(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        gcs.takeoff(6.0)
        start = gcs.recv("ATTITUDE", 2).time_boot_ms
        gcs.silent = True
        hb = gcs.recv("HEARTBEAT", 20, lambda m: m.custom_mode == LAND)
        assert hb is not None and hb.system_status == mav.MAV_STATE_CRITICAL
        land_ms = gcs.recv("ATTITUDE", 2).time_boot_ms
        assert (land_ms - start) / 1000.0 <= 5.0 + 1.0  # FS_GCS_TIMEOUT + 1 s
        assert gcs.statustext("GCS failsafe") is not None
        disarmed = gcs.recv(
            "HEARTBEAT", 60, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        )
        assert disarmed is not None


def test_battery_failsafe_lands(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=10.0) as (_sitl, gcs):
        gcs.connect()
        gcs.set_param("BATT_CAPACITY", 100)
        gcs.set_param("BATT_CRT_MAH", 80)
        gcs.takeoff(5.0)
        assert gcs.recv("HEARTBEAT", 30, lambda m: m.custom_mode == LAND) is not None
        assert gcs.statustext("Battery critical") is not None
        battery = gcs.recv("BATTERY_STATUS", 3)
        assert battery.current_consumed >= 20


def test_fence_breach_returns_home(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        gcs.set_param("FENCE_ALT_MAX", 10)
        gcs.takeoff(8.0)
        gcs.velocity(0.0, 0.0, -2.0)
        assert gcs.recv("HEARTBEAT", 20, lambda m: m.custom_mode == RTL) is not None
        assert gcs.statustext("Fence breach") is not None


def test_global_int_target(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        gcs.takeoff(5.0)
        home = gcs.recv("GLOBAL_POSITION_INT", 3)
        lat = home.lat + round(10.0 / 6378137.0 * 180 / math.pi * 1e7)  # 10 m north
        gcs.conn.mav.set_position_target_global_int_send(
            0,
            1,
            1,
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0b110111111000,
            lat,
            home.lon,
            7.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        there = gcs.recv(
            "LOCAL_POSITION_NED", 30, lambda m: math.dist((m.x, m.y, m.z), (10, 0, -7)) < 0.1
        )
        assert there is not None


def test_signing_drops_unsigned_commands(tmp_path):
    key = bytes(range(32))
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    port = free_udp_port()
    sitl = SitlProcess(tmp_path, port=port, extra=["--signing-key", str(key_file)])
    unsigned = Gcs(port)
    signed = Gcs(port, signing_key=key)
    try:
        hb = signed.connect()
        assert hb is not None
        assert signed.set_mode(GUIDED).result == mav.MAV_RESULT_ACCEPTED
        unsigned.conn.mav.command_long_send(
            1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        time.sleep(1.0)
        hb = signed.recv("HEARTBEAT", 3)
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert signed.arm().result == mav.MAV_RESULT_ACCEPTED
    finally:
        unsigned.close()
        signed.close()
        sitl.close()
    assert "signing_rejected': " in sitl.log.read_text()
    assert "'signing_rejected': 0" not in sitl.log.read_text()


def test_udpout_sends_to_a_listening_gcs(tmp_path):
    from pymavlink import mavutil

    port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    sitl = SitlProcess(tmp_path, extra=["--mavlink", f"udpout:127.0.0.1:{port}"])
    try:
        hb = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
        assert hb is not None and hb.get_srcSystem() == 1
    finally:
        sitl.close()
        listener.close()


def test_messages_for_another_system_are_ignored(tmp_path):
    with sitl_and_gcs(tmp_path) as (_sitl, gcs):
        gcs.connect()
        gcs.conn.mav.command_long_send(7, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
        assert gcs.recv("COMMAND_ACK", 2) is None
        assert gcs.recv("HEARTBEAT", 3).custom_mode == 0


def test_bad_sitl_arguments_exit_2(tmp_path):
    import subprocess
    import sys

    for args in (
        ["--sysid", "0"],
        ["--sysid", "1", "--mavlink", "tcp:1.2.3.4"],
        ["--sysid", "1", "--scenario", str(tmp_path / "none.toml")],
        ["--sysid", "1", "--signing-key", str(tmp_path / "nokey")],
    ):
        r = subprocess.run(
            [sys.executable, "-m", "sitl", *args], capture_output=True, text=True, timeout=30
        )
        assert r.returncode == 2, args
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
