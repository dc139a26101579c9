"""The parameter protocol as ArduPilot speaks it (libraries/GCS_MAVLink/GCS_Param.cpp).

PARAM_VALUE carries the parameter's own type (sitl.autopilot.parameters) and its value cast to
float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST); PARAM_REQUEST_LIST sends every one,
PARAM_REQUEST_READ one by name or index, PARAM_SET stores the value in the parameter's own type
and answers with the value that stands; a refusal says why in a STATUSTEXT. PX4's protocol is
sitl/px4_param_protocol.py.
"""

from __future__ import annotations

from typing import Protocol

from protocol.mavlink import mavlink as mav
from sitl.autopilot import ParamError
from sitl.vehicle_services import VehicleServices

__all__ = ["PARAM_HANDLERS", "ParamVehicle", "param_id"]


class ParamVehicle(VehicleServices, Protocol):
    """The vehicle as the parameter handlers see it: :class:`VehicleServices` and a way to
    apply new values."""

    def on_params_changed(self) -> None:
        """Apply the parameter values after a PARAM_SET."""
        ...


def param_id(msg) -> str:
    """A PARAM_* message's parameter name (its NUL padding gone)."""
    raw = msg.param_id
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


def _param_value(v: ParamVehicle, name: str):
    """PARAM_VALUE as ArduPilot sends it: the parameter's own type, its value cast to float."""
    names = v.params.names()
    return mav.MAVLink_param_value_message(
        name.encode(), v.params[name], v.params.wire_type(name), len(names), names.index(name)
    )


def _request_list(v: ParamVehicle, msg) -> None:
    for name in v.params.names():
        v.send(_param_value(v, name))


def _request_read(v: ParamVehicle, msg) -> None:
    names = v.params.names()
    if msg.param_index >= 0:
        if msg.param_index >= len(names):
            v.announce(4, f"Param index {msg.param_index} does not exist")
            return
        name = names[msg.param_index]
    else:
        name = param_id(msg)
        if name not in names:
            v.announce(4, f"Param {name} does not exist")
            return
    v.send(_param_value(v, name))


def _set(v: ParamVehicle, msg) -> None:
    """Set a parameter; the client's param_type is not checked (ArduPilot stores the value in
    the parameter's own type), the value is (see ParamStore.check)."""
    name = param_id(msg)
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


PARAM_HANDLERS = {
    "PARAM_REQUEST_LIST": _request_list,
    "PARAM_REQUEST_READ": _request_read,
    "PARAM_SET": _set,
}
