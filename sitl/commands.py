"""MAVLink messages to autopilot calls: the vehicle's side of the conversation.

Each handler answers as ArduCopter does: COMMAND_ACK with a truthful result for commands, a
STATUSTEXT with the reason for every refusal, PARAM_VALUE for parameter traffic.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

from protocol.frames import ned_from_geodetic
from protocol.mavlink import mavlink as mav
from sitl.autopilot import NotReady, ParamError, Refusal
from sitl.control import Setpoint
from sitl.guided_commands import condition_yaw, reposition
from sitl.mission_protocol import MISSION_HANDLERS, MISSION_TARGETED
from sitl.vehicle_services import VehicleServices

if TYPE_CHECKING:
    from sitl.command_repeats import CommandRepeats
    from sitl.guided_commands import TargetRate, TargetStamps
    from sitl.mission_protocol import MissionProtocol
    from sitl.profile import Profile
    from sitl.telemetry import Telemetry

__all__ = ["CommandedVehicle", "handle_message"]

ARM_FORCE_MAGIC = 21196
IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111000, 0b111000000
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048


class CommandedVehicle(VehicleServices, Protocol):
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

    def on_params_changed(self) -> None:
        """Apply the parameter values after a PARAM_SET."""
        ...


def _command(v: CommandedVehicle, msg) -> None:
    cmd = msg.command
    params = [msg.param1, msg.param2, msg.param3, msg.param4]
    if msg.get_type() == "COMMAND_INT":
        # x, y stay raw integers here: degrees * 1e7 only for location commands, whose
        # handlers (sitl.guided_commands) read them with their frame
        params += [msg.x, msg.y, msg.z]
    else:
        params += [msg.param5, msg.param6, msg.param7]
    ap = v.autopilot
    if v.repeats.repeat(msg, ap.time_s):  # a retry or copy of one that ran (command_repeats)
        v.counters["commands_repeated"] += 1
        _ack(v, msg, mav.MAV_RESULT_ACCEPTED)
        return
    result = mav.MAV_RESULT_ACCEPTED
    replies = []  # sent after the COMMAND_ACK, as the MAVLink command protocol has it
    try:
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(params[1]) == ARM_FORCE_MAGIC
            if params[0] == 1.0:
                ap.arm(force)
            elif params[0] == 0.0:
                ap.disarm(force=force)
            else:
                raise Refusal("Arm: param1 must be 0 or 1")
        elif cmd == mav.MAV_CMD_NAV_TAKEOFF:
            ap.takeoff(float(params[6]))
        elif cmd == mav.MAV_CMD_NAV_LAND:
            ap.land()
        elif cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ap.return_to_launch()
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                raise Refusal("Mode change refused: only custom modes are supported")
            ap.set_mode(int(params[1]))
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            reason = v.telemetry.set_interval(int(params[0]), params[1])
            if reason:
                raise Refusal(reason)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(params[0])
            if msg_id != mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION and not v.telemetry.knows(msg_id):
                raise Refusal(f"Request refused: no message {msg_id}")
            reply = v.telemetry.build(msg_id)  # None: not available yet (ArduPilot: ACCEPTED)
            replies += [reply] if reply is not None else []
        elif cmd == mav.MAV_CMD_DO_REPOSITION:
            result = reposition(v, msg)
        elif cmd == mav.MAV_CMD_CONDITION_YAW:
            result = condition_yaw(v, msg)
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            replies.append(v.telemetry.autopilot_version())
        elif cmd == mav.MAV_CMD_MISSION_START:
            v.missions.mission_start(params[0], params[1])
        elif cmd == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
            v.missions.set_current_command(params[0], params[1])
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
    except Refusal as refusal:
        # ArduCopter answers FAILED; our default vehicle says a pre-arm wait is worth a retry.
        retry = isinstance(refusal, NotReady) and v.profile.not_ready_retry
        result = mav.MAV_RESULT_TEMPORARILY_REJECTED if retry else mav.MAV_RESULT_FAILED
        v.announce(4, str(refusal))
    except (ValueError, OverflowError):
        result = mav.MAV_RESULT_DENIED
        v.announce(4, f"Command {cmd} refused: bad parameter")
    v.repeats.ran(msg, result, ap.time_s)
    _ack(v, msg, result)
    for reply in replies:
        v.send(reply)


def _ack(v: CommandedVehicle, msg, result: int) -> None:
    accepted = result == mav.MAV_RESULT_ACCEPTED
    v.counters["commands_accepted" if accepted else "commands_refused"] += 1
    v.send(mav.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent()))  # fmt: skip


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


def _param_value(v: CommandedVehicle, name: str):
    """PARAM_VALUE as ArduPilot sends it: the parameter's own type, its value cast to float."""
    names = v.params.names()
    return mav.MAVLink_param_value_message(
        name.encode(), v.params[name], v.params.wire_type(name), len(names), names.index(name)
    )


def _param_request_list(v: CommandedVehicle, msg) -> None:
    for name in v.params.names():
        v.send(_param_value(v, name))


def _param_request_read(v: CommandedVehicle, msg) -> None:
    names = v.params.names()
    if msg.param_index >= 0:
        if msg.param_index >= len(names):
            v.announce(4, f"Param index {msg.param_index} does not exist")
            return
        name = names[msg.param_index]
    else:
        name = _param_id(msg)
        if name not in names:
            v.announce(4, f"Param {name} does not exist")
            return
    v.send(_param_value(v, name))


def _param_id(msg) -> str:
    raw = msg.param_id
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


def _param_set(v: CommandedVehicle, msg) -> None:
    """Set a parameter; the client's param_type is not checked (ArduPilot stores the value in
    the parameter's own type), the value is (see ParamStore.check)."""
    name = _param_id(msg)
    try:
        v.params.set(name, msg.param_value)
    except ParamError as exc:
        v.counters["params_refused"] += 1
        v.announce(4, f"Param refused: {exc}")
        if name in v.params.names():
            v.send(_param_value(v, name))  # tell the GCS the value that stands
        return
    except OSError as exc:
        v.announce(3, f"Param {name} not saved: {exc.strerror}")
    v.on_params_changed()
    v.send(_param_value(v, name))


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
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_SET": _param_set,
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


def handle_message(v: CommandedVehicle, msg) -> None:
    """Act on one decoded message (anything unknown or not for us is only counted)."""
    kind = msg.get_type()
    handler = HANDLERS.get(kind)
    if handler is None:
        v.counters["unhandled"] += 1
        return
    if kind in _TARGETED and getattr(msg, "target_system", 0) not in (0, v.system_id):
        v.counters["other_sysid"] += 1
        return
    handler(v, msg)
