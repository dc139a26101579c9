"""The autopilot dialects (gcs/link/autopilot_dialect.py, protocol/px4_modes.py): PX4's
custom_mode packing checked against pymavlink's own table of PX4 modes (mavutil.px4_map,
an independent source), each dialect's mode that follows targets, landing modes, take-off
altitude, and the VehicleLink's PX4 setpoint stream on a clock of our own."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from gcs.flight.failsafe_setup import PX4_ACTIONS
from gcs.link.autopilot_dialect import ARDUCOPTER, PX4, SETPOINT_PERIOD_S, dialect_for
from gcs.link.vehicle_link import VehicleLink
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from protocol.modes import CopterMode
from protocol.px4_modes import Px4Mode, px4_custom_mode, px4_mode_name, split_px4_mode
from protocol.scenario import GCS_FAILSAFE_ACTIONS


@pytest.mark.parametrize(("name", "ours"), [
    ("OFFBOARD", Px4Mode.OFFBOARD), ("LOITER", Px4Mode.AUTO_LOITER),
    ("TAKEOFF", Px4Mode.AUTO_TAKEOFF), ("LAND", Px4Mode.AUTO_LAND), ("RTL", Px4Mode.AUTO_RTL),
    ("MISSION", Px4Mode.AUTO_MISSION), ("POSCTL", Px4Mode.POSCTL), ("MANUAL", Px4Mode.MANUAL),
])  # fmt: skip
def test_px4_modes_pack_as_pymavlink_reads_them(name, ours):
    base_mode, main, sub = mavutil.px4_map[name]
    assert px4_custom_mode(main, sub) == ours
    assert split_px4_mode(ours) == (main, sub)
    assert mavutil.interpret_px4_mode(base_mode, int(ours)) == name


def test_px4_mode_names_and_the_issue_s_auto_mission_number():
    assert px4_mode_name(0x04040000) == "AUTO.MISSION"  # what PX4 took ArduCopter's GUIDED as
    assert px4_mode_name(Px4Mode.OFFBOARD) == "OFFBOARD"
    assert px4_mode_name(12345) == "12345"


def test_each_autopilot_is_known_by_its_heartbeat_and_flown_in_its_own_modes():
    assert dialect_for(mav.MAV_AUTOPILOT_PX4) is PX4
    assert dialect_for(mav.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUCOPTER
    assert dialect_for(None) is ARDUCOPTER  # before a heartbeat: ours
    assert ARDUCOPTER.follows_targets(CopterMode.GUIDED)
    assert not ARDUCOPTER.follows_targets(CopterMode.BRAKE)
    assert PX4.follows_targets(Px4Mode.OFFBOARD)
    assert not PX4.follows_targets(Px4Mode.AUTO_LOITER)
    assert not PX4.follows_targets(CopterMode.GUIDED)  # 4: no PX4 main mode here
    assert PX4.lands_on_its_own(Px4Mode.AUTO_LAND) and PX4.lands_on_its_own(Px4Mode.AUTO_RTL)
    assert not PX4.lands_on_its_own(CopterMode.LAND)
    flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert PX4.guided_command() == (flag, 6, 0)
    assert ARDUCOPTER.guided_command() == (flag, 4)
    assert ARDUCOPTER.mode_name(17) == "BRAKE" and PX4.mode_name(Px4Mode.AUTO_LOITER) == (
        "AUTO.LOITER")  # fmt: skip


def test_every_scenario_failsafe_action_has_a_px4_counterpart():
    assert set(PX4_ACTIONS) == set(GCS_FAILSAFE_ACTIONS) - {"keep"}
    assert PX4_ACTIONS["brake"] == (1, 5)  # NAV_DLL_ACT Hold, COM_OBL_RC_ACT Hold


class _Clock:
    """Sim time advanced by hand; sleeps advance it."""

    speedup = 1.0

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def wall(self) -> float:
        return self.t

    async def sleep(self, s: float) -> float:
        self.t += s
        await asyncio.sleep(0)
        return 0.0


class _Wire:
    """A transport that keeps what was sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.codec = new_codec(1, 1)

    def send(self, data: bytes, addr=None) -> None:
        self.sent.append(data)

    def messages(self) -> list:
        return [m for data in self.sent for m in self.codec.parse_buffer(data) or []]


def _px4_link(clock: _Clock) -> tuple[VehicleLink, _Wire]:
    wire = _Wire()
    v = VehicleLink(1, wire, ("127.0.0.1", 1), new_codec(255, 190), clock, (47.0, 8.0, 500.0))
    heartbeat = mav.MAVLink_heartbeat_message(2, mav.MAV_AUTOPILOT_PX4, 1 | 128,
                                              int(Px4Mode.AUTO_LOITER), 4, 3)  # fmt: skip
    v.handle(new_codec(1, 1).parse_buffer(heartbeat.pack(new_codec(1, 1)))[0])
    return v, wire


def test_px4_takes_off_to_an_altitude_above_sea_level_and_its_setpoint_keeps_streaming():
    clock = _Clock()
    v, wire = _px4_link(clock)
    assert v.dialect is PX4 and v.state.armed
    assert math.isnan(v._takeoff_altitude(20.0))  # no origin yet: PX4's MIS_TAKEOFF_ALT
    v.state = dataclasses.replace(v.state, origin_geodetic=(47.0, 8.0, 500.0),
                                  position_local=(0.0, 0.0, -1.5))  # fmt: skip
    assert v._takeoff_altitude(20.0) == pytest.approx(521.5)  # 1.5 m up, 20 more
    v.goto((3.0, 4.0, -20.0), 0.0)
    for _ in range(10):  # 1 s of sim time, nothing new from the mission
        clock.t += SETPOINT_PERIOD_S / 2
        v.keep_setpoint()
    targets = [m for m in wire.messages() if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert 5 <= len(targets) <= 6  # the first and one each SETPOINT_PERIOD_S
    assert {(m.x, m.y, m.z) for m in targets} == {(3.0, 4.0, -20.0)}


def test_arducopter_holds_its_last_target_without_a_stream():
    clock = _Clock()
    v, wire = _px4_link(clock)
    v.state = dataclasses.replace(v.state, autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert v._takeoff_altitude(20.0) == 20.0  # metres above home
    v.goto((3.0, 4.0, -20.0), 0.0)
    clock.t += 5.0
    v.keep_setpoint()
    assert len(wire.sent) == 1
