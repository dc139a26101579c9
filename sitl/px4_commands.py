"""MAVLink messages to autopilot calls as stock PX4 answers them (``--stock-px4``).

PX4's commander answers every command it refuses (a mode that cannot run, an arming check, a
take-off, a landing or a return it cannot do) TEMPORARILY_REJECTED (Commander.cpp
``handle_command``); the reason goes as a CRITICAL STATUSTEXT (sitl.autopilot.px4_autopilot).
Where PX4 reads a command otherwise than ArduCopter:

- DO_SET_MODE: param1's MAV_MODE_FLAG_CUSTOM_MODE_ENABLED with param2 the main mode and param3
  the sub mode (protocol/px4_modes.py); without it the base mode's flags (AUTO: Mission,
  MANUAL_INPUT: Position, Stabilized or Manual), else "Unsupported base mode". ArduCopter's
  numbers mean nothing here: param2 4 is AUTO, with its sub mode from param3. It is answered
  twice: PX4's MAVLink receiver acknowledges it ACCEPTED at once, before the commander's own
  answer, the one that says whether the mode changed (mavlink_receiver.cpp
  ``handle_message_command_both``; PX4 SIH does so on the wire). A ground station must wait
  for the second COMMAND_ACK or watch the heartbeat.
- NAV_TAKEOFF: param7 is the altitude above mean sea level (NaN: MIS_TAKEOFF_ALT above where
  it is), param5/param6 the latitude and longitude to climb over (NaN: here; navigator_main.cpp
  takes any finite pair, 0, 0 too, as the point). One farther than our MAX_TARGET_DISTANCE_M, off
  the globe or an absurd altitude is DENIED with a STATUSTEXT saying so (PX4 would set off).
- MISSION_START: "Mission start denied! No valid mission" (DENIED): PX4's missions are not flown
  here.
- HEARTBEAT: any system's MAV_TYPE_GCS heartbeat counts for the GCS connection.
- Parameters: sitl/px4_param_protocol.py.

The rest is ArduCopter's (sitl.commands): SET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
REQUEST_AUTOPILOT_CAPABILITIES, COMPONENT_ARM_DISARM, NAV_LAND and NAV_RETURN_TO_LAUNCH (PX4's
rules inside the autopilot); SET_POSITION_TARGET_*, SET_MODE, TIMESYNC, the mission protocol.
DO_REPOSITION, CONDITION_YAW and DO_SET_MISSION_CURRENT are UNSUPPORTED here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.frames import ned_from_geodetic
from protocol.mavlink import mavlink as mav
from protocol.px4_modes import Px4Main, Px4Mode, px4_custom_mode
from sitl.autopilot import Refusal
from sitl.autopilot.autopilot import MAX_TARGET_DISTANCE_M
from sitl.commands import COMMANDS, HANDLERS, CommandHandler, command_ack, command_handler
from sitl.guided_commands import ALT_MAX_M
from sitl.px4_param_protocol import PX4_PARAM_HANDLERS

if TYPE_CHECKING:
    from sitl.commands import CommandedVehicle

__all__ = ["PX4_COMMANDS", "PX4_HANDLERS"]

CRITICAL = 2
INT32_MAX = 2**31 - 1  # COMMAND_INT x, y: no position (mavlink_receiver.cpp)


def _do_set_mode(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.send(command_ack(msg, mav.MAV_RESULT_ACCEPTED))  # the MAVLink receiver's, at once
    base = int(p[0])
    if base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:  # a sub mode of NaN is none
        custom_mode = px4_custom_mode(int(p[1]), int(p[2]) if math.isfinite(p[2]) else 0)
    elif base & mav.MAV_MODE_FLAG_AUTO_ENABLED:
        custom_mode = Px4Mode.AUTO_MISSION
    elif base & mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base & mav.MAV_MODE_FLAG_GUIDED_ENABLED:
            custom_mode = Px4Mode.POSCTL
        elif base & mav.MAV_MODE_FLAG_STABILIZE_ENABLED:
            custom_mode = Px4Mode.STABILIZED
        else:
            custom_mode = px4_custom_mode(Px4Main.MANUAL)
    else:
        raise Refusal("Unsupported base mode\t", CRITICAL)
    v.autopilot.set_mode(custom_mode)
    return mav.MAV_RESULT_ACCEPTED


def _takeoff_point(msg, p: list[float]) -> tuple[float, float] | None:
    """NAV_TAKEOFF's latitude and longitude in degrees, or None (here)."""
    if msg.get_type() == "COMMAND_INT":
        if p[4] == INT32_MAX and p[5] == INT32_MAX:
            return None
        return p[4] * 1e-7, p[5] * 1e-7
    if math.isfinite(p[4]) and math.isfinite(p[5]):
        return p[4], p[5]
    return None


def _nav_takeoff(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    ap = v.autopilot
    home_amsl = v.origin[2] - ap.home_ned[2]
    if math.isfinite(p[6]) and abs(p[6]) > ALT_MAX_M:
        return _denied(v, f"Takeoff refused: altitude {p[6]:g} m (param7) is absurd")
    above_home = p[6] - home_amsl if math.isfinite(p[6]) else math.nan
    point = _takeoff_point(msg, p)
    point_ne = None
    if point is not None:
        lat, lon = point
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return _denied(v, "Takeoff refused: latitude or longitude out of range")
        n, e, _ = ned_from_geodetic(v.origin, lat, lon, home_amsl)
        if math.hypot(n, e) > MAX_TARGET_DISTANCE_M:
            return _denied(v, f"Takeoff refused: latitude {lat:g}, longitude {lon:g} (param5, "
                           f"param6) is {math.hypot(n, e) / 1000:.0f} km away; NaN takes off "
                           "where it stands")  # fmt: skip
        point_ne = (n, e)
    ap.takeoff(above_home, point_ne)
    return mav.MAV_RESULT_ACCEPTED


def _denied(v: CommandedVehicle, text: str) -> int:
    v.announce(CRITICAL, text)
    return mav.MAV_RESULT_DENIED


def _mission_start(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.announce(CRITICAL, "Mission start denied! No valid mission\t")
    return mav.MAV_RESULT_DENIED


def _heartbeat(v: CommandedVehicle, msg) -> None:
    if msg.type == mav.MAV_TYPE_GCS:
        v.autopilot.gcs_heartbeat()


def _temporarily_rejected(v: CommandedVehicle, refusal: Refusal) -> int:
    return mav.MAV_RESULT_TEMPORARILY_REJECTED


_SHARED = (
    mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_REQUEST_MESSAGE,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
)  # fmt: skip
PX4_COMMANDS: dict[int, CommandHandler] = {
    **{cmd: COMMANDS[cmd] for cmd in _SHARED},
    mav.MAV_CMD_DO_SET_MODE: _do_set_mode,
    mav.MAV_CMD_NAV_TAKEOFF: _nav_takeoff,
    mav.MAV_CMD_MISSION_START: _mission_start,
}
"""PX4's commands (anything else is UNSUPPORTED)."""

_command = command_handler(PX4_COMMANDS, _temporarily_rejected)
PX4_HANDLERS = HANDLERS | {
    "HEARTBEAT": _heartbeat,
    "COMMAND_LONG": _command,
    "COMMAND_INT": _command,
    **PX4_PARAM_HANDLERS,
}
"""Message type -> handler, for :func:`sitl.commands.handle_message`."""
