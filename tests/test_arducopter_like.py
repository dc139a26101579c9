"""The sitl where clients look at it as at ArduCopter: parameter wire types, readiness (home,
origin, SYS_STATUS bits, arming), DO_REPOSITION, CONDITION_YAW, and --stock-arducopter.

Real processes, real MAVLink bytes on 127.0.0.1 (tests/mavclient.py)."""

import math
import time

import pytest
from mavclient import sitl_and_gcs

from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav
from protocol.scenario import load_scenario

GUIDED, LOITER = 4, 5
INT8, INT16, INT32 = mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_INT32
REAL32 = mav.MAV_PARAM_TYPE_REAL32
# ArduCopter's declarations (ArduPilot master): ArduCopter/Parameters.h (AP_Int16 sysid_this_mav,
# sysid_my_gcs, land_speed; AP_Int32 rtl_altitude; AP_Int8 failsafe_gcs; ParametersG2 AP_Float
# fs_gcs_timeout, AP_Int32 fs_options), libraries/AP_Vehicle/AP_MultiCopter.h (AP_Int16 angle_max),
# libraries/AC_WPNav/AC_WPNav.h (AP_Float _wp_speed_cms, _wp_speed_up_cms, _wp_speed_down_cms),
# libraries/AC_Fence/AC_Fence.h (AP_Int8 _enabled, _action; AP_Float _circle_radius, _alt_max),
# libraries/AP_BattMonitor/AP_BattMonitor_Params.h (AP_Int32 _pack_capacity, AP_Float
# _critical_capacity). Every other parameter is ours and REAL32.
ARDUCOPTER_TYPES = {
    "SYSID_THISMAV": INT16, "SYSID_MYGCS": INT16, "ANGLE_MAX": INT16,
    "WPNAV_SPEED": REAL32, "WPNAV_SPEED_UP": REAL32, "WPNAV_SPEED_DN": REAL32,
    "WPNAV_RADIUS": REAL32,
    "LAND_SPEED": INT16, "RTL_ALT": INT32, "FS_GCS_ENABLE": INT8, "FS_GCS_TIMEOUT": REAL32,
    "FS_OPTIONS": INT32,
    "FENCE_ENABLE": INT8, "FENCE_ACTION": INT8, "FENCE_RADIUS": REAL32, "FENCE_ALT_MAX": REAL32,
    "BATT_CAPACITY": INT32, "BATT_CRT_MAH": REAL32,
    "SIM_RATE_HZ": INT16,  # ArduCopter SITL's own (libraries/SITL/SITL.h loop_rate_hz)
}  # fmt: skip
S = mav  # short for the SYS_STATUS bit names below
ALWAYS_HEALTHY = (
    S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)  # fmt: skip
GPS, PREARM = S.MAV_SYS_STATUS_SENSOR_GPS, S.MAV_SYS_STATUS_PREARM_CHECK


def read_all_params(gcs) -> dict[str, object]:
    gcs.conn.mav.param_request_list_send(gcs.target, 1)
    params: dict[str, object] = {}
    while True:
        msg = gcs.recv("PARAM_VALUE", 3)
        assert msg is not None, f"parameter list stopped after {len(params)}"
        params[msg.param_id] = msg
        if len(params) == msg.param_count:
            return params


def set_param(gcs, name: str, value: float, wire_type: int):
    gcs.conn.mav.param_set_send(gcs.target, 1, name.encode(), value, wire_type)
    return gcs.recv("PARAM_VALUE", 5, lambda m: m.param_id == name)


