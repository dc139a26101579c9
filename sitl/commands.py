"""MAVLink messages to autopilot calls: the vehicle's side of the conversation.

Each handler answers as ArduCopter does: COMMAND_ACK with a truthful result for commands (one
handler per command, :data:`COMMANDS`), a STATUSTEXT with the reason for every refusal; the
parameter protocol is sitl/param_protocol.py's. sitl/px4_commands.py answers as PX4 does,
re-using what the two share.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

from protocol.frames import ned_from_geodetic
from protocol.mavlink import mavlink as mav
from sitl.autopilot import NotReady, Refusal
from sitl.control import Setpoint
from sitl.guided_commands import condition_yaw, reposition
from sitl.mission_protocol import MISSION_HANDLERS, MISSION_TARGETED
from sitl.param_protocol import PARAM_HANDLERS, ParamVehicle

if TYPE_CHECKING:
    from sitl.command_repeats import CommandRepeats
    from sitl.guided_commands import TargetRate, TargetStamps
    from sitl.mission_protocol import MissionProtocol
    from sitl.profile import Profile
    from sitl.telemetry import Telemetry

__all__ = [
    "COMMANDS",
    "HANDLERS",
    "CommandHandler",
    "CommandedVehicle",
    "arducopter_refusal",
    "command_ack",
    "command_handler",
    "handle_message",
]

ARM_FORCE_MAGIC = 21196
IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111000, 0b111000000
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048


class CommandedVehicle(ParamVehicle, Protocol):
    """The vehicle as :func:`handle_message` sees it: :class:`VehicleServices` and the parts
    the handlers here reach into (:class:`sitl.vehicle.Vehicle` is one).

    Attributes
    ----------
    telemetry : the streams (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_DATA_STREAM).
    profile : what the vehicle imitates (how a pre-arm refusal is answered).
    missions : the mission protocol endpoint (MISSION_* and the mission commands).
    repeats : commands already run, so a retry or copy is acknowledged, not run again.
    target_stamps, target_rate : stale and flooding SET_POSITION_TARGET_* are dropped.
    """

    telemetry: Telemetry
    profile: Profile
    missions: MissionProtocol
    repeats: CommandRepeats
    target_stamps: TargetStamps
    target_rate: TargetRate


CommandHandler = Callable[["CommandedVehicle", Any, list[float], list], int]
"""One command: (vehicle, the COMMAND_LONG or COMMAND_INT, its seven parameters, the replies to
send after the COMMAND_ACK) -> the MAV_RESULT; a :class:`Refusal` raised is answered as the
autopilot imitated answers it (``refused``), a ValueError DENIED."""


def _arm_disarm(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    """param1 1 arms, 0 disarms; param2 the force magic, compared as ArduCopter compares it
    (``is_equal``: NaN, which MAVSDK sends, is no force)."""
    force = p[1] == ARM_FORCE_MAGIC
    if p[0] == 1.0:
        v.autopilot.arm(force)
    elif p[0] == 0.0:
        v.autopilot.disarm(force=force)
    else:
        raise Refusal("Arm: param1 must be 0 or 1")
    return mav.MAV_RESULT_ACCEPTED


def _nav_takeoff(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.autopilot.takeoff(float(p[6]))
    return mav.MAV_RESULT_ACCEPTED


def _nav_land(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.autopilot.land()
    return mav.MAV_RESULT_ACCEPTED


def _nav_return_to_launch(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.autopilot.return_to_launch()
    return mav.MAV_RESULT_ACCEPTED


def _do_set_mode(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    """DO_SET_MODE as ArduCopter reads it: param2 is the mode number."""
    if not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        raise Refusal("Mode change refused: only custom modes are supported")
    v.autopilot.set_mode(int(p[1]))
    return mav.MAV_RESULT_ACCEPTED


def _set_message_interval(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    reason = v.telemetry.set_interval(int(p[0]), p[1])
    if reason:
        raise Refusal(reason)
    return mav.MAV_RESULT_ACCEPTED


def _request_message(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    msg_id = int(p[0])
    if msg_id != mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION and not v.telemetry.knows(msg_id):
        raise Refusal(f"Request refused: no message {msg_id}")
    reply = v.telemetry.build(msg_id)  # None: not available yet (ArduPilot: ACCEPTED)
    replies += [reply] if reply is not None else []
    return mav.MAV_RESULT_ACCEPTED


def _request_capabilities(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    replies.append(v.telemetry.autopilot_version())
    return mav.MAV_RESULT_ACCEPTED


def _mission_start(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.missions.mission_start(p[0], p[1])
    return mav.MAV_RESULT_ACCEPTED


def _do_set_mission_current(v: CommandedVehicle, msg, p: list[float], replies: list) -> int:
    v.missions.set_current_command(p[0], p[1])
    return mav.MAV_RESULT_ACCEPTED


COMMANDS: dict[int, CommandHandler] = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mav.MAV_CMD_NAV_TAKEOFF: _nav_takeoff,
    mav.MAV_CMD_NAV_LAND: _nav_land,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: _nav_return_to_launch,
    mav.MAV_CMD_DO_SET_MODE: _do_set_mode,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mav.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mav.MAV_CMD_DO_REPOSITION: lambda v, msg, p, replies: reposition(v, msg),
    mav.MAV_CMD_CONDITION_YAW: lambda v, msg, p, replies: condition_yaw(v, msg),
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_capabilities,
    mav.MAV_CMD_MISSION_START: _mission_start,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT: _do_set_mission_current,
}
"""ArduCopter's commands (anything else is UNSUPPORTED)."""


