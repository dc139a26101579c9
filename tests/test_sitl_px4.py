"""``plumefleet sitl --stock-px4``: our vehicle plays stock PX4 on the wire, so the ground
station's PX4 path is tested on every run without PX4 present.

Real processes and sockets (a ``python -m sitl --stock-px4`` and a pymavlink ground station),
waiting in sim time with generous wall bounds; the failsafe selection is also tested alone.
What PX4 does is read from PX4-Autopilot main (2026-03): src/modules/commander (Commander.cpp,
UserModeIntention.cpp, failsafe/), src/modules/navigator (takeoff.cpp, loiter.cpp) and
src/modules/mavlink (mavlink_parameters.cpp, streams/HEARTBEAT.hpp); see the docstrings of
sitl/autopilot/px4_*.py and sitl/px4_*.py.
"""

from __future__ import annotations

import contextlib
import math
import random
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mavclient import Gcs, SitlProcess, run_plumefleet
from test_fuzz import hostile_command, hostile_message

from gcs.link.param_codec import encodes_bytewise, param_value_as_float, param_value_for_wire
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from protocol.px4_modes import Px4Main, Px4Mode, Px4Sub, px4_mode_name
from sitl.autopilot import ParamStore
from sitl.autopilot.px4_failsafe import (
    Action,
    Failsafe,
    Selection,
    gcs_loss_action,
    offboard_loss_action,
)
from sitl.autopilot.px4_parameters import PX4_PARAMETERS, Px4Params
from sitl.px4_commands import PX4_COMMANDS

SPEEDUP = 5.0  # the GCS's heartbeat (every 0.2 wall s) is 1 Hz of sim time
SETPOINT_EVERY_WALL_S = 0.04  # 5 Hz of sim time: above PX4's 2 Hz
INT32, REAL32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32
PX4 = ["--stock-px4"]


class Px4Gcs(Gcs):
    """The test's ground station, with a setpoint stream: while ``setpoint`` is set, a
    SET_POSITION_TARGET_LOCAL_NED (position) goes out every SETPOINT_EVERY_WALL_S as it
    waits, as a PX4 ground station streams them."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.setpoint: tuple[float, float, float] | None = None
        self._next_setpoint = 0.0

    def recv(self, kind, timeout: float = 10.0, condition=None):
        end = time.monotonic() + timeout
        while True:
            if self.setpoint is not None and time.monotonic() >= self._next_setpoint:
                self.goto(*self.setpoint)
                self._next_setpoint = time.monotonic() + SETPOINT_EVERY_WALL_S
            left = end - time.monotonic()
            msg = super().recv(kind, min(left, SETPOINT_EVERY_WALL_S), condition)
            if msg is not None or left <= 0:
                return msg

    def wait(self, wall_s: float) -> None:
        """Let ``wall_s`` pass, reading (and dropping) what comes, streaming meanwhile."""
        self.recv("NOTHING", wall_s)

    def mode(self, custom_mode: int, timeout: float = 10.0):
        """The next HEARTBEAT in ``custom_mode`` (None if none within ``timeout`` wall s)."""
        return self.recv("HEARTBEAT", timeout, lambda m: m.custom_mode == custom_mode)

    def set_px4_mode(self, main: int, sub: int = 0):
        """DO_SET_MODE; returns the commander's COMMAND_ACK, the second: PX4's MAVLink receiver
        acknowledges every DO_SET_MODE ACCEPTED at once, before it."""
        first = self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                             main, sub)  # fmt: skip
        assert first.result == mav.MAV_RESULT_ACCEPTED
        return self.recv("COMMAND_ACK", 5.0, lambda m: m.command == mav.MAV_CMD_DO_SET_MODE)

    def fast_position(self) -> None:
        """LOCAL_POSITION_NED at 10 Hz of sim time (PX4's normal mode sends 1 Hz)."""
        ack = self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                           mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)  # fmt: skip
        assert ack.result == mav.MAV_RESULT_ACCEPTED

    def wait_ready(self, timeout: float = 20.0) -> None:
        """Until the heartbeat says STANDBY (PX4's pre-flight checks pass)."""
        hb = self.recv("HEARTBEAT", timeout, lambda m: m.system_status == mav.MAV_STATE_STANDBY)
        assert hb is not None, "never ready to arm"

    def take_off(self, altitude_amsl: float = math.nan) -> list[int]:
        """Arm and NAV_TAKEOFF (param7 above mean sea level, NaN: MIS_TAKEOFF_ALT), then wait
        for AUTO.LOITER at the top; returns the heartbeats' modes until then."""
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        nan = math.nan
        ack = self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, altitude_amsl)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        modes = []
        end = time.monotonic() + 20.0
        while Px4Mode.AUTO_LOITER not in modes:
            hb = self.recv("HEARTBEAT", end - time.monotonic())
            assert hb is not None, f"no AUTO.LOITER after the take-off: {self.statustexts}"
            modes.append(hb.custom_mode)
        return modes

    def read(self, name: str):
        """PARAM_VALUE or PARAM_ERROR for ``name``."""
        self.conn.mav.param_request_read_send(self.target, 1, name.encode(), -1)
        return self.recv(["PARAM_VALUE", "PARAM_ERROR"], 5.0, lambda m: m.param_id == name)

    def write(self, name: str, value: float, param_type: int):
        """PARAM_SET, encoded as a PX4 ground station encodes it (bytewise)."""
        wire = param_value_for_wire(value, param_type, bytewise=True)
        self.conn.mav.param_set_send(self.target, 1, name.encode(), wire, param_type)
        return self.recv(["PARAM_VALUE", "PARAM_ERROR"], 5.0, lambda m: m.param_id == name)


