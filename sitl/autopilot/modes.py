"""Flight modes, one class each, as ArduCopter has them (STYLE.md).

Every mode has the same hooks: ``enter`` when switched to (``entry_refusal`` first says
whether it may be), ``exit`` when left, ``run`` once per autopilot tick
returning the set point to fly (or None for motors at idle), ``landing`` (the mode is in
its final descent: slow down near the ground, disarm on touchdown), and two properties:
``allows_arming`` and ``needs_flying`` (the mode cannot be entered on the ground). The
:class:`~sitl.autopilot.autopilot.Autopilot` only switches between them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.modes import CopterMode
from sitl.control import Setpoint

if TYPE_CHECKING:
    from sitl.autopilot.autopilot import Autopilot

__all__ = ["MODES", "FlightMode"]

VELOCITY_TIMEOUT_S = 3.0  # ArduCopter: a GUIDED velocity target stops after 3 s


class FlightMode:
    """Base class: hold position where the mode was entered."""

    number: CopterMode
    allows_arming = False
    needs_flying = False

    def __init__(self) -> None:
        self.hold_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.hold_yaw: float = 0.0

    def enter(self, ap: Autopilot) -> None:
        self.hold_ned = ap.stopping_point()
        self.hold_yaw = ap.yaw

    def run(self, ap: Autopilot) -> Setpoint | None:
        if ap.landed and not ap.taking_off:
            return None
        return Setpoint.hold(self.hold_ned, self.hold_yaw)

    def entry_refusal(self, ap: Autopilot) -> str | None:
        """Why the mode cannot be entered now (None: it can)."""
        return None

    def exit(self, ap: Autopilot) -> None:
        """Called when the autopilot switches to another mode."""

    @property
    def landing(self) -> bool:
        """In the final descent (LAND, and RTL once home)."""
        return False

    @property
    def name(self) -> str:
        return self.number.name


class Stabilize(FlightMode):
    """Manual mode; with no RC input it is only a mode to sit in on the ground."""

    number = CopterMode.STABILIZE
    allows_arming = True

    def run(self, ap: Autopilot) -> Setpoint | None:
        return None


class AltHold(Stabilize):
    """Manual altitude hold; like STABILIZE without RC input."""

    number = CopterMode.ALT_HOLD


class Loiter(FlightMode):
    """Hold position and yaw."""

    number = CopterMode.LOITER
    allows_arming = True


class Brake(FlightMode):
    """Stop as fast as the vehicle can and hold there. As in ArduCopter it can be entered on
    the ground (MAVSDK's hold() asks for it) but does not allow arming."""

    number = CopterMode.BRAKE


class Guided(FlightMode):
    """Fly the GCS's targets: position, velocity (3 s timeout) and yaw."""

    number = CopterMode.GUIDED
    allows_arming = True

    def __init__(self) -> None:
        super().__init__()
        self.target: Setpoint | None = None
        self.velocity_since_s = 0.0

    def enter(self, ap: Autopilot) -> None:
        super().enter(ap)
        self.target = None

    def set_target(self, ap: Autopilot, target: Setpoint) -> None:
        self.target = target
        self.velocity_since_s = ap.time_s

    def run(self, ap: Autopilot) -> Setpoint | None:
        if ap.landed and not ap.taking_off:
            return None
        target = self.target
        if target is None:
            return Setpoint.hold(self.hold_ned, self.hold_yaw)
        if target.position_ned is None and ap.time_s - self.velocity_since_s > VELOCITY_TIMEOUT_S:
            self.hold_ned, self.hold_yaw = ap.stopping_point(), ap.yaw
            self.target = None
            ap.announce(6, "GUIDED: velocity target timed out, holding position")
            return Setpoint.hold(self.hold_ned, self.hold_yaw)
        return target


class Land(FlightMode):
    """Descend where we are, touch down, disarm."""

    number = CopterMode.LAND
    landing = True

    def run(self, ap: Autopilot) -> Setpoint | None:
        if ap.landed:
            return None
        # A target below the ground: the descent rate limit does the landing.
        return Setpoint.hold((self.hold_ned[0], self.hold_ned[1], 1.0), self.hold_yaw)


class Rtl(FlightMode):
    """Climb to RTL_ALT, fly home at that altitude, land."""

    number = CopterMode.RTL
    needs_flying = True

    def enter(self, ap: Autopilot) -> None:
        super().enter(ap)
        rtl_alt = ap.params["RTL_ALT"] / 100.0
        self.return_d = min(ap.position_ned[2], ap.home_ned[2] - rtl_alt)
        self.phase = "climb"

    def run(self, ap: Autopilot) -> Setpoint | None:
        if ap.landed:
            return None
        n, e, d = ap.position_ned
        hn, he, _ = ap.home_ned
        if self.phase == "climb":
            if abs(d - self.return_d) < 0.5:
                self.phase = "return"
            return Setpoint.hold((*self.hold_ned[:2], self.return_d), self.hold_yaw)
        if self.phase == "return":
            if math.hypot(n - hn, e - he) < 1.0:
                self.phase = "land"
                ap.announce(6, "RTL: home reached, landing")
            return Setpoint.hold((hn, he, self.return_d), self.hold_yaw)
        return Setpoint.hold((hn, he, 1.0), self.hold_yaw)

    @property
    def landing(self) -> bool:
        return self.phase == "land"


MODES: dict[CopterMode, type[FlightMode]] = {
    cls.number: cls for cls in (Stabilize, AltHold, Loiter, Brake, Guided, Land, Rtl)
}
