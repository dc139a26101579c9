"""What a message handler may use of the vehicle it runs in: a narrow, type-only view.

The handlers (sitl.commands, sitl.guided_commands, sitl.mission_protocol) take a vehicle
that offers these names; :class:`sitl.vehicle.Vehicle` is one. They type against this, not
against ``Vehicle``, so that the vehicle imports its handlers and no handler imports the
vehicle (DESIGN.md: no import circles).
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from sitl.autopilot import Autopilot, ParamStore

__all__ = ["VehicleServices"]


class VehicleServices(Protocol):
    """The vehicle as its message handlers see it.

    Attributes
    ----------
    system_id : our MAVLink system id, 1-254.
    origin : (lat deg, lon deg, alt m AMSL) of the local NED frame's origin.
    autopilot : modes, arming, targets, sim time (``time_s``, s).
    params : the parameter store (ArduCopter names).
    counters : named event counts (commands, targets, refusals ...), for logs and tests.
    """

    system_id: int
    origin: tuple[float, float, float]
    autopilot: Autopilot
    params: ParamStore
    counters: Counter[str]

    def send(self, msg) -> None:
        """Queue one MAVLink message to every peer (it leaves at the end of the batch)."""
        ...

    def announce(self, severity: int, text: str) -> None:
        """A STATUSTEXT of MAV_SEVERITY ``severity`` to every peer, and a log line."""
        ...