@contextlib.contextmanager
def px4_vehicle(tmp: Path) -> Iterator[tuple[SitlProcess, Px4Gcs]]:
    """A ``--stock-px4`` sitl and a :class:`Px4Gcs` on it, both closed on exit."""
    sitl = SitlProcess(tmp, speedup=SPEEDUP, extra=PX4)
    gcs = Px4Gcs(sitl.port)
    try:
        yield sitl, gcs
    finally:
        gcs.close()
        sitl.close()


def value(msg) -> float:
    """A PX4 PARAM_VALUE's value, decoded as the ground station decodes it."""
    return param_value_as_float(msg, bytewise=True)


def position(gcs: Px4Gcs):
    p = gcs.position(5.0)
    assert p is not None, "no LOCAL_POSITION_NED"
    return p


def fly_until(gcs: Px4Gcs, near: tuple[float, float, float], tol_m: float, timeout: float):
    """The first LOCAL_POSITION_NED within ``tol_m`` of ``near`` and slower than 0.3 m/s."""
    p = gcs.recv("LOCAL_POSITION_NED", timeout,
                 lambda m: math.dist((m.x, m.y, m.z), near) < tol_m
                 and math.hypot(m.vx, m.vy, m.vz) < 0.3)  # fmt: skip
    assert p is not None, f"never stopped within {tol_m} m of {near}: {position(gcs)}"
    return p


# -- on the wire ------------------------------------------------------------------------------


