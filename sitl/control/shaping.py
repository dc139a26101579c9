"""A one-axis kinematic reference shaper: speed- and acceleration-limited set-point paths.

The synergetic gains of Table 4.3 (k_z = 50 1/s, k_phi = 25 1/s) ask for accelerations far
beyond what rotors can give when handed a raw step (20 m of altitude at once would demand
some 8,000 m/s^2). The thesis simulates unbounded thrust, so it never sees this; on a real
airframe the rotors saturate and the response overshoots badly. Like ArduPilot's position
and attitude controllers, we therefore move the reference toward the set point along a
path the vehicle can follow, and hand the synergetic law the reference's position, speed
and acceleration (feed-forward). The law then stays in its unsaturated, linear region,
where the thesis' analysis holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["KinematicShaper", "sqrt_controller"]


def sqrt_controller(error: float, gain: float, accel_max: float) -> float:
    """Speed toward a target ``error`` away that can still stop in time at ``accel_max``.

    Linear (``gain * error``) close in and ``sqrt(2 a |error|)`` far out, joined where both
    have the same slope, so the path has no kink.
    """
    linear_zone = accel_max / (gain * gain)
    if abs(error) <= linear_zone:
        return gain * error
    return math.copysign(math.sqrt(2.0 * accel_max * (abs(error) - 0.5 * linear_zone)), error)


@dataclass(slots=True)
class KinematicShaper:
    """Reference (position, speed, acceleration) on one axis.

    Attributes
    ----------
    speed_pos_max, speed_neg_max : largest speed toward + and toward -, units/s.
    accel_max : largest acceleration, units/s^2.
    gain : the linear zone's gain of :func:`sqrt_controller`, 1/s.
    wrap : wrap the position error to [-pi, pi) (for yaw).
    """

    speed_pos_max: float
    speed_neg_max: float
    accel_max: float
    gain: float = 3.0
    wrap: bool = False
    position: float = 0.0
    speed: float = 0.0
    accel: float = 0.0

    def reset(self, position: float, speed: float = 0.0) -> None:
        """Put the reference at the vehicle's current position and speed."""
        self.position, self.speed, self.accel = position, speed, 0.0

    def update(self, dt: float, target: float | None, speed_ff: float = 0.0) -> None:
        """Advance by ``dt``.

        Parameters
        ----------
        dt : time step, s.
        target : position to go to, or None to follow ``speed_ff`` alone.
        speed_ff : feed-forward speed (the target's own speed), units/s.
        """
        wanted = speed_ff
        if target is not None:
            error = target - self.position
            if self.wrap:
                error = (error + math.pi) % (2.0 * math.pi) - math.pi
            wanted += sqrt_controller(error, self.gain, self.accel_max)
        # Clamps written as comparisons: min()/max() calls cost more than the rest of the
        # update (same results, NaN included).
        if wanted > self.speed_pos_max:
            wanted = self.speed_pos_max
        elif wanted < -self.speed_neg_max:
            wanted = -self.speed_neg_max
        # Speed follows its wish through a first-order loop of gain 4 * gain (critically
        # damped with the position loop), so the acceleration changes smoothly.
        accel = 4.0 * self.gain * (wanted - self.speed)
        accel_max = self.accel_max
        if accel > accel_max:
            accel = accel_max
        elif accel < -accel_max:
            accel = -accel_max
        self.accel = accel
        self.speed += accel * dt
        self.position += self.speed * dt
        if self.wrap:
            self.position = (self.position + math.pi) % (2.0 * math.pi) - math.pi
