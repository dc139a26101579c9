"""The parameter protocol as PX4 speaks it (src/modules/mavlink/mavlink_parameters.cpp).

- PARAM_VALUE carries an INT32's bytes in its float field (``memcpy``: PARAM_ENCODE_BYTEWISE,
  which AUTOPILOT_VERSION advertises) and a FLOAT as itself; names in alphabetical order
  (:class:`~sitl.autopilot.px4_parameters.Px4Params`).
- PARAM_SET must name the parameter's own type (INT32 or REAL32; its value read from the bytes
  the same way), else PARAM_ERROR TYPE_UNSUPPORTED or TYPE_MISMATCH; an unknown name is
  PARAM_ERROR DOES_NOT_EXIST, as is a PARAM_REQUEST_READ of an unknown name or index. PX4
  only logs these to its console: no STATUSTEXT.
- PX4 takes any value it is given; ours are range-checked (sitl.autopilot.parameters), and a
  refused one is answered PARAM_ERROR VALUE_OUT_OF_RANGE with a STATUSTEXT saying why.

The ground station's side of the same encoding is gcs/link/param_codec.py.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from protocol.mavlink import mavlink as mav
from sitl.autopilot import ParamError
from sitl.autopilot.px4_parameters import Px4Params
from sitl.param_protocol import param_id

if TYPE_CHECKING:
    from sitl.param_protocol import ParamVehicle

__all__ = ["PX4_PARAM_HANDLERS", "px4_param_value", "value_from_param_set"]

INT32, REAL32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32
# MAV_PARAM_ERROR (common.xml); pymavlink's dialect stops at READ_ONLY (5)
DOES_NOT_EXIST, VALUE_OUT_OF_RANGE, TYPE_UNSUPPORTED, TYPE_MISMATCH = 1, 2, 6, 7
_V2_HEADER, _V1_HEADER = 10, 6  # bytes before a MAVLink 2 / 1 payload


def px4_param_value(params: Px4Params, name: str):
    """PARAM_VALUE of ``name`` as PX4 sends it (an INT32 bytewise)."""
    value, kind = params[name], params.wire_type(name)
    field = struct.unpack("<f", struct.pack("<i", int(value)))[0] if kind == INT32 else value
    return mav.MAVLink_param_value_message(
        name.encode(), field, kind, len(params.names()), params.index(name)
    )


def value_from_param_set(msg) -> float:
    """PARAM_SET's value, read as PX4 reads it: the float field's bytes as an INT32 for
    INT32 (from the frame as it came, so no bit of it is lost), else the float."""
    if msg.param_type != INT32:
        return float(msg.param_value)
    frame = bytes(msg.get_msgbuf())
    if frame:
        start = _V2_HEADER if frame[0] == mav.PROTOCOL_MARKER_V2 else _V1_HEADER
        raw = frame[start : start + 4].ljust(4, b"\x00")  # MAVLink 2 trims zeros at the end
    else:  # built here, never on the wire
        raw = struct.pack("<f", msg.param_value)
    return float(struct.unpack("<i", raw)[0])


def _error(v: ParamVehicle, msg, error: int, name: str = "", index: int = -1) -> None:
    v.counters["params_refused"] += 1
    v.send(mav.MAVLink_param_error_message(
        msg.get_srcSystem(), msg.get_srcComponent(), name.encode(), index, error
    ))  # fmt: skip


def _request_list(v: ParamVehicle, msg) -> None:
    params = Px4Params(v.params)
    for name in params.names():
        v.send(px4_param_value(params, name))


def _request_read(v: ParamVehicle, msg) -> None:
    params = Px4Params(v.params)
    if msg.param_index >= 0:
        if msg.param_index >= len(params.names()):
            _error(v, msg, DOES_NOT_EXIST, index=msg.param_index)
            return
        name = params.names()[msg.param_index]
    else:
        name = param_id(msg)
        if name not in params:
            _error(v, msg, DOES_NOT_EXIST, name)
            return
    v.send(px4_param_value(params, name))


def _set(v: ParamVehicle, msg) -> None:
    params = Px4Params(v.params)
    name = param_id(msg)
    if name not in params:
        _error(v, msg, DOES_NOT_EXIST, name)
        return
    if msg.param_type not in (INT32, REAL32):
        _error(v, msg, TYPE_UNSUPPORTED, name)
        return
    if msg.param_type != params.wire_type(name):
        _error(v, msg, TYPE_MISMATCH, name)
        return
    try:
        params.set(name, value_from_param_set(msg))
    except ParamError as exc:
        v.announce(4, f"Param refused: {exc}")
        _error(v, msg, VALUE_OUT_OF_RANGE, name)
        return
    except OSError as exc:
        v.announce(3, f"Param {name} not saved: {exc.strerror}")
    v.on_params_changed()
    v.send(px4_param_value(params, name))


PX4_PARAM_HANDLERS = {
    "PARAM_REQUEST_LIST": _request_list,
    "PARAM_REQUEST_READ": _request_read,
    "PARAM_SET": _set,
}