def test_boot_heartbeat_arming_wait_and_mode_numbers(tmp_path):
    """PX4 in the heartbeat, AUTO.LOITER on the ground (no RC); arming refused as PX4 refuses
    it until the position estimate is ready, then accepted; DO_SET_MODE param2 = 4 is AUTO
    (ArduCopter's GUIDED number means nothing to PX4); auto-disarm without a take-off."""
    with px4_vehicle(tmp_path) as (_sitl, gcs):
        hb = gcs.connect()
        assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4)
        assert hb.custom_mode == Px4Mode.AUTO_LOITER, px4_mode_name(hb.custom_mode)
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & mav.MAV_MODE_FLAG_AUTO_ENABLED
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED

        early = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert early.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert gcs.statustext("Arming denied: Resolve system health failures first\t")
        assert "Preflight Fail: heading estimate not stable" in gcs.statustexts
        gcs.wait_ready()
        # its own EKF origin where it boots, sent when asked; no gas sensor
        ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        assert ack.result == mav.MAV_RESULT_ACCEPTED and gcs.recv("GPS_GLOBAL_ORIGIN", 5.0)
        assert math.hypot(position(gcs).x, position(gcs).y) < 0.01
        no_gas = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                             mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, 200_000)  # fmt: skip
        assert no_gas.result != mav.MAV_RESULT_ACCEPTED

        # ArduCopter's GUIDED: PX4 reads main mode 4 (AUTO), sub mode 0: Mission, which a
        # disarmed PX4 takes (any mode while disarmed) but cannot arm in here
        assert gcs.set_px4_mode(4).result == mav.MAV_RESULT_ACCEPTED
        assert gcs.mode(Px4Mode.AUTO_MISSION) is not None
        refused = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert refused.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        unsupported = gcs.set_px4_mode(9)  # SIMPLE: no such mode
        assert unsupported.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert gcs.statustext("Unsupported main mode")

        # disarmed, PX4 takes OFFBOARD without setpoints too, and then refuses to arm
        assert gcs.set_px4_mode(Px4Main.OFFBOARD).result == mav.MAV_RESULT_ACCEPTED
        assert gcs.mode(Px4Mode.OFFBOARD) is not None
        refused = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert refused.result == mav.MAV_RESULT_TEMPORARILY_REJECTED

        assert gcs.set_px4_mode(Px4Main.AUTO, Px4Sub.LOITER).result == mav.MAV_RESULT_ACCEPTED
        assert gcs.write("COM_DISARM_PRFLT", 2.0, REAL32).get_type() == "PARAM_VALUE"
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        armed = gcs.recv("HEARTBEAT", 5.0, lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert armed is not None and armed.system_status == mav.MAV_STATE_ACTIVE
        assert gcs.statustext("Armed by external command")
        # not taken off within COM_SPOOLUP_TIME + COM_DISARM_PRFLT (1 + 2 s): disarmed
        assert gcs.statustext("Disarmed by auto preflight disarming", 10.0)


def test_takeoff_offboard_flight_offboard_loss_and_land(tmp_path):
    """NAV_TAKEOFF to an AMSL altitude ends in AUTO.LOITER at it; OFFBOARD is refused without
    a setpoint stream and accepted with one; a flight to a point; the setpoints stop: after
    COM_OF_LOSS_T the offboard-loss failsafe (COM_OBL_RC_ACT 0, Position mode, which without
    sticks is NAV_RCL_ACT's Return), back to OFFBOARD when they come again; NAV_LAND lands
    and disarms."""
    with px4_vehicle(tmp_path) as (_sitl, gcs):
        gcs.connect()
        gcs.fast_position()
        gcs.wait_ready()
        home = gcs.recv("HOME_POSITION", 10.0)
        assert home is not None
        modes = gcs.take_off(home.altitude / 1000.0 + 6.0)
        assert Px4Mode.AUTO_TAKEOFF in modes, [px4_mode_name(m) for m in modes]
        top = position(gcs)
        assert top.z == pytest.approx(-6.0, abs=0.6), top
        assert math.hypot(top.x, top.y) < 0.3, top
        gcs.wait(0.5)
        assert position(gcs).z == pytest.approx(-6.0, abs=0.6)

        refused = gcs.set_px4_mode(Px4Main.OFFBOARD)
        assert refused.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert gcs.statustext("Switching to Offboard is currently not available")

        gcs.setpoint = (0.0, 0.0, -6.0)
        gcs.wait(0.3)  # the stream runs for 1.5 sim s
        assert gcs.set_px4_mode(Px4Main.OFFBOARD).result == mav.MAV_RESULT_ACCEPTED
        hb = gcs.mode(Px4Mode.OFFBOARD, 5.0)
        assert hb is not None and not hb.base_mode & mav.MAV_MODE_FLAG_AUTO_ENABLED
        gcs.setpoint = (5.0, 0.0, -6.0)
        fly_until(gcs, (5.0, 0.0, -6.0), 0.3, 20.0)

        gcs.setpoint = None  # the stream stops
        assert gcs.mode(Px4Mode.AUTO_RTL, 5.0) is not None, gcs.statustexts
        assert gcs.statustext("Failsafe activated")
        gcs.setpoint = (5.0, 0.0, -6.0)
        assert gcs.mode(Px4Mode.OFFBOARD, 5.0) is not None
        fly_until(gcs, (5.0, 0.0, -6.0), 0.5, 20.0)

        assert gcs.command(mav.MAV_CMD_NAV_LAND).result == mav.MAV_RESULT_ACCEPTED
        gcs.setpoint = None
        assert gcs.mode(Px4Mode.AUTO_LAND, 5.0) is not None
        assert gcs.statustext("Disarmed by landing", 30.0), gcs.statustexts
        state = gcs.recv("EXTENDED_SYS_STATE", 5.0)
        assert state.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        down = gcs.recv("HEARTBEAT", 5.0)
        assert not down.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert math.hypot(position(gcs).x - 5.0, position(gcs).y) < 0.5


def test_gcs_heartbeats_lost_hold_until_commanded(tmp_path):
    """NAV_DLL_ACT 1: no GCS heartbeat for COM_DL_LOSS_T (plus PX4's 2.5 s heartbeat timeout)
    and the vehicle holds where it is (AUTO.LOITER) though setpoints still stream; when the
    heartbeats come back it stays in Hold until the GCS asks for OFFBOARD again."""
    with px4_vehicle(tmp_path) as (_sitl, gcs):
        gcs.connect()
        gcs.fast_position()
        assert value(gcs.write("NAV_DLL_ACT", 1, INT32)) == 1
        assert value(gcs.write("COM_DL_LOSS_T", 5, INT32)) == 5
        gcs.wait_ready()
        gcs.take_off()
        gcs.setpoint = (0.0, 0.0, -3.0)
        gcs.wait(0.3)
        assert gcs.set_px4_mode(Px4Main.OFFBOARD).result == mav.MAV_RESULT_ACCEPTED
        fly_until(gcs, (0.0, 0.0, -3.0), 0.3, 20.0)

        gcs.silent = True  # no more heartbeats; the setpoints go on
        hold = gcs.mode(Px4Mode.AUTO_LOITER, 15.0)
        assert hold is not None and hold.system_status == mav.MAV_STATE_CRITICAL
        # PX4 sends no STATUSTEXT while it hears no GCS: "Failsafe activated" never came
        assert not any("Failsafe" in text for text in gcs.statustexts), gcs.statustexts
        held = position(gcs)
        gcs.setpoint = (5.0, 0.0, -3.0)  # a target elsewhere: not followed in Hold
        end = time.monotonic() + 1.0  # 5 sim s
        while time.monotonic() < end:
            p = position(gcs)
            assert math.dist((p.x, p.y, p.z), (held.x, held.y, held.z)) < 1.0, (p, held)

        gcs.silent = False
        assert gcs.statustext("GCS connection regained", 5.0)
        stays = gcs.recv("HEARTBEAT", 2.0, lambda m: m.custom_mode != Px4Mode.AUTO_LOITER)
        assert stays is None, px4_mode_name(stays.custom_mode)
        assert gcs.set_px4_mode(Px4Main.OFFBOARD).result == mav.MAV_RESULT_ACCEPTED
        fly_until(gcs, (5.0, 0.0, -3.0), 0.5, 20.0)


def test_px4_parameters_types_encoding_and_names(tmp_path):
    """PX4's names, types and defaults, PARAM_VALUE bytewise (AUTOPILOT_VERSION says so),
    PARAM_SET round trips, PX4's PARAM_ERRORs; ArduCopter's names are unknown."""
    with px4_vehicle(tmp_path) as (_sitl, gcs):
        gcs.connect()
        gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        version = gcs.recv("AUTOPILOT_VERSION", 5.0)
        assert encodes_bytewise(version.capabilities, mav.MAV_AUTOPILOT_PX4)
        assert version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert not version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

        defaults = {"NAV_DLL_ACT": (INT32, 0), "COM_DL_LOSS_T": (INT32, 10),
                    "COM_OBL_RC_ACT": (INT32, 0), "COM_OF_LOSS_T": (REAL32, 1.0),
                    "MPC_XY_VEL_MAX": (REAL32, 12.0), "MIS_TAKEOFF_ALT": (REAL32, 2.5),
                    "COM_DISARM_LAND": (REAL32, 2.0), "COM_DISARM_PRFLT": (REAL32, 10.0),
                    "MAV_SYS_ID": (INT32, 1)}  # fmt: skip
        for name, (param_type, default) in defaults.items():
            msg = gcs.read(name)
            assert msg.get_type() == "PARAM_VALUE", name
            assert (msg.param_type, value(msg)) == (param_type, pytest.approx(default)), name

        wire = gcs.read("COM_DL_LOSS_T").param_value
        assert wire != 10.0 and wire == pytest.approx(1.4e-44, rel=0.1)  # 10's bytes, a denormal
        assert value(gcs.write("NAV_DLL_ACT", 3, INT32)) == 3
        assert value(gcs.read("NAV_DLL_ACT")) == 3
        assert value(gcs.write("MPC_XY_VEL_MAX", 7.5, REAL32)) == pytest.approx(7.5)
        assert value(gcs.write("COM_OF_LOSS_T", 0.5, REAL32)) == pytest.approx(0.5)

        wrong_type = gcs.write("NAV_DLL_ACT", 2, REAL32)
        assert wrong_type.get_type() == "PARAM_ERROR" and wrong_type.error == 7  # TYPE_MISMATCH
        assert value(gcs.read("NAV_DLL_ACT")) == 3
        for arducopter in ("FS_GCS_ENABLE", "WPNAV_SPEED", "SYSID_MYGCS"):
            unknown = gcs.read(arducopter)
            assert unknown.get_type() == "PARAM_ERROR", arducopter
            assert unknown.error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST
        assert gcs.write("FS_GCS_ENABLE", 1, INT32).error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST

        gcs.conn.mav.param_request_list_send(gcs.target, 1)
        listed: dict[int, str] = {}
        count = 1
        while len(listed) < count:
            msg = gcs.recv("PARAM_VALUE", 5.0)
            assert msg is not None, f"{len(listed)} of {count} parameters"
            listed[msg.param_index], count = msg.param_id, msg.param_count
        names = [listed[i] for i in range(count)]
        assert names == sorted(names)  # PX4's order
        assert {"NAV_DLL_ACT", "MPC_XY_VEL_MAX", "PSC_KP", "SIM_RATE_HZ"} <= set(names)
        assert not {"FS_GCS_ENABLE", "WPNAV_SPEED", "ANGLE_MAX", "RTL_ALT"} & set(names)


def test_hostile_messages_leave_it_flying(tmp_path):
    """PX4's own handlers take hostile values as the ArduCopter ones do (tests/test_fuzz.py):
    every PX4 command but LAND and RTL with NaN, infinite and huge parameters, PARAM_SET of
    every PX4 name with hostile values and types, reads of absurd indices, SET_MODE with
    absurd numbers, hostile setpoints. The vehicle flies on, no handler fails (a traceback in
    its log fails the test, tests/conftest.py) and it answers the ground station after."""
    rng = random.Random(22)
    with px4_vehicle(tmp_path) as (sitl, gcs):
        gcs.connect()
        gcs.wait_ready()
        gcs.take_off()
        codec = new_codec(255, 190)
        frames = []
        for cmd in set(PX4_COMMANDS) - {mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH}:
            frames += [hostile_command(cmd, rng, 1, i % 2 == 1) for i in range(10)]
        for name in Px4Params(ParamStore(None, extra=PX4_PARAMETERS)).names():
            value = rng.choice((math.nan, math.inf, -math.inf, 1e30, -1e30))
            frames.append(mav.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                        rng.randrange(11)))  # fmt: skip
        frames += [mav.MAVLink_param_request_read_message(1, 1, b"", i) for i in (999, 2**15 - 1)]
        frames += [mav.MAVLink_set_mode_message(1, 1, m) for m in (255, 2**31, 2**32 - 1)]
        for i in range(40):
            kind = (mav.MAVLink_set_position_target_local_ned_message,
                    mav.MAVLink_set_position_target_global_int_message)[i % 2]  # fmt: skip
            frames.append(hostile_message(kind, rng, 1))
        for msg in frames:
            gcs.conn.write(msg.pack(codec))
            time.sleep(0.002)
        gcs.wait(0.5)  # the answers to all that
        hb = gcs.recv("HEARTBEAT", 5.0)
        assert hb is not None and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert gcs.read("NAV_DLL_ACT").get_type() == "PARAM_VALUE"
        sitl.close()
        assert "handler_errors" not in sitl.log.read_text()