def test_every_parameter_carries_its_arducopter_type_and_ints_set_and_read_back(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        params = read_all_params(gcs)
        assert set(ARDUCOPTER_TYPES) <= set(params)
        ours = {"SIM_GAS_FAULT": INT8}  # our one enum; our other parameters are REAL32
        for name, msg in params.items():
            assert msg.param_type == {**ARDUCOPTER_TYPES, **ours}.get(name, REAL32), name
        assert params["SYSID_THISMAV"].param_value == 1.0  # the value cast to float
        assert params["RTL_ALT"].param_value == 1500.0
        assert params["FS_GCS_ENABLE"].param_value == 5.0  # ours; ArduCopter's is 0 (below)
        assert params["FS_OPTIONS"].param_value == 16.0  # ArduCopter's default
        # ints set with their own type, with REAL32 (ArduPilot ignores the sent type), and
        # a fraction (ArduPilot's cast); the answer always carries the parameter's own type
        for name, value, sent_type, stored in [
            ("LAND_SPEED", 75, INT16, 75.0),
            ("RTL_ALT", 2500, REAL32, 2500.0),
            ("FS_GCS_ENABLE", 1, INT8, 1.0),
            ("FS_GCS_ENABLE", 7, INT8, 7.0),  # ArduCopter's 7: BRAKE, or LAND
            ("BATT_CAPACITY", 4321.7, INT32, 4321.0),
        ]:
            answer = set_param(gcs, name, value, sent_type)
            assert (answer.param_value, answer.param_type) == (stored, ARDUCOPTER_TYPES[name])
            again = gcs.param(name)
            assert (again.param_value, again.param_type) == (stored, ARDUCOPTER_TYPES[name])
        # out of range is still refused and the standing value is reported, typed
        answer = set_param(gcs, "ANGLE_MAX", 9000, INT16)
        assert (answer.param_value, answer.param_type) == (3000.0, INT16)
        assert gcs.statustext("outside") is not None
        # so is an FS_GCS_ENABLE beyond ArduCopter's 0-7
        for value in (8, -1):
            answer = set_param(gcs, "FS_GCS_ENABLE", value, INT8)
            assert (answer.param_value, answer.param_type) == (7.0, INT8)
            assert gcs.statustext(f"FS_GCS_ENABLE: {value} is outside [0, 7]") is not None


def mavsdk_health(status, home_seen: bool, local_seen: bool) -> tuple[bool, bool]:
    """(health_all_ok, is_armable) as MAVSDK's telemetry_impl.cpp computes them from
    SYS_STATUS, HOME_POSITION and LOCAL_POSITION_NED."""

    def ok(bit):
        return bool(status.onboard_control_sensors_health & bit)

    global_ok = all(
        getattr(status, f"onboard_control_sensors_{f}") & GPS for f in ("present", "enabled")
    ) and ok(GPS)
    all_ok = (
        ok(S.MAV_SYS_STATUS_SENSOR_3D_GYRO) and ok(S.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
        and ok(S.MAV_SYS_STATUS_SENSOR_3D_MAG) and (global_ok or local_seen) and global_ok
        and home_seen
    )  # fmt: skip
    return all_ok, ok(PREARM)


def test_stock_vehicle_is_ready_late_and_a_client_that_waits_for_health_arms_at_once(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0, extra=["--stock-arducopter"]) as (_sitl, gcs):
        gcs.connect()
        # stock ArduCopter sends nothing but heartbeats until asked (SRx_* = 0)
        assert gcs.recv(["SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT"],
                        1.5) is None  # fmt: skip
        for msg_id in (mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 200_000)
            assert ack.result == mav.MAV_RESULT_ACCEPTED
        # before the position estimate: no home (REQUEST_MESSAGE accepted, nothing sent),
        # no origin, no local position, GPS and PREARM not healthy, arming refused
        ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        status = gcs.recv("SYS_STATUS", 3)
        assert status.onboard_control_sensors_health & ALWAYS_HEALTHY == ALWAYS_HEALTHY
        assert status.onboard_control_sensors_present & (GPS | PREARM) == GPS | PREARM
        assert not status.onboard_control_sensors_health & (GPS | PREARM)
        assert mavsdk_health(status, False, False) == (False, False)
        ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_FAILED  # ArduCopter answers FAILED
        assert gcs.statustext("Arm: Need Position Estimate") is not None
        assert gcs.recv(["HOME_POSITION", "GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED"], 1) is None
        # wait as a MAVSDK client does, then arm at once: accepted
        home_seen = local_seen = origin_seen = False
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            msg = gcs.recv(["SYS_STATUS", "HOME_POSITION", "LOCAL_POSITION_NED",
                            "GPS_GLOBAL_ORIGIN"], 2)  # fmt: skip
            if msg is None:
                continue
            kind = msg.get_type()
            home_seen |= kind == "HOME_POSITION"
            local_seen |= kind == "LOCAL_POSITION_NED"
            origin_seen |= kind == "GPS_GLOBAL_ORIGIN"
            if kind == "SYS_STATUS":
                all_ok, armable = mavsdk_health(msg, home_seen, local_seen)
                if all_ok and armable:
                    break
        else:
            pytest.fail("health never became all ok")
        assert origin_seen and home_seen  # sent unasked when set (ArduCopter set_home)
        ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, gcs.statustexts[-3:]
        assert gcs.statustext("EKF3 IMU0 origin set") is not None
        # armed: PREARM stays healthy
        status = gcs.recv("SYS_STATUS", 3)
        assert status.onboard_control_sensors_health & PREARM


def test_stock_vehicle_knows_no_gas_stream_and_has_its_own_origin(tmp_path):
    origin = load_scenario("paper").origin
    extra = ["--stock-arducopter", "--spawn=12,-7,0"]
    with sitl_and_gcs(tmp_path, speedup=10.0, extra=extra) as (_sitl, gcs):
        gcs.connect()
        ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 251, 200_000)
        assert ack.result == mav.MAV_RESULT_FAILED
        assert gcs.statustext("No ap_message for mavlink id (251)") is not None
        ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, 251)
        assert ack.result == mav.MAV_RESULT_FAILED
        assert gcs.recv("NAMED_VALUE_FLOAT", 1) is None
        params = read_all_params(gcs)
        assert params["SYSID_THISMAV"].param_type == INT16
        # ArduCopter's default: no GCS failsafe at all
        assert (params["FS_GCS_ENABLE"].param_value, params["FS_GCS_ENABLE"].param_type) == (
            0.0, INT8)  # fmt: skip
        # the EKF origin is where it boots: local position starts at 0, 0
        gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5)
        here = gcs.recv("LOCAL_POSITION_NED", 10)
        assert math.hypot(here.x, here.y) < 0.01
        gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        got = gcs.recv("GPS_GLOBAL_ORIGIN", 3)
        lat, lon, _ = geodetic_from_ned((origin.lat, origin.lon, origin.alt), 12.0, -7.0, 0.0)
        assert abs(got.latitude - lat * 1e7) <= 1 and abs(got.longitude - lon * 1e7) <= 1