def arducopter_refusal(v: CommandedVehicle, refusal: Refusal) -> int:
    """ArduCopter answers a refused command FAILED; our default vehicle says a pre-arm wait
    is worth a retry (TEMPORARILY_REJECTED)."""
    retry = isinstance(refusal, NotReady) and v.profile.not_ready_retry
    return mav.MAV_RESULT_TEMPORARILY_REJECTED if retry else mav.MAV_RESULT_FAILED


def command_handler(
    commands: dict[int, CommandHandler], refused: Callable[[CommandedVehicle, Refusal], int]
) -> Callable[[CommandedVehicle, Any], None]:
    """The COMMAND_LONG / COMMAND_INT handler of one autopilot: ``commands`` run them,
    ``refused`` is the MAV_RESULT of a :class:`Refusal` (sent with a STATUSTEXT saying why);
    a copy of a non-idempotent command that ran is acknowledged, not run again
    (sitl.command_repeats)."""

    def handle(v: CommandedVehicle, msg) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            # x, y stay raw integers here: degrees * 1e7 only for location commands, whose
            # handlers (sitl.guided_commands) read them with their frame
            params += [msg.x, msg.y, msg.z]
        else:
            params += [msg.param5, msg.param6, msg.param7]
        now_s = v.autopilot.time_s
        if v.repeats.repeat(msg, now_s):  # a retry or copy of one that ran
            v.counters["commands_repeated"] += 1
            _ack(v, msg, mav.MAV_RESULT_ACCEPTED)
            return
        replies: list = []  # sent after the COMMAND_ACK, as the MAVLink command protocol has it
        run = commands.get(msg.command)
        try:
            result = mav.MAV_RESULT_UNSUPPORTED if run is None else run(v, msg, params, replies)
        except Refusal as refusal:
            result = refused(v, refusal)
            v.announce(refusal.severity, str(refusal))
        except (ValueError, OverflowError):
            result = mav.MAV_RESULT_DENIED
            v.announce(4, f"Command {msg.command} refused: bad parameter")
        v.repeats.ran(msg, result, now_s)
        _ack(v, msg, result)
        for reply in replies:
            v.send(reply)

    return handle


_command = command_handler(COMMANDS, arducopter_refusal)


def command_ack(msg, result: int):
    """The COMMAND_ACK of command ``msg`` with ``result``, to its sender."""
    return mav.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent())  # fmt: skip


def _ack(v: CommandedVehicle, msg, result: int) -> None:
    accepted = result == mav.MAV_RESULT_ACCEPTED
    v.counters["commands_accepted" if accepted else "commands_refused"] += 1
    v.send(command_ack(msg, result))


def _set_mode(v: CommandedVehicle, msg) -> None:
    try:
        v.autopilot.set_mode(int(msg.custom_mode))
    except Refusal as refusal:
        v.counters["modes_refused"] += 1
        v.announce(4, str(refusal))


def _target_fields(msg) -> tuple[list[float], list[float], float, float]:
    if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
        pos = [float(msg.lat_int), float(msg.lon_int), msg.alt]
    else:
        pos = [msg.x, msg.y, msg.z]
    return pos, [msg.vx, msg.vy, msg.vz], msg.yaw, msg.yaw_rate


