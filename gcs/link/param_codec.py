"""PARAM_VALUE's value as a number, for both ways autopilots put it on the wire.

PARAM_VALUE carries every parameter in one float field, ``param_value``. ArduPilot casts
the value to float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST): an INT32 of 5 arrives as
5.0. PX4 copies the value's bytes into the field (PARAM_ENCODE_BYTEWISE): an INT32 of 5
arrives as the float whose bits are 0x00000005. Which one a vehicle does is in its
AUTOPILOT_VERSION capabilities, or else follows from the heartbeat's autopilot type.
"""

from __future__ import annotations

import struct
from typing import Any

from protocol.mavlink import mavlink as mav

__all__ = ["encodes_bytewise", "param_value_as_float", "param_value_for_wire"]

_BYTEWISE_FORMATS = {  # the value's type -> struct format of its bytes (little endian)
    mav.MAV_PARAM_TYPE_UINT8: "<B",
    mav.MAV_PARAM_TYPE_INT8: "<b",
    mav.MAV_PARAM_TYPE_UINT16: "<H",
    mav.MAV_PARAM_TYPE_INT16: "<h",
    mav.MAV_PARAM_TYPE_UINT32: "<I",
    mav.MAV_PARAM_TYPE_INT32: "<i",
    mav.MAV_PARAM_TYPE_REAL32: "<f",
}


def encodes_bytewise(capabilities: int | None, autopilot: int | None) -> bool:
    """Whether a vehicle puts parameter bytes in PARAM_VALUE rather than a float cast.

    ``capabilities``: AUTOPILOT_VERSION.capabilities, None if never received;
    ``autopilot``: HEARTBEAT.autopilot (MAV_AUTOPILOT), None if unknown."""
    if capabilities is not None:
        if capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
            return False
        if capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
            return True
    return autopilot == mav.MAV_AUTOPILOT_PX4


def _value_bytes(msg: Any) -> bytes:
    """The four bytes of ``param_value`` as they were on the wire (re-packed for a
    message built locally, which has no wire bytes)."""
    frame = bytes(msg.get_msgbuf())
    if frame:
        start = 10 if frame[0] == mav.PROTOCOL_MARKER_V2 else 6
        raw = frame[start : start + 4]
        return raw + b"\x00" * (4 - len(raw))  # MAVLink 2 trims trailing zero bytes
    return struct.pack("<f", msg.param_value)


def param_value_as_float(msg: Any, bytewise: bool) -> float:
    """PARAM_VALUE ``msg``'s value as a float, decoded as the vehicle encoded it.

    Raises ValueError for a bytewise 64-bit type (it does not fit the field)."""
    if not bytewise:
        return float(msg.param_value)
    fmt = _BYTEWISE_FORMATS.get(msg.param_type)
    if fmt is None:
        raise ValueError(f"parameter type {msg.param_type} cannot be sent bytewise")
    raw = _value_bytes(msg)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


def param_value_for_wire(value: float, param_type: int, bytewise: bool) -> float:
    """The ``param_value`` field that carries ``value`` of ``param_type`` (MAV_PARAM_TYPE) to
    a vehicle in PARAM_SET, encoded as it decodes (the inverse of
    :func:`param_value_as_float`). Raises ValueError for a type that cannot go bytewise."""
    if not bytewise:
        return float(value)
    fmt = _BYTEWISE_FORMATS.get(param_type)
    if fmt is None:
        raise ValueError(f"parameter type {param_type} cannot be sent bytewise")
    number = float(value) if param_type == mav.MAV_PARAM_TYPE_REAL32 else int(value)
    raw = struct.pack(fmt, number).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]
