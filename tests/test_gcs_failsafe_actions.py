"""The sitl's GCS failsafe as ArduCopter has it (FS_GCS_ENABLE 0-7, FS_OPTIONS) and its BRAKE
mode (ArduCopter/events.cpp, mode_brake.cpp; see sitl/autopilot/failsafe.py).

In flight: real processes and real MAVLink bytes on 127.0.0.1 (tests/mavclient.py), judged in
sim time (LOCAL_POSITION_NED's time_boot_ms). The choice of action for each value and option,
and the braking path's shape: the autopilot in-process, on its own sim clock."""

import math
import time

import pytest
from mavclient import sitl_and_gcs

from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode
from sitl.autopilot import Autopilot, ParamStore
from sitl.autopilot.modes import BRAKE_JERK_MSSS, BrakingPath
from sitl.control import Setpoint
from sitl.simulation import Simulation

GUIDED, RTL, LAND, BRAKE = 4, 6, 9, 17
INT8 = mav.MAV_PARAM_TYPE_INT8
ARM_FORCE_MAGIC = 21196
TIMEOUT_S = 5.0  # FS_GCS_TIMEOUT in the flight tests: 1 wall s at speedup 5


# -- in flight, real processes -------------------------------------------------------------
def set_int8(gcs, name: str, value: float):
    gcs.conn.mav.param_set_send(gcs.target, 1, name.encode(), value, INT8)
    return gcs.recv("PARAM_VALUE", 5, lambda m: m.param_id == name)


def mode_is(mode: int):
    return lambda m: (
        m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == mode
    )


def fly_guided_at_speed(gcs, fs_gcs_enable: int):
    """Take off to 10 m, set the failsafe (read back as INT8) and FS_GCS_TIMEOUT, stream
    LOCAL_POSITION_NED at 50 Hz, and fly north at WPNAV_SPEED (5 m/s) until at that speed."""
    answer = set_int8(gcs, "FS_GCS_ENABLE", fs_gcs_enable)
    assert (answer.param_value, answer.param_type) == (float(fs_gcs_enable), INT8)
    assert gcs.set_param("FS_GCS_TIMEOUT", TIMEOUT_S).param_value == TIMEOUT_S
    interval_us = 20_000
    ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                      interval_us)  # fmt: skip
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert gcs.takeoff(10.0) is not None
    gcs.goto(250.0, 0.0, -10.0)
    cruising = gcs.recv("LOCAL_POSITION_NED", 30, lambda m: m.vx > 4.9)
    assert cruising is not None


def silent_until(gcs, condition, timeout_wall_s: float, keep_targeting: bool = True):
    """Stop the GCS heartbeats and watch (sending a GUIDED target every 0.1 wall s, which the
    vehicle must not take once out of GUIDED) until ``condition(msg)``; returns (that message,
    the last LOCAL_POSITION_NED before it)."""
    gcs.silent = True
    last_position = None
    kinds = ["LOCAL_POSITION_NED", "HEARTBEAT", "STATUSTEXT"]
    end = time.monotonic() + timeout_wall_s
    next_target = 0.0
    while time.monotonic() < end:
        if keep_targeting and time.monotonic() >= next_target:
            gcs.goto(250.0, 0.0, -10.0)
            next_target = time.monotonic() + 0.1
        msg = gcs.recv(kinds, 0.05)
        if msg is None:
            continue
        if condition(msg):
            return msg, last_position
        if msg.get_type() == "LOCAL_POSITION_NED":
            last_position = msg
    raise AssertionError(f"not seen in {timeout_wall_s} s; texts {gcs.statustexts[-6:]}")


def positions_for(gcs, sim_s: float, start_ms: int) -> list:
    """LOCAL_POSITION_NED samples from ``start_ms`` on, for ``sim_s`` of sim time."""
    samples = []
    while not samples or samples[-1].time_boot_ms - start_ms < sim_s * 1000.0:
        msg = gcs.recv("LOCAL_POSITION_NED", 5)
        assert msg is not None
        if msg.time_boot_ms >= start_ms:
            samples.append(msg)
    return samples