def _position_target(v: CommandedVehicle, msg) -> None:
    ap = v.autopilot
    mask = msg.type_mask
    if v.target_stamps.stale(msg, ap.time_s):  # overtaken on the way (guided_commands)
        v.counters["targets_stale"] += 1
        return
    if not v.target_rate.allow(msg, ap.time_s):  # a flood (guided_commands.TargetRate)
        v.counters["targets_rate_limited"] += 1
        return
    try:
        pos, vel, yaw, yaw_rate = _target_fields(msg)
        use_pos = (mask & IGNORE_POS) != IGNORE_POS
        use_vel = (mask & IGNORE_VEL) != IGNORE_VEL
        if use_pos and mask & IGNORE_POS:
            raise Refusal("Target refused: position needs all of x, y, z")
        if use_vel and mask & IGNORE_VEL:
            raise Refusal("Target refused: velocity needs all of vx, vy, vz")
        if not (use_pos or use_vel):
            raise Refusal("Target refused: neither position nor velocity")
        used = (pos if use_pos else []) + (vel if use_vel else [])
        used += [yaw] if not mask & IGNORE_YAW else []
        used += [yaw_rate] if not mask & IGNORE_YAW_RATE else []
        if not all(math.isfinite(x) for x in used):
            raise Refusal("Target refused: not a finite number")
        if use_pos:
            pos = _local_position(v, msg, pos)
        local_frames = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED)
        is_local = msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        if use_vel and is_local and msg.coordinate_frame not in local_frames:
            raise Refusal(f"Target refused: frame {msg.coordinate_frame} not supported")
        target = Setpoint(
            position_ned=tuple(pos) if use_pos else None,
            velocity_ned=tuple(vel) if use_vel else None,
            yaw_rad=None if mask & IGNORE_YAW else yaw,
            yaw_rate_rad_s=None if mask & IGNORE_YAW_RATE else yaw_rate,
        )
        ap.set_guided_target(target)
        v.target_stamps.applied(msg, ap.time_s)
        v.counters["targets_applied"] += 1
    except Refusal as refusal:
        v.counters["targets_refused"] += 1
        v.announce(4, str(refusal))


def _local_position(v: CommandedVehicle, msg, pos: list[float]) -> list[float]:
    frame = msg.coordinate_frame
    if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise Refusal("Target refused: latitude or longitude out of range")
        if frame in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL):
            alt = msg.alt
        elif frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            alt = v.origin[2] - v.autopilot.home_ned[2] + msg.alt
        else:
            raise Refusal(f"Target refused: frame {frame} not supported")
        return list(ned_from_geodetic(v.origin, lat, lon, alt))
    if frame == mav.MAV_FRAME_LOCAL_NED:
        return pos
    if frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
        here = v.autopilot.position_ned
        return [here[i] + pos[i] for i in range(3)]
    raise Refusal(f"Target refused: frame {frame} not supported")


def _heartbeat(v: CommandedVehicle, msg) -> None:
    if msg.get_srcSystem() == int(v.params["SYSID_MYGCS"]):
        v.autopilot.gcs_heartbeat()


def _timesync(v: CommandedVehicle, msg) -> None:
    """Answer a TIMESYNC request (tc1 = 0) with our sim time in ns."""
    if msg.tc1 == 0:
        v.send(mav.MAVLink_timesync_message(int(v.autopilot.time_s * 1e9), msg.ts1))


def _request_data_stream(v: CommandedVehicle, msg) -> None:
    v.telemetry.set_group_rate(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))


FTP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 9


def _file_transfer(v: CommandedVehicle, msg) -> None:
    """MAVLink FTP: not offered (no capability bit), so every request gets a NAK at once and
    a GCS such as MAVProxy falls back to PARAM_REQUEST_LIST without waiting for a timeout."""
    request = bytes(msg.payload)
    if len(request) < 12:
        return
    reply = bytearray(251)
    seq = (int.from_bytes(request[0:2], "little") + 1) & 0xFFFF
    reply[0:2] = seq.to_bytes(2, "little")
    reply[2] = request[2]  # session
    reply[3] = FTP_NAK
    reply[4] = 1  # size of data: one error code
    reply[5] = request[3]  # the request's opcode
    reply[12] = FTP_ERR_UNKNOWN_COMMAND
    v.send(
        mav.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)
        )
    )


HANDLERS = {
    "HEARTBEAT": _heartbeat,
    "COMMAND_LONG": _command,
    "COMMAND_INT": _command,
    "SET_MODE": _set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _position_target,
    "SET_POSITION_TARGET_GLOBAL_INT": _position_target,
    **PARAM_HANDLERS,
    "TIMESYNC": _timesync,
    "REQUEST_DATA_STREAM": _request_data_stream,
    "FILE_TRANSFER_PROTOCOL": _file_transfer,
    **MISSION_HANDLERS,
}
# Messages addressed to a system: only ours (or broadcast 0) are acted on.
_TARGETED = {
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "REQUEST_DATA_STREAM",
    *MISSION_TARGETED,
}


def handle_message(v: CommandedVehicle, msg, handlers: dict = HANDLERS) -> None:
    """Act on one decoded message with ``handlers`` (the message type's handler: ArduCopter's
    :data:`HANDLERS`, or sitl.px4_commands' PX4_HANDLERS); anything unknown or not for us is
    only counted."""
    kind = msg.get_type()
    handler = handlers.get(kind)
    if handler is None:
        v.counters["unhandled"] += 1
        return
    if kind in _TARGETED and getattr(msg, "target_system", 0) not in (0, v.system_id):
        v.counters["other_sysid"] += 1
        return
    handler(v, msg)