def test_stock_px4_and_stock_arducopter_exclude_each_other():
    done = run_plumefleet("sitl", "--sysid", "1", "--stock-px4", "--stock-arducopter")
    assert done.returncode == 2
    assert "not allowed with argument" in done.stderr and "Traceback" not in done.stderr


# -- the failsafe selection alone ------------------------------------------------------------


def test_link_and_offboard_loss_actions_read_as_px4_reads_them():
    assert [gcs_loss_action(v) for v in range(7)] == [
        Action.NONE, Action.HOLD, Action.RTL, Action.LAND, Action.NONE, Action.TERMINATE,
        Action.DISARM]  # fmt: skip
    # COM_OBL_RC_ACT 0-2 need sticks: NAV_RCL_ACT's action instead (default 2, Return)
    assert [offboard_loss_action(v, 2) for v in range(8)] == [
        Action.RTL, Action.RTL, Action.RTL, Action.RTL, Action.LAND, Action.HOLD,
        Action.TERMINATE, Action.DISARM]  # fmt: skip
    assert offboard_loss_action(0, 3) is Action.LAND


def test_failsafe_return_waits_in_hold_and_stays_until_a_mode_change():
    """NAV_DLL_ACT 2: Hold for COM_FAIL_ACT_T, then Return; the action outlives the link's
    return until the user changes mode; a Hold action is taken at once."""
    fs, loiter = Failsafe(), int(Px4Mode.OFFBOARD)  # the user's mode
    first = fs.update(0.0, loiter, Action.RTL, Action.NONE, 5.0)
    assert first == Selection(Action.HOLD, ("Failsafe activated: entering Hold for 5 seconds\t",))
    assert fs.update(4.9, loiter, Action.RTL, Action.NONE, 5.0).action is Action.HOLD
    later = fs.update(5.1, loiter, Action.RTL, Action.NONE, 5.0)
    assert later.action is Action.RTL and later.texts == ("Failsafe activated\t",)
    assert fs.update(6.0, loiter, Action.NONE, Action.NONE, 5.0).action is Action.RTL  # kept
    fs.mode_change_requested()
    assert fs.update(6.1, loiter, Action.NONE, Action.NONE, 5.0).action is Action.NONE

    hold = Failsafe()
    assert hold.update(0.0, loiter, Action.HOLD, Action.NONE, 5.0).action is Action.HOLD
    # already landing: a Return is no failsafe
    landing = Failsafe()
    assert landing.update(0.0, int(Px4Mode.AUTO_LAND), Action.NONE, Action.RTL, 5.0).action \
        is Action.WARN  # fmt: skip
