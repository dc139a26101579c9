"""The quadrotor plant: the full 12-state Newton-Euler model (2.22) and its integrator.

State, in SI units and the NED world frame (x north, y east, z down; ERRATA.md "Frames")::

    (n, e, d, vn, ve, vd, phi, theta, psi, p, q, r)

position (m) and velocity (m/s) in NED, ZYX Euler angles roll, pitch, yaw (rad), and the
body rates p, q, r (rad/s). The translational part is written with the inertial velocity,
as the thesis does in (2.23)/(2.27): ``m v_dot = m g e_z - U1 R e_3 + f_w``. That is (2.22)
expressed in the world frame (the body velocities u, v, w of (2.22) are ``R^T v``); it needs
no Coriolis terms and is cheaper to integrate. The rotational part keeps the body rates and
the Euler-rate kinematics of (2.7)/(2.22), with the row order fixed per ERRATA.md (2.29), and
Euler's equation (2.13) for a diagonal inertia. Rotor gyroscopic moments (2.17) are
neglected as in the thesis. Euler angles are singular at pitch = +-90 deg; the controller's
tilt limit keeps the vehicle far from it.

Everything here is plain floats and the math module: a numpy call on a 3-vector costs more
than the arithmetic it does (see benchmarks/physics.py), and the integrator is written out by
hand because generic tuple arithmetic costs several times the model itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from math import cos, sin

from sitl.mixer import inputs_from_rotor_speeds
from sitl.vehicle_params import GRAVITY, QuadrotorParams

__all__ = ["STATE_NAMES", "Plant", "Wrench", "derivative", "rk4_step"]

STATE_NAMES = ("n", "e", "d", "vn", "ve", "vd", "roll", "pitch", "yaw", "p", "q", "r")

State = tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Wrench:
    """External force and torque acting on the vehicle (f_w and tau_w of (2.15)/(2.16)).

    Forces are in the NED world frame (a gust pushes the same way whatever the attitude),
    torques in the body frame, N and N m.
    """

    fn: float = 0.0
    fe: float = 0.0
    fd: float = 0.0
    tx: float = 0.0
    ty: float = 0.0
    tz: float = 0.0


NO_WRENCH = Wrench()


def _rates(
    phi: float, theta: float, psi: float, p: float, q: float, r: float, k: tuple[float, ...]
) -> tuple[float, ...]:
    """The accelerations and angular rates of (2.22)-(2.24) at one attitude and body rate.

    Returns ``(vn_dot, ve_dot, vd_dot, phi_dot, theta_dot, psi_dot, p_dot, q_dot, r_dot)``;
    position and velocity do not enter them (the position's rate is the velocity itself).
    ``k`` packs what stays constant over a step (see :func:`_step_constants`)."""
    thrust_per_mass, fn_m, fe_m, fd_m, a_p, b_p, a_q, b_q, a_r, b_r = k
    sphi = sin(phi)
    cphi = cos(phi)
    sth = sin(theta)
    cth = cos(theta)
    spsi = sin(psi)
    cpsi = cos(psi)
    cphi_sth = cphi * sth
    qs_rc = q * sphi + r * cphi
    # Third column of the ZYX rotation matrix (2.4): the body z axis in NED.
    return (
        fn_m - thrust_per_mass * (cphi_sth * cpsi + sphi * spsi),
        fe_m - thrust_per_mass * (cphi_sth * spsi - sphi * cpsi),
        fd_m - thrust_per_mass * (cphi * cth),
        p + qs_rc * sth / cth,
        q * cphi - r * sphi,
        qs_rc / cth,
        a_p * q * r + b_p,
        a_q * p * r + b_q,
        a_r * p * q + b_r,
    )


def _step_constants(
    params: QuadrotorParams, u: tuple[float, float, float, float], w: Wrench
) -> tuple[float, ...]:
    m, ix, iy, iz = params.mass_kg, params.ixx, params.iyy, params.izz
    return (
        u[0] / m,
        w.fn / m,
        w.fe / m,
        GRAVITY + w.fd / m,
        (iy - iz) / ix,
        (u[1] + w.tx) / ix,
        (iz - ix) / iy,
        (u[2] + w.ty) / iy,
        (ix - iy) / iz,
        (u[3] + w.tz) / iz,
    )


def derivative(
    s: State, params: QuadrotorParams, u: tuple[float, float, float, float], w: Wrench
) -> State:
    """Time derivative of the state: eqs. (2.22)-(2.24), NED, with ERRATA.md (2.29) applied.

    ``n_dot = v``; ``v_dot = g e_z - (U1/m) R e_3 + f_w/m``; Euler rates from body rates by
    (2.7); ``p_dot = ((Iy - Iz) q r + U2 + tau_wx)/Ix`` and its two siblings.

    Parameters
    ----------
    s : the state (see module docstring).
    params : the airframe.
    u : (U1, U2, U3, U4) of (2.26): total thrust N, body torques N m.
    w : external force (NED) and torque (body).

    Returns
    -------
    The derivative of each state component, same order and units per second.
    """
    return (*s[3:6], *_rates(*s[6:], _step_constants(params, u, w)))


def rk4_step(
    s: State, dt: float, params: QuadrotorParams, u: tuple[float, float, float, float], w: Wrench
) -> State:
    """One classical fourth-order Runge-Kutta step of :func:`derivative` with u, w held."""
    return _rk4(s, dt, _step_constants(params, u, w))


def _rk4(s: State, dt: float, k: tuple[float, ...]) -> State:
    """Classical RK4 of (2.22)-(2.24) over ``dt`` with the step constants ``k``, written out.

    The stages evaluate only :func:`_rates` (attitude and body rates in, accelerations and
    angular rates out; stage 1's are a1..a9, stage 2's b1..b9, then c, f). The position's
    stage rates are the velocity's stage values, so with k1, k2, k3 the accelerations of the
    first three stages its RK4 update ``dt/6 (v + 2 (v + h k1) + 2 (v + h k2) + (v + dt k3))``
    folds to ``dt v + dt^2/6 (k1 + k2 + k3)`` (h = dt/2): the same sum in fewer operations,
    equal to the unfolded form to rounding (tests/test_dynamics_reference.py).
    """
    n, e, d, vn, ve, vd, phi, th, psi, p, q, r = s
    h = 0.5 * dt
    a1, a2, a3, a4, a5, a6, a7, a8, a9 = _rates(phi, th, psi, p, q, r, k)
    b1, b2, b3, b4, b5, b6, b7, b8, b9 = _rates(
        phi + h * a4, th + h * a5, psi + h * a6, p + h * a7, q + h * a8, r + h * a9, k
    )
    c1, c2, c3, c4, c5, c6, c7, c8, c9 = _rates(
        phi + h * b4, th + h * b5, psi + h * b6, p + h * b7, q + h * b8, r + h * b9, k
    )
    f1, f2, f3, f4, f5, f6, f7, f8, f9 = _rates(
        phi + dt * c4, th + dt * c5, psi + dt * c6, p + dt * c7, q + dt * c8, r + dt * c9, k
    )
    w6 = dt / 6.0
    dd = dt * w6
    return (
        n + dt * vn + dd * (a1 + b1 + c1),
        e + dt * ve + dd * (a2 + b2 + c2),
        d + dt * vd + dd * (a3 + b3 + c3),
        vn + w6 * (a1 + 2.0 * (b1 + c1) + f1),
        ve + w6 * (a2 + 2.0 * (b2 + c2) + f2),
        vd + w6 * (a3 + 2.0 * (b3 + c3) + f3),
        phi + w6 * (a4 + 2.0 * (b4 + c4) + f4),
        th + w6 * (a5 + 2.0 * (b5 + c5) + f5),
        psi + w6 * (a6 + 2.0 * (b6 + c6) + f6),
        p + w6 * (a7 + 2.0 * (b7 + c7) + f7),
        q + w6 * (a8 + 2.0 * (b8 + c8) + f8),
        r + w6 * (a9 + 2.0 * (b9 + c9) + f9),
    )


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(slots=True)
class Plant:
    """One quadrotor in sim time: rotors, rigid body, ground.

    ``step`` advances by ``dt`` with the rotor-speed command held (zero-order hold, as a
    flight controller's ESC output is). With ``motor_time_constant_s`` > 0 each rotor
    follows its command through a first-order lag, updated exactly once per step.

    Ground: the plane d = 0. A vehicle touching it with less thrust than weight rests on it
    (position clamped, velocity and roll/pitch/rates zeroed, yaw kept) instead of falling
    through; more thrust than weight lifts it off.

    Cost: the inputs (clamped speeds, U of (2.26), the step constants) are worked out again
    only when the command, the wrench or ``dt`` changes (compared by value), and a vehicle at
    rest on the ground under equal rotor speeds, no external force and less thrust than weight
    is left as it is, which is exactly what integrating and resting it again would give.
    """

    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    state: State = (0.0,) * 12
    rotor_speeds: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    time_s: float = 0.0
    ground: bool = True
    _command: tuple[float, ...] | None = field(default=None, init=False, repr=False)
    _wrench: Wrench | None = field(default=None, init=False, repr=False)
    _dt: float = field(default=0.0, init=False, repr=False)
    _k: tuple[float, ...] = field(default=(), init=False, repr=False)
    _thrust: float = field(default=0.0, init=False, repr=False)
    _stays_at_rest: bool = field(default=False, init=False, repr=False)
    _resting: State | None = field(default=None, init=False, repr=False)

    def step(self, dt: float, rotor_command: tuple[float, ...], wrench: Wrench = NO_WRENCH) -> None:
        """Advance sim time by ``dt`` seconds.

        Parameters
        ----------
        dt : step, s (1e-3 by default in the vehicle).
        rotor_command : four commanded rotor speeds, rad/s; clamped to [0, rotor_speed_max].
        wrench : external disturbance during the step.
        """
        if (
            rotor_command != self._command
            or (wrench is not self._wrench and wrench != self._wrench)
            or dt != self._dt
            or self.params.motor_time_constant_s > 0.0
        ):
            self._set_inputs(dt, rotor_command, wrench)
        s = self.state
        if s is self._resting and self._stays_at_rest:
            self.time_s += dt
            return
        s = _rk4(s, dt, self._k)
        if self.ground and s[2] >= 0.0:
            s = self._rest_on_ground(s, self._thrust, wrench)
        if not -math.pi <= s[8] < math.pi:
            s = (*s[:8], _wrap_pi(s[8]), *s[9:])
        self.state = s
        self.time_s += dt

    def _set_inputs(self, dt: float, rotor_command: tuple[float, ...], wrench: Wrench) -> None:
        params = self.params
        top = params.rotor_speed_max
        w1, w2, w3, w4 = rotor_command
        cmd = (min(max(w1, 0.0), top), min(max(w2, 0.0), top), min(max(w3, 0.0), top),
               min(max(w4, 0.0), top))  # fmt: skip
        tau = params.motor_time_constant_s
        if tau > 0.0:
            alpha = math.exp(-dt / tau)
            cmd = tuple(c + (w - c) * alpha for c, w in zip(cmd, self.rotor_speeds, strict=True))
        self.rotor_speeds = cmd
        u = inputs_from_rotor_speeds(params, *cmd)
        k = _step_constants(params, u, wrench)
        self._command, self._wrench, self._dt = tuple(rotor_command), wrench, dt
        self._k, self._thrust = k, u[0]
        # At rest (level, still) with no torque, no horizontal force and thrust not above
        # weight, every stage of _rk4 has zero rates and the ground takes the vehicle back.
        self._stays_at_rest = (
            k[1] == k[2] == k[5] == k[7] == k[9] == 0.0
            and k[0] <= k[3]
            and u[0] <= params.mass_kg * GRAVITY + wrench.fd
        )

    def _rest_on_ground(self, s: State, thrust: float, wrench: Wrench) -> State:
        phi, theta = s[6], s[7]
        lift = thrust * math.cos(phi) * math.cos(theta)
        weight = self.params.mass_kg * GRAVITY + wrench.fd
        if lift > weight and s[5] < 0.0:
            return s
        rest = (s[0], s[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, s[8], 0.0, 0.0, 0.0)
        self._resting = rest
        return rest

    @property
    def resting(self) -> bool:
        """The state is the rest state the ground last gave (nothing has moved it since)."""
        return self.state is self._resting

    def load(
        self,
        state: State,
        time_s: float,
        rotor_speeds: tuple[float, float, float, float],
        resting: bool,
    ) -> None:
        """Take a state flown elsewhere (sitl/_flight.c): the inputs are worked out afresh at
        the next :meth:`step`, which gives what they were (they depend on the command alone
        while there is no motor lag)."""
        self.state, self.time_s, self.rotor_speeds = state, time_s, rotor_speeds
        self._resting = state if resting else None
        self._command = None

    @property
    def on_ground(self) -> bool:
        """True while the vehicle rests on the ground plane."""
        return self.ground and self.state[2] >= 0.0 and self.state[5] == 0.0
