"""Rotor mixing: between rotor speeds and the control inputs U of (2.26).

Rotor numbering and geometry. The thesis' matrix (2.26) is used exactly as printed:

    U1 = b (W1 + W2 + W3 + W4)        W_i = Omega_i^2
    U2 = b l (W4 - W2)                roll torque
    U3 = b l (W3 - W1)                pitch torque
    U4 = d (W2 + W4 - W1 - W3)        yaw torque

In the NED body frame (x forward, y right, z down) with thrust along -z, that matrix holds
for rotor 3 forward, rotor 1 aft, rotor 2 right and rotor 4 left, rotors 1 and 3 spinning
clockwise seen from above and 2 and 4 anticlockwise. The thesis' Fig. 2.2 draws the mirror
image because it is drawn with z up; only the matrix matters to the simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import isfinite, sqrt

from sitl.vehicle_params import QuadrotorParams

__all__ = ["MixerResult", "inputs_from_rotor_speeds", "mix"]


@dataclass(slots=True)
class MixerResult:
    """What the mixer could deliver (read-only by convention; not frozen, which would make
    every one of the controller's 500 Hz updates build it through ``object.__setattr__``).

    Attributes
    ----------
    rotor_speeds : (Omega_1..Omega_4) in rad/s, inside the rotor limits.
    inputs : the (U1, U2, U3, U4) those speeds produce, N and N m; equal to the request
        unless ``saturated``.
    saturated : True when the request could not be met within the rotor limits.
    """

    rotor_speeds: tuple[float, float, float, float]
    inputs: tuple[float, float, float, float]
    saturated: bool


def inputs_from_rotor_speeds(
    params: QuadrotorParams, w1: float, w2: float, w3: float, w4: float
) -> tuple[float, float, float, float]:
    """Control inputs (U1..U4) from rotor speeds in rad/s: eq. (2.19)/(2.26)."""
    b, d, bl = params.thrust_factor, params.drag_factor, params.thrust_factor * params.arm_length_m
    s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
    return (b * (s1 + s2 + s3 + s4), bl * (s4 - s2), bl * (s3 - s1), d * (s2 + s4 - s1 - s3))


def mix(
    params: QuadrotorParams, u1: float, u2: float, u3: float, u4: float, min_speed: float = 0.0
) -> MixerResult:
    """Rotor speeds for the requested inputs: the inverse (2.48), corrected per ERRATA.md.

    Inverting (2.26) gives
    ``W1 = U1/4b - U3/2bl - U4/4d``, ``W2 = U1/4b - U2/2bl + U4/4d``,
    ``W3 = U1/4b + U3/2bl - U4/4d``, ``W4 = U1/4b + U2/2bl + U4/4d``
    (the thesis prints the U3 term twice in W4).

    Squared speeds outside ``[min_speed^2, rotor_speed_max^2]`` are brought back in the way a
    flight controller's mixer does: the collective thrust is shifted so the roll and pitch
    torques fit, the yaw torque (the least important axis) gets whatever headroom is left,
    and only then are the remaining speeds clamped. ``saturated`` tells the
    controller to stop integrating (no wind-up).

    Parameters
    ----------
    params : the airframe.
    u1 : total thrust request, N.
    u2, u3, u4 : roll, pitch and yaw torque requests, N m (body frame, NED).
    min_speed : lowest rotor speed allowed, rad/s (idle speed when armed).
    """
    lo = min_speed * min_speed
    hi = params.rotor_speed_max * params.rotor_speed_max
    b4 = 4.0 * params.thrust_factor
    bl2 = 2.0 * params.thrust_factor * params.arm_length_m
    d4 = 4.0 * params.drag_factor
    if not (isfinite(u1) and isfinite(u2) and isfinite(u3) and isfinite(u4)):
        raise ValueError(f"mixer input is not finite: {(u1, u2, u3, u4)!r}")
    collective = u1 / b4
    roll = u2 / bl2
    pitch = u3 / bl2
    yaw = u4 / d4
    x1, x2 = collective - pitch - yaw, collective - roll + yaw
    x3, x4 = collective + pitch - yaw, collective + roll + yaw
    if lo <= min(x1, x2, x3, x4) and max(x1, x2, x3, x4) <= hi:
        return MixerResult((sqrt(x1), sqrt(x2), sqrt(x3), sqrt(x4)), (u1, u2, u3, u4), False)
    # Roll and pitch alone: shift the collective so that they fit inside the limits.
    top = hi - (collective + max(abs(roll), abs(pitch)))
    bottom = (collective - max(abs(roll), abs(pitch))) - lo
    if top < 0.0 < bottom or bottom < 0.0 < top:
        collective += max(top, -bottom) if top < 0.0 else min(-bottom, top)
    base = (collective - pitch, collective - roll, collective + pitch, collective + roll)
    # Yaw: as much as every rotor's headroom allows (W2, W4 get +yaw, W1, W3 get -yaw).
    if yaw > 0.0:
        room = min(hi - max(base[1], base[3]), min(base[0], base[2]) - lo)
    else:
        room = min(min(base[1], base[3]) - lo, hi - max(base[0], base[2]))
    if abs(yaw) > room:
        yaw = math.copysign(max(room, 0.0), yaw)
    squares = (base[0] - yaw, base[1] + yaw, base[2] - yaw, base[3] + yaw)
    speeds = tuple(sqrt(min(max(x, lo), hi)) for x in squares)
    return MixerResult(speeds, inputs_from_rotor_speeds(params, *speeds), True)