def test_default_vehicle_answers_unknown_streams_as_arducopter_and_is_ready_in_3_s(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=1.0) as (_sitl, gcs):
        gcs.connect()
        ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9000, 200_000)
        assert ack.result == mav.MAV_RESULT_FAILED
        assert gcs.statustext("No ap_message for mavlink id (9000)") is not None
        ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 251, 100_000)
        assert ack.result == mav.MAV_RESULT_ACCEPTED  # ours has the gas sensor
        assert gcs.recv("NAMED_VALUE_FLOAT", 2).name == "PLUME"
        assert gcs.recv("HOME_POSITION", 8) is not None
        assert 3.0 <= _sim_s(gcs) <= 5.0  # home is set when the estimate is ready, at 3 sim s
        status = gcs.recv("SYS_STATUS", 3)
        assert status.onboard_control_sensors_health & (GPS | PREARM) == GPS | PREARM
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED


def _sim_s(gcs) -> float:
    return gcs.recv("ATTITUDE", 2).time_boot_ms / 1000.0


def reposition(gcs, lat, lon, alt, frame, flags=0.0, as_int=True):
    cmd = mav.MAV_CMD_DO_REPOSITION
    if as_int:
        gcs.conn.mav.command_int_send(gcs.target, 1, frame, cmd, 0, 0, -1, flags, 0, math.nan,
                                      round(lat * 1e7), round(lon * 1e7), alt)  # fmt: skip
    else:
        gcs.conn.mav.command_long_send(gcs.target, 1, cmd, 0, -1, flags, 0, math.nan,
                                       lat, lon, alt)  # fmt: skip
    return gcs.recv("COMMAND_ACK", 5, lambda m: m.command == cmd)