def test_gcs_loss_in_guided_brakes_holds_then_guided_flies_again_when_it_returns(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        fly_guided_at_speed(gcs, 7)
        _, at_failsafe = silent_until(
            gcs, lambda m: m.get_type() == "STATUSTEXT" and "GCS failsafe: BRAKE" in m.text, 10
        )
        assert at_failsafe is not None and at_failsafe.vx > 4.9
        hb, _ = silent_until(gcs, mode_is(BRAKE), 5)
        assert hb.system_status == mav.MAV_STATE_CRITICAL
        # stops: the braking path from 5 m/s is 5.0 m long and 2.0 s (ArduCopter's jerk and
        # deceleration, the latter capped by the 30 degree tilt limit)
        samples = positions_for(gcs, 14.0, at_failsafe.time_boot_ms)
        start = (at_failsafe.x, at_failsafe.y)
        run = [math.dist(start, (m.x, m.y)) for m in samples]
        assert max(run) < 6.0, max(run)
        assert max(abs(m.z + 10.0) for m in samples) < 0.15  # no climb, no descent
        stopped = next(m for m in samples if m.time_boot_ms - at_failsafe.time_boot_ms >= 3500)
        assert math.hypot(stopped.vx, stopped.vy) < 0.1
        # holds: under 0.2 m of drift over the next 10 sim s, deaf to the GUIDED targets
        held = [m for m in samples if m.time_boot_ms - stopped.time_boot_ms >= 0.0]
        assert held[-1].time_boot_ms - stopped.time_boot_ms >= 10_000
        drift = max(math.dist((stopped.x, stopped.y, stopped.z), (m.x, m.y, m.z)) for m in held)
        assert drift < 0.2, drift
        assert gcs.statustext("Target ignored: mode BRAKE is not GUIDED") is not None
        # heartbeats back: the failsafe clears, the vehicle stays in BRAKE ...
        gcs.silent = False
        assert gcs.statustext("GCS failsafe cleared", 10) is not None
        hb = gcs.recv("HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1)
        assert hb.custom_mode == BRAKE and hb.system_status == mav.MAV_STATE_ACTIVE
        here = gcs.position()
        assert math.dist((stopped.x, stopped.y), (here.x, here.y)) < 0.2
        # ... until the GCS puts it back in GUIDED, where it flies targets again
        assert gcs.set_mode(GUIDED).result == mav.MAV_RESULT_ACCEPTED
        gcs.goto(here.x - 8.0, here.y + 3.0, -12.0)
        reached = gcs.recv(
            "LOCAL_POSITION_NED", 30,
            lambda m: math.dist((m.x, m.y, m.z), (here.x - 8.0, here.y + 3.0, -12.0)) < 0.3,
        )  # fmt: skip
        assert reached is not None


def test_gcs_loss_with_1_returns_to_launch_and_with_5_lands_and_disarms(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        gcs.connect()
        fly_guided_at_speed(gcs, 1)
        silent_until(gcs, mode_is(RTL), 15)
        assert gcs.statustext("GCS failsafe: RTL") is not None
        gcs.silent = False
        assert gcs.statustext("GCS failsafe cleared", 10) is not None
        hb = gcs.recv("HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1)
        assert hb.custom_mode == RTL  # ArduCopter stays in the failsafe's mode
        assert gcs.set_mode(GUIDED).result == mav.MAV_RESULT_ACCEPTED
        answer = set_int8(gcs, "FS_GCS_ENABLE", 5)
        assert (answer.param_value, answer.param_type) == (5.0, INT8)
        silent_until(gcs, mode_is(LAND), 15, keep_targeting=False)
        disarmed, _ = silent_until(
            gcs,
            lambda m: mode_is(LAND)(m) and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
            60,
            keep_targeting=False,
        )
        assert disarmed.system_status == mav.MAV_STATE_CRITICAL  # still no GCS
        assert gcs.statustext("Land complete, disarming") is not None


def test_stock_vehicle_has_no_gcs_failsafe_until_set_and_7_lands_without_a_position(tmp_path):
    """--stock-arducopter: FS_GCS_ENABLE defaults to ArduCopter's 0; set to 7 it brakes, or
    lands where BRAKE is impossible: here before the position estimate (25 sim s), force-armed."""
    with sitl_and_gcs(tmp_path, speedup=2.0, extra=["--stock-arducopter"]) as (_sitl, gcs):
        gcs.connect()
        default = gcs.param("FS_GCS_ENABLE")
        assert (default.param_value, default.param_type) == (0.0, INT8)
        assert set_int8(gcs, "FS_GCS_ENABLE", 7).param_value == 7.0
        assert gcs.set_param("FS_GCS_TIMEOUT", 2.0).param_value == 2.0
        assert gcs.set_mode(GUIDED).result == mav.MAV_RESULT_ACCEPTED
        ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, ARM_FORCE_MAGIC)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        ack = gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        gcs.recv("HEARTBEAT", 1.5)  # climbing
        silent_until(gcs, mode_is(LAND), 10, keep_targeting=False)
        for text in ("Mode change to BRAKE refused: requires position", "Trying Land Mode",
                     "GCS failsafe: LAND"):  # fmt: skip
            assert gcs.statustext(text) is not None, gcs.statustexts


# -- the choice of action, in-process ------------------------------------------------------
class Flight:
    """An :class:`Autopilot` on its own sim clock, heard from a GCS until :meth:`go_silent`."""

    def __init__(self, position_ready_s: float = 3.0, **params: float) -> None:
        self.texts: list[str] = []
        store = ParamStore(None)
        for name, value in {"FS_GCS_TIMEOUT": 2.0, **params}.items():
            store.set(name, value)
        self.ap = Autopilot(Simulation(), store, lambda _sev, text: self.texts.append(text),
                            position_ready_s)  # fmt: skip

    def fly(self, seconds: float, heard: bool = True) -> None:
        for _ in range(round(seconds / 0.1)):
            if heard:
                self.ap.gcs_heartbeat()
            self.ap.advance(100)  # 0.1 sim s at 1 kHz

    def take_off(self, force: bool = False) -> None:
        self.fly(3.5)
        self.ap.set_mode(CopterMode.GUIDED)
        self.ap.arm(force)
        self.ap.takeoff(6.0)
        self.fly(6.0)

    def go_silent(self, seconds: float = 3.0) -> None:
        self.fly(seconds, heard=False)

    @property
    def mode(self) -> CopterMode:
        return self.ap.mode.number


@pytest.mark.parametrize(
    ("value", "mode", "texts"),
    [
        (1, CopterMode.RTL, ["GCS failsafe: RTL"]),
        (2, CopterMode.RTL, ["Arm: FS_GCS_ENABLE=2 removed, see FS_OPTIONS", "GCS failsafe: RTL"]),
        (3, CopterMode.RTL, ["SmartRTL Unavailable, Trying RTL Mode", "GCS failsafe: RTL"]),
        (4, CopterMode.LAND, ["SmartRTL Unavailable, Using Land Mode", "GCS failsafe: LAND"]),
        (5, CopterMode.LAND, ["GCS failsafe: LAND"]),
        (6, CopterMode.RTL, ["Trying RTL Mode", "GCS failsafe: RTL"]),
        (7, CopterMode.BRAKE, ["GCS failsafe: BRAKE"]),
    ],
)
def test_each_fs_gcs_enable_value_takes_arducopters_action_or_its_fallback(value, mode, texts):
    flight = Flight(FS_GCS_ENABLE=value)
    flight.take_off()
    flight.go_silent()
    assert flight.mode == mode
    assert all(t in flight.texts for t in texts), flight.texts
    assert flight.ap.failsafe == {"gcs"}


def test_0_is_no_gcs_failsafe_at_all():
    flight = Flight(FS_GCS_ENABLE=0)
    flight.take_off()
    flight.go_silent(10.0)
    assert flight.mode == CopterMode.GUIDED and not flight.ap.failsafe
    assert not [t for t in flight.texts if "GCS failsafe" in t]


def test_brake_is_impossible_without_a_position_estimate_so_7_lands():
    flight = Flight(position_ready_s=100.0, FS_GCS_ENABLE=7)
    flight.take_off(force=True)
    flight.go_silent()
    assert flight.mode == CopterMode.LAND
    assert flight.texts[-4:] == ["Mode change to BRAKE refused: requires position",
                                 "Trying Land Mode", "GCS failsafe: LAND", "Mode LAND"]  # fmt: skip


def test_fs_options_16_lets_pilot_modes_fly_on_and_0_does_not():
    """LOITER and BRAKE are pilot modes (is_autopilot false): FS_OPTIONS' default bit 16 keeps
    the GCS failsafe to announcing itself there; without it they are braked too."""
    flight = Flight(FS_GCS_ENABLE=7)
    flight.take_off()
    flight.ap.set_mode(CopterMode.LOITER)
    flight.go_silent()
    assert flight.mode == CopterMode.LOITER and flight.ap.failsafe == {"gcs"}
    assert "GCS failsafe: continuing pilot control" in flight.texts
    strict = Flight(FS_GCS_ENABLE=7, FS_OPTIONS=0)
    strict.take_off()
    strict.ap.set_mode(CopterMode.LOITER)
    strict.go_silent()
    assert strict.mode == CopterMode.BRAKE


def test_a_landing_is_braked_unless_fs_options_8_says_continue_landing():
    """ArduCopter: LAND is an autopilot mode, so action 7 brakes a landing; bit 8 lands on."""
    braked = Flight(FS_GCS_ENABLE=7)
    braked.take_off()
    braked.ap.land()
    braked.go_silent()
    assert braked.mode == CopterMode.BRAKE
    landing = Flight(FS_GCS_ENABLE=7, FS_OPTIONS=8 | 16)
    landing.take_off()
    landing.ap.land()
    landing.go_silent()
    assert landing.mode == CopterMode.LAND
    assert "GCS failsafe: continuing landing" in landing.texts


def test_on_the_ground_it_disarms_and_disarmed_it_only_reports_and_refuses_arming():
    armed = Flight(FS_GCS_ENABLE=7)
    armed.fly(3.5)
    armed.ap.set_mode(CopterMode.GUIDED)
    armed.ap.arm()
    armed.go_silent()
    assert not armed.ap.armed and "GCS failsafe: disarming" in armed.texts
    idle = Flight(FS_GCS_ENABLE=7)
    idle.fly(3.5)
    idle.go_silent()
    assert idle.ap.failsafe == {"gcs"} and "GCS failsafe" in idle.texts
    assert str(idle.ap.arming_failure()) == "Arm: GCS failsafe on"
    idle.fly(0.1)  # the GCS heard again
    assert "GCS failsafe cleared" in idle.texts and idle.ap.arming_failure() is None


def test_brake_is_deaf_to_guided_targets_and_refuses_arming():
    flight = Flight()
    flight.take_off()
    flight.ap.set_mode(CopterMode.BRAKE)
    with pytest.raises(Exception, match="not GUIDED"):
        flight.ap.set_guided_target(Setpoint.hold((10.0, 0.0, -6.0)))
    landed = Flight()
    landed.fly(3.5)
    landed.ap.set_mode(CopterMode.BRAKE)  # enterable on the ground (MAVSDK's hold())
    assert str(landed.ap.arming_failure()) == "Arm: Mode not armable"


@pytest.mark.parametrize(("speed", "decel"), [(5.0, 4.53), (1.0, 4.53), (12.0, 7.5), (0.0, 4.5)])
def test_the_braking_path_ends_at_rest_where_its_distance_says(speed, decel):
    path = BrakingPath((3.0, -2.0), (speed * 0.6, -speed * 0.8), decel, BRAKE_JERK_MSSS)
    (n, e), (vn, ve), (an, ae) = path.at(path.duration_s)
    assert math.hypot(vn, ve) == pytest.approx(0.0, abs=1e-9)
    assert math.hypot(an, ae) == pytest.approx(0.0, abs=1e-9)
    # a symmetric S-curve: the mean speed is half the initial speed
    assert math.dist((3.0, -2.0), (n, e)) == pytest.approx(speed * path.duration_s / 2.0)
    samples = [path.at(path.duration_s * k / 50) for k in range(51)]
    assert all(math.hypot(*a) <= decel + 1e-9 for _, _, a in samples)
    assert path.at(path.duration_s + 5.0)[0] == (n, e)
