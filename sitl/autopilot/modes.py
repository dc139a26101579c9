"""Flight modes, one class each, as ArduCopter has them (STYLE.md).

Every mode has the same hooks: ``enter`` when switched to (``entry_refusal`` first says
whether it may be), ``exit`` when left, ``run`` once per autopilot tick
returning the set point to fly (or None for motors at idle), ``landing`` (the mode is in
its final descent: slow down near the ground, disarm on touchdown), and four class flags:
``allows_arming``, ``needs_flying`` (the mode cannot be entered on the ground),
``requires_position`` (ArduCopter's ``requires_GPS``: not entered while armed without a
position estimate) and ``is_autopilot`` (ArduCopter's ``is_autopilot``: the vehicle flies
itself; FS_OPTIONS bit 4 lets the GCS failsafe act only in such modes). The
:class:`~sitl.autopilot.autopilot.Autopilot` only switches between them; a mode sees the
vehicle through :class:`~sitl.autopilot.mode_host.ModeHost`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.modes import CopterMode
from sitl.control import Setpoint
from sitl.vehicle_params import GRAVITY

if TYPE_CHECKING:
    from sitl.autopilot.mode_host import ModeHost

__all__ = ["MODES", "FlightMode"]

VELOCITY_TIMEOUT_S = 3.0  # ArduCopter: a GUIDED velocity target stops after 3 s
BRAKE_DECEL_MS2 = 7.5  # ArduCopter BRAKE_MODE_DECEL_RATE, 750 cm/s/s (ArduCopter/config.h)
BRAKE_JERK_MSSS = 5.0  # ArduCopter POSCONTROL_JERK_NE_MSSS, PSC_JERK_XY's default
BRAKE_TILT_SHARE = 0.8  # of the tilt limit's acceleration: the rest is left for tracking
BRAKE_TILT_LAG_S = 0.1  # the tilt's response to a new acceleration (the tilt shaper, 20 1/s)


class FlightMode:
    """Base class: hold position where the mode was entered."""

    number: CopterMode
    allows_arming = False
    needs_flying = False
    requires_position = False
    is_autopilot = False

    def __init__(self) -> None:
        self.hold_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.hold_yaw: float = 0.0

    def enter(self, ap: ModeHost) -> None:
        self.hold_ned = ap.stopping_point()
        self.hold_yaw = ap.yaw

    def run(self, ap: ModeHost) -> Setpoint | None:
        if ap.landed and not ap.taking_off:
            return None
        return Setpoint.hold(self.hold_ned, self.hold_yaw)

    def entry_refusal(self, ap: ModeHost) -> str | None:
        """Why the mode cannot be entered now (None: it can)."""
        return None

    def exit(self, ap: ModeHost) -> None:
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

    def run(self, ap: ModeHost) -> Setpoint | None:
        return None


class AltHold(Stabilize):
    """Manual altitude hold; like STABILIZE without RC input."""

    number = CopterMode.ALT_HOLD


class Loiter(FlightMode):
    """Hold position and yaw."""

    number = CopterMode.LOITER
    allows_arming = True
    requires_position = True


class Brake(FlightMode):
    """Stop, and hold where the vehicle stopped, as ArduCopter's ModeBrake (mode_brake.cpp).

    ArduCopter brakes with a horizontal velocity target of zero, shaped at
    BRAKE_MODE_DECEL_RATE (7.5 m/s^2) and the position controller's jerk limit (PSC_JERK_XY,
    5 m/s^3), and a climb rate of zero; the position target then rests where the vehicle
    stopped. Here: on entry a straight braking path is planned from the vehicle's position and
    horizontal velocity (:class:`BrakingPath`), at :data:`BRAKE_DECEL_MS2` capped at
    :data:`BRAKE_TILT_SHARE` of what the tilt limit (ANGLE_MAX) gives (``g tan(tilt)``: 4.5
    m/s^2 at 30 degrees) and :data:`BRAKE_JERK_MSSS`: from 5 m/s it stops in 5.0 m and 2.0 s.
    Each tick flies the path's point with its velocity as feed-forward, plus its acceleration
    :data:`BRAKE_TILT_LAG_S` ahead as a velocity lead of ``a / kd`` (the PD position loop has
    no acceleration feed-forward, and the tilt follows a new acceleration that late), then
    holds the path's end: from 5 m/s the vehicle keeps within 0.07 m of the path and moves
    under 0.07 m once stopped. Vertically it holds the altitude at which its vertical speed
    is stopped at the controller's vertical acceleration limit (no climb, no descent), and
    the yaw it had. GUIDED targets are not taken (the autopilot gives them only to GUIDED);
    it needs a position estimate to be entered while armed; it can be entered on the ground
    (MAVSDK's hold() asks for it) but does not allow arming. The Solo pause button's timeout
    to LOITER (MAV_CMD_SOLO_BTN_PAUSE_CLICK) is not modelled.
    """

    number = CopterMode.BRAKE
    requires_position = True

    def __init__(self) -> None:
        super().__init__()
        self._path = BrakingPath((0.0, 0.0), (0.0, 0.0), BRAKE_DECEL_MS2, BRAKE_JERK_MSSS)
        self._lead_s = 1.0  # 1 / kd: the PD loop's velocity gain, inverted
        self._since_s = 0.0

    def enter(self, ap: ModeHost) -> None:
        self.hold_yaw = ap.yaw
        n, e, d = ap.position_ned
        vn, ve, vd = ap.velocity_ned
        g = ap.gains
        decel = min(BRAKE_DECEL_MS2, BRAKE_TILT_SHARE * GRAVITY * math.tan(g.tilt_max_rad))
        self._path = BrakingPath((n, e), (vn, ve), decel, BRAKE_JERK_MSSS)
        self._lead_s = 1.0 / g.kd
        self._since_s = ap.time_s
        hold_d = d + vd * abs(vd) / (2.0 * g.accel_z_max)
        self.hold_ned = (*self._path.at(self._path.duration_s)[0], hold_d)

    def run(self, ap: ModeHost) -> Setpoint | None:
        if ap.landed:
            return None
        t = ap.time_s - self._since_s
        if t >= self._path.duration_s:
            return Setpoint.hold(self.hold_ned, self.hold_yaw)
        (n, e), (vn, ve), _ = self._path.at(t)
        _, _, (an, ae) = self._path.at(t + BRAKE_TILT_LAG_S)
        lead = self._lead_s
        return Setpoint(
            position_ned=(n, e, self.hold_ned[2]),
            velocity_ned=(vn + an * lead, ve + ae * lead, 0.0),
            yaw_rad=self.hold_yaw,
        )


class BrakingPath:
    """A straight stop from ``velocity_ne`` (m/s) at ``start_ne`` (m): the deceleration
    ramps up at ``jerk`` (m/s^3) to at most ``decel`` (m/s^2), holds, and ramps down to 0 as
    the speed reaches 0 (an S-curve; a triangle of lower peak when the speed is too small for
    the full deceleration), as ArduCopter's jerk-limited velocity shaping stops."""

    def __init__(
        self,
        start_ne: tuple[float, float],
        velocity_ne: tuple[float, float],
        decel: float,
        jerk: float,
    ) -> None:
        self.start_ne = start_ne
        speed = math.hypot(*velocity_ne)
        self._unit = (velocity_ne[0] / speed, velocity_ne[1] / speed) if speed else (0.0, 0.0)
        self._speed = speed
        peak = min(decel, math.sqrt(speed * jerk))
        ramp_s = peak / jerk
        hold_s = speed / peak - ramp_s if peak > 0.0 else 0.0
        self._phases = ((ramp_s, -jerk), (hold_s, 0.0), (ramp_s, jerk))
        self.duration_s = 2.0 * ramp_s + hold_s

    def at(self, t: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """Position (m), velocity (m/s) and acceleration (m/s^2), north and east, at ``t`` s
        after the start (the end point from ``duration_s`` on)."""
        x, v, a = 0.0, self._speed, 0.0
        left = max(0.0, min(t, self.duration_s))
        for length, jerk in self._phases:
            tau = min(length, left)
            x += v * tau + a * tau * tau / 2.0 + jerk * tau**3 / 6.0
            v += a * tau + jerk * tau * tau / 2.0
            a += jerk * tau
            left -= tau
        (un, ue), (n0, e0) = self._unit, self.start_ne
        return (n0 + un * x, e0 + ue * x), (un * v, ue * v), (un * a, ue * a)


class Guided(FlightMode):
    """Fly the GCS's targets: position, velocity (3 s timeout) and yaw."""

    number = CopterMode.GUIDED
    allows_arming = True
    requires_position = True
    is_autopilot = True

    def __init__(self) -> None:
        super().__init__()
        self.target: Setpoint | None = None
        self.velocity_since_s = 0.0

    def enter(self, ap: ModeHost) -> None:
        super().enter(ap)
        self.target = None

    def set_target(self, ap: ModeHost, target: Setpoint) -> None:
        self.target = target
        self.velocity_since_s = ap.time_s

    def run(self, ap: ModeHost) -> Setpoint | None:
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
    is_autopilot = True

    def run(self, ap: ModeHost) -> Setpoint | None:
        if ap.landed:
            return None
        # A target below the ground: the descent rate limit does the landing.
        return Setpoint.hold((self.hold_ned[0], self.hold_ned[1], 1.0), self.hold_yaw)


class Rtl(FlightMode):
    """Climb to RTL_ALT, fly home at that altitude, land."""

    number = CopterMode.RTL
    needs_flying = True
    requires_position = True
    is_autopilot = True
    landing_text = "RTL: home reached, landing"

    def enter(self, ap: ModeHost) -> None:
        super().enter(ap)
        rtl_alt = ap.params["RTL_ALT"] / 100.0
        self.return_d = min(ap.position_ned[2], ap.home_ned[2] - rtl_alt)
        self.phase = "climb"

    def run(self, ap: ModeHost) -> Setpoint | None:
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
                ap.announce(6, self.landing_text)
            return Setpoint.hold((hn, he, self.return_d), self.hold_yaw)
        return Setpoint.hold((hn, he, 1.0), self.hold_yaw)

    @property
    def landing(self) -> bool:
        return self.phase == "land"


MODES: dict[CopterMode, type[FlightMode]] = {
    cls.number: cls for cls in (Stabilize, AltHold, Loiter, Brake, Guided, Land, Rtl)
}