def test_do_reposition_flies_guided_to_the_point_and_refuses_truthfully(tmp_path):
    o = load_scenario("paper").origin
    origin = (o.lat, o.lon, o.alt)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        lat, lon, _ = geodetic_from_ned(origin, 6.0, 3.0, 0.0)
        ack = reposition(gcs, lat, lon, 7.0, rel)
        assert ack.result == mav.MAV_RESULT_DENIED  # STABILIZE, no CHANGE_MODE flag
        assert gcs.statustext("is not GUIDED") is not None
        gcs.takeoff(5.0)
        ack = reposition(gcs, lat, lon, 7.0, rel)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert (
            gcs.recv(
                "LOCAL_POSITION_NED", 30, lambda m: math.dist((m.x, m.y, m.z), (6, 3, -7)) < 0.2
            )
            is not None
        )
        # COMMAND_LONG: degrees in param5/6, altitude above mean sea level (MAV_FRAME_GLOBAL)
        lat2, lon2, alt2 = geodetic_from_ned(origin, -4.0, 2.0, -6.0)
        ack = reposition(gcs, lat2, lon2, alt2, 0, as_int=False)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert (
            gcs.recv(
                "LOCAL_POSITION_NED", 30, lambda m: math.dist((m.x, m.y, m.z), (-4, 2, -6)) < 0.2
            )
            is not None
        )
        # refusals: lat/lon 0, a local frame, outside the fence; the vehicle stays put
        assert reposition(gcs, 0.0, 0.0, 7.0, rel).result == mav.MAV_RESULT_DENIED
        ack = reposition(gcs, lat, lon, 7.0, mav.MAV_FRAME_LOCAL_NED)
        assert ack.result == mav.MAV_RESULT_DENIED
        far_lat, far_lon, _ = geodetic_from_ned(origin, 5000.0, 0.0, 0.0)
        assert reposition(gcs, far_lat, far_lon, 7.0, rel).result == mav.MAV_RESULT_FAILED
        assert gcs.statustext("outside the fence") is not None
        # another mode: DENIED without the flag, with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE it
        # switches to GUIDED and goes
        assert gcs.set_mode(LOITER).result == mav.MAV_RESULT_ACCEPTED
        assert reposition(gcs, lat, lon, 7.0, rel).result == mav.MAV_RESULT_DENIED
        ack = reposition(gcs, lat, lon, 7.0, rel, flags=mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert gcs.recv("HEARTBEAT", 3, lambda m: m.custom_mode == GUIDED) is not None
        assert (
            gcs.recv(
                "LOCAL_POSITION_NED", 30, lambda m: math.dist((m.x, m.y, m.z), (6, 3, -7)) < 0.2
            )
            is not None
        )


def yaw_deg(gcs) -> float:
    return math.degrees(gcs.recv("ATTITUDE", 2).yaw)


def wait_yaw(gcs, target_deg: float, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if abs((yaw_deg(gcs) - target_deg + 180.0) % 360.0 - 180.0) < 2.0:
            return True
    return False


def test_condition_yaw_absolute_and_relative(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        ack = gcs.command(mav.MAV_CMD_CONDITION_YAW, 90, 30, 1, 0)
        assert ack.result == mav.MAV_RESULT_FAILED  # not flying
        gcs.takeoff(5.0)
        assert gcs.command(mav.MAV_CMD_CONDITION_YAW, 90, 30, 1, 0).result == 0
        assert wait_yaw(gcs, 90.0)
        assert gcs.command(mav.MAV_CMD_CONDITION_YAW, 45, 30, -1, 1).result == 0  # 45 ccw
        assert wait_yaw(gcs, 45.0)
        assert gcs.command(mav.MAV_CMD_CONDITION_YAW, 400, 30, 1, 0).result == mav.MAV_RESULT_FAILED
        assert gcs.command(mav.MAV_CMD_CONDITION_YAW, 10, 30, 1, 3).result == mav.MAV_RESULT_FAILED
        m = gcs.position()
        assert math.hypot(m.x, m.y) < 0.3 and abs(m.z + 5.0) < 0.3  # it turned in place
