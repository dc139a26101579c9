"""Autopilot logic of one vehicle: parameters, flight modes, arming and failsafes."""

from sitl.autopilot.autopilot import Autopilot, NotReady, Refusal
from sitl.autopilot.parameters import PARAMETERS, ParamError, ParamSpec, ParamStore

__all__ = [
    "PARAMETERS",
    "Autopilot",
    "NotReady",
    "ParamError",
    "ParamSpec",
    "ParamStore",
    "Refusal",
]
