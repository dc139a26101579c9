"""Autopilot logic of one vehicle: parameters, flight modes, arming and failsafes, with
ArduCopter's rules (Autopilot) or PX4's (Px4Autopilot)."""

from sitl.autopilot.autopilot import Autopilot, NotReady, Refusal
from sitl.autopilot.parameters import PARAMETERS, ParamError, ParamSpec, ParamStore
from sitl.autopilot.px4_autopilot import Px4Autopilot

__all__ = [
    "PARAMETERS",
    "Autopilot",
    "NotReady",
    "ParamError",
    "ParamSpec",
    "ParamStore",
    "Px4Autopilot",
    "Refusal",
]
