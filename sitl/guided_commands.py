"""MAV_CMD_DO_REPOSITION and MAV_CMD_CONDITION_YAW as ArduCopter handles them, and the time
stamps that keep a late SET_POSITION_TARGET_* from overriding a newer one.

Both come as COMMAND_INT (x, y in degrees * 1e7 with their ``frame``) or COMMAND_LONG (param5,
param6 in degrees; ArduPilot converts such a COMMAND_LONG to COMMAND_INT with MAV_FRAME_GLOBAL).
Each handler returns the MAV_RESULT for the COMMAND_ACK and sends a STATUSTEXT with the reason
for every refusal (ArduCopter sends none; our contract does).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.frames import ned_from_geodetic
from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode
from sitl.autopilot import Refusal
from sitl.control import Setpoint

if TYPE_CHECKING:
    from sitl.vehicle_services import VehicleServices

__all__ = [
    "RESTART_GAP_MS",
    "STAMP_MEMORY_S",
    "TargetRate",
    "TargetStamps",
    "condition_yaw",
    "reposition",
]

_ABSOLUTE = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
_RELATIVE = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
ALT_MAX_M = 83_000.0  # ArduPilot's LOCATION_ALT_MAX_M
RESTART_GAP_MS = 10_000  # a stamp this much older than the newest: the sender restarted
STAMP_MEMORY_S = 5.0  # sim s: a newest stamp older than this is forgotten (a new sender)
_OFFSET_FRAMES = (mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_OFFSET_NED)


def _location(msg) -> tuple[float, float, float, int]:
    """(lat deg, lon deg, alt m, MAV_FRAME) of a COMMAND_INT or COMMAND_LONG."""
    if msg.get_type() == "COMMAND_INT":
        return msg.x * 1e-7, msg.y * 1e-7, msg.z, msg.frame
    return msg.param5, msg.param6, msg.param7, mav.MAV_FRAME_GLOBAL


def _refuse(v: VehicleServices, result: int, text: str) -> int:
    v.announce(4, text)
    return result


def reposition(v: VehicleServices, msg) -> int:
    """DO_REPOSITION: fly to a global point in GUIDED (ArduCopter's
    handle_command_int_do_reposition).

    param2 bit MAV_DO_REPOSITION_FLAGS_CHANGE_MODE switches to GUIDED first; without it any
    other mode is DENIED. Latitude/longitude outside the globe, both zero, or a relative
    altitude of 0 (ArduPilot's Location::sanitize would replace them with "here") are DENIED,
    as is a frame other than GLOBAL(_INT) / GLOBAL_RELATIVE_ALT(_INT). A target the vehicle
    cannot fly (not flying, outside the fence, below home) is FAILED. param1 (speed) and
    param4 (yaw) are ignored, as ArduCopter ignores them; the yaw being held stays.
    """
    ap = v.autopilot
    change_mode = int(msg.param2) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    guided = ap.mode.number == CopterMode.GUIDED
    if not guided and not change_mode:
        text = f"Reposition refused: mode {ap.mode.name} is not GUIDED"
        return _refuse(v, mav.MAV_RESULT_DENIED, text)
    lat, lon, alt, frame = _location(msg)
    if not all(math.isfinite(x) for x in (lat, lon, alt)):
        return _refuse(v, mav.MAV_RESULT_DENIED, "Reposition refused: not a finite number")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
        return _refuse(v, mav.MAV_RESULT_DENIED, "Reposition refused: bad latitude/longitude")
    if abs(alt) > ALT_MAX_M:
        return _refuse(v, mav.MAV_RESULT_DENIED, "Reposition refused: absurd altitude")
    if frame in _RELATIVE:
        if alt == 0.0:
            return _refuse(v, mav.MAV_RESULT_DENIED, "Reposition refused: altitude 0 above home")
        alt_amsl = v.origin[2] - ap.home_ned[2] + alt
    elif frame in _ABSOLUTE:
        alt_amsl = alt
    else:
        return _refuse(v, mav.MAV_RESULT_DENIED, f"Reposition refused: frame {frame} not supported")
    if not ap.flying:
        return _refuse(v, mav.MAV_RESULT_FAILED, "Reposition refused: not flying")
    target = Setpoint(position_ned=ned_from_geodetic(v.origin, lat, lon, alt_amsl),
                      yaw_rad=_held_yaw(v))  # fmt: skip
    try:
        if not guided:
            ap.set_mode(CopterMode.GUIDED)
        ap.set_guided_target(target)
    except Refusal as refusal:
        return _refuse(v, mav.MAV_RESULT_FAILED, str(refusal))
    return mav.MAV_RESULT_ACCEPTED


def _held_yaw(v: VehicleServices) -> float:
    """The yaw GUIDED is holding (a CONDITION_YAW target survives a reposition), rad."""
    current = v.autopilot.mode.target if v.autopilot.mode.number == CopterMode.GUIDED else None
    if current is not None and current.yaw_rad is not None:
        return current.yaw_rad
    return v.autopilot.yaw


def condition_yaw(v: VehicleServices, msg) -> int:
    """CONDITION_YAW (ArduCopter's handle_MAV_CMD_CONDITION_YAW): param1 angle 0..360 deg,
    param2 rate deg/s, param3 direction (-1 ccw, 1 cw), param4 0 absolute (0 = north) or 1
    relative to the current heading (then param3 gives the sense; 0 counts as cw).

    Bad param1/param4 are FAILED, as ArduCopter answers. The new heading is applied to the
    GUIDED target while flying; elsewhere the command is FAILED with the reason (ArduCopter
    would store it for later). The turn is flown at the controller's own rate, the short way
    round for an absolute angle: param2 and param3 (for absolute angles) are not modelled.
    """
    angle, _rate, direction, relative = msg.param1, msg.param2, msg.param3, msg.param4
    if not (0.0 <= angle <= 360.0) or relative not in (0.0, 1.0):
        text = "Yaw refused: param1 must be 0..360 deg, param4 0 or 1"
        return _refuse(v, mav.MAV_RESULT_FAILED, text)
    ap = v.autopilot
    if ap.mode.number != CopterMode.GUIDED or not ap.flying:
        return _refuse(v, mav.MAV_RESULT_FAILED, "Yaw refused: not flying in GUIDED")
    if relative:
        sense = -1.0 if direction < 0 else 1.0
        yaw = _held_yaw(v) + sense * math.radians(angle)
    else:
        yaw = math.radians(angle)
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    current = ap.mode.target
    if current is None:
        target = Setpoint.hold(ap.mode.hold_ned, yaw)
    else:
        target = Setpoint(current.position_ned, current.velocity_ned, yaw, None)
    try:
        ap.set_guided_target(target)
    except Refusal as refusal:
        return _refuse(v, mav.MAV_RESULT_FAILED, str(refusal))
    return mav.MAV_RESULT_ACCEPTED


class TargetStamps:
    """Stale setpoints by their time stamp (issue 11 item 4; ArduPilot has no such check).

    A SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT whose ``time_boot_ms`` is older than the
    newest one applied from the same sender (system, component) was overtaken on the way
    and is stale; so is one with the same stamp in an offset frame (LOCAL_OFFSET_NED,
    BODY_OFFSET_NED: a copy would move the vehicle on by the offset again). A stamp of 0
    means the sender keeps no time (pymavlink's default) and is always fresh. A sender that
    started again (a restarted or resumed ground station, its clock begun anew) is fresh: its
    stamp is more than RESTART_GAP_MS older than the newest, or the newest was applied more
    than STAMP_MEMORY_S sim seconds ago (a late copy comes within a fraction of a second).
    """

    def __init__(self) -> None:
        self._newest: dict[tuple[int, int], tuple[int, float]] = {}  # (stamp ms, applied sim s)

    def stale(self, msg, now_s: float) -> bool:
        """True when ``msg`` must be ignored as stale at vehicle sim time ``now_s`` (see the
        class docstring)."""
        stamp = msg.time_boot_ms
        newest, applied_s = self._newest.get((msg.get_srcSystem(), msg.get_srcComponent()),
                                             (0, -STAMP_MEMORY_S))  # fmt: skip
        if stamp == 0 or now_s - applied_s > STAMP_MEMORY_S or newest - stamp > RESTART_GAP_MS:
            return False
        offset = msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and (
            msg.coordinate_frame in _OFFSET_FRAMES
        )
        return stamp < newest or (offset and stamp == newest)

    def applied(self, msg, now_s: float) -> None:
        """``msg`` was applied at sim time ``now_s``: its stamp is the sender's newest (0: no
        stamp, kept as is)."""
        if msg.time_boot_ms != 0:
            self._newest[(msg.get_srcSystem(), msg.get_srcComponent())] = (msg.time_boot_ms, now_s)


TARGET_RATE_HZ = 50.0  # SET_POSITION_TARGET_* applied per sender and sim second, at most
TARGET_BURST = 5  # ... with up to this many at once (a late GCS tick sends a few together)


class TargetRate:
    """A flood of SET_POSITION_TARGET_* cut to ``rate_hz`` per sender (system, component)
    and sim second, with bursts of up to ``burst`` (a token bucket; issue 11 item 8). What
    is over the rate is dropped before it is checked, without a STATUSTEXT each (a flood
    must not be answered with one), and counted by the caller. A GCS sends at most 50 Hz
    (the scenario's guard_rate_hz), so it is never cut. ArduCopter has no such limit: it
    takes every target it reads, at its main loop's rate."""

    def __init__(self, rate_hz: float = TARGET_RATE_HZ, burst: int = TARGET_BURST) -> None:
        self.rate_hz = rate_hz
        self.burst = float(burst)
        self._buckets: dict[tuple[int, int], tuple[float, float]] = {}  # (tokens, sim s)

    def allow(self, msg, now_s: float) -> bool:
        """True when ``msg`` (from its sender, at sim time ``now_s``) is within the rate."""
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        tokens, then_s = self._buckets.get(sender, (self.burst, now_s))
        tokens = min(self.burst, tokens + max(0.0, now_s - then_s) * self.rate_hz)
        allowed = tokens >= 1.0
        self._buckets[sender] = (tokens - 1.0 if allowed else tokens, now_s)
        return allowed
