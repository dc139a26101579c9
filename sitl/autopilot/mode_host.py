"""What a flight mode may read and do of its vehicle: the one interface the modes are written
against.

:mod:`sitl.autopilot.modes` and :mod:`sitl.autopilot.auto_mode` take a :class:`ModeHost`;
:class:`~sitl.autopilot.autopilot.Autopilot` is one (structurally: it does not import this
module's protocol to be one). So the modes never import the autopilot, and the import graph
runs one way: autopilot -> auto_mode -> modes -> mode_host (ArduCopter's ``Mode`` classes reach
the vehicle through the narrow ``copter.`` accessors in the same spirit, ArduCopter/mode.h).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from sitl.autopilot.parameters import ParamStore
    from sitl.control import ControllerGains

__all__ = ["ModeHost", "Vector3"]

Vector3 = tuple[float, float, float]


class ModeHost(Protocol):
    """The vehicle as a mode sees it. NED frame of the vehicle's origin, SI units, sim time.

    Attributes
    ----------
    params : the parameter store (read; a mode never sets a parameter).
    home_ned : home, m.
    armed : the motors are armed.
    taking_off : a take-off from the ground is under way (a mode may start one: AUTO's
        NAV_TAKEOFF sets it).
    """

    params: ParamStore
    home_ned: Vector3
    armed: bool
    taking_off: bool

    @property
    def time_s(self) -> float:
        """Sim time, s."""
        ...

    @property
    def position_ned(self) -> Vector3:
        """Where the vehicle is, m."""
        ...

    @property
    def velocity_ned(self) -> Vector3:
        """How fast it moves, m/s."""
        ...

    @property
    def yaw(self) -> float:
        """Heading, rad (0 north, clockwise positive)."""
        ...

    @property
    def landed(self) -> bool:
        """The vehicle rests on the ground."""
        ...

    @property
    def flying(self) -> bool:
        """Armed and off the ground."""
        ...

    @property
    def gains(self) -> ControllerGains:
        """The flight controller's settings in force (tilt limit, PD gains, z acceleration)."""
        ...

    def stopping_point(self) -> Vector3:
        """Where the vehicle would come to rest if it stopped now, m."""
        ...

    def announce(self, severity: int, text: str) -> None:
        """Tell the pilot (a STATUSTEXT of MAV_SEVERITY ``severity``)."""
        ...

    def disarm(self, reason: str = "Disarming motors", force: bool = False) -> None:
        """Stop the motors (refused while flying unless ``force``)."""
        ...
