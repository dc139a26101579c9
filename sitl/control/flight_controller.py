"""The cascade flight controller of thesis section 2.7 (Fig. 2.8).

Outer loop: PD position control (2.42)/(2.44) gives the roll and pitch the vehicle must
hold. Inner loop: synergetic control (2.45)-(2.47) of altitude and attitude. Mixer: (2.48),
corrected. See :mod:`sitl.control.synergetic` for the re-derived inner law and
:mod:`sitl.control.shaping` for why references are shaped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sitl.control.gains import ControllerGains
from sitl.control.setpoint import Setpoint
from sitl.control.shaping import KinematicShaper
from sitl.control.synergetic import SynergeticChannel
from sitl.mixer import MixerResult, mix
from sitl.vehicle_params import GRAVITY, QuadrotorParams

__all__ = ["ControlOutput", "FlightController", "euler_rates"]

_TILT_SHAPER_GAIN = 20.0  # 1/s: the roll/pitch references close the last bit in ~50 ms
_SHAPER_GAIN = 3.0  # 1/s: altitude and yaw references


def _unit_clamp(x: float) -> float:
    """x clamped to [-1, 1] (for asin), NaN passed through as min(max()) would."""
    return 1.0 if x > 1.0 else -1.0 if x < -1.0 else x


def euler_rates(
    phi: float, theta: float, p: float, q: float, r: float
) -> tuple[float, float, float]:
    """(phi_dot, theta_dot, psi_dot) from body rates: eq. (2.7), first row per ERRATA.md."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth = math.cos(theta)
    qs_rc = q * sphi + r * cphi
    return p + qs_rc * math.tan(theta), q * cphi - r * sphi, qs_rc / cth


@dataclass(slots=True)
class ControlOutput:
    """One controller update's result (read-only by convention; not frozen, which would cost
    the 500 Hz update an ``object.__setattr__`` per field).

    Attributes
    ----------
    mixer : rotor speeds (rad/s), delivered inputs U1..U4 and the saturation flag.
    attitude_ref_rad : the shaped (roll, pitch, yaw) the inner loop tracked.
    position_ref_ned : the reference position used (altitude shaped, north/east as set).
    macro : the macro-variables (Psi1..Psi4) of (2.45) for z, phi, theta, psi.
    """

    mixer: MixerResult
    attitude_ref_rad: tuple[float, float, float]
    position_ref_ned: tuple[float, float, float]
    macro: tuple[float, float, float, float]

    @property
    def lyapunov(self) -> float:
        """V of (2.49): half the sum of the squared macro-variables."""
        return 0.5 * sum(m * m for m in self.macro)


class FlightController:
    """Synergetic altitude/attitude and PD position control of one quadrotor.

    Call :meth:`update` once per controller period (``1 / gains.rate_hz`` of sim time).
    Gains can be replaced at any time (:attr:`gains`); integrator states survive.
    """

    def __init__(self, params: QuadrotorParams, gains: ControllerGains | None = None) -> None:
        self.params = params
        g = gains or ControllerGains()
        self._z = SynergeticChannel(g.lambda_z, g.k_z, g.eta_z)
        self._phi = SynergeticChannel(g.lambda_phi, g.k_phi, g.eta_phi)
        self._theta = SynergeticChannel(g.lambda_theta, g.k_theta, g.eta_theta)
        self._psi = SynergeticChannel(g.lambda_psi, g.k_psi, g.eta_psi, wrap=True)
        self._z_ref = KinematicShaper(g.speed_down_max, g.speed_up_max, g.accel_z_max)
        self._roll_ref = KinematicShaper(
            g.tilt_rate_max, g.tilt_rate_max, g.tilt_accel_max, _TILT_SHAPER_GAIN
        )
        self._pitch_ref = KinematicShaper(
            g.tilt_rate_max, g.tilt_rate_max, g.tilt_accel_max, _TILT_SHAPER_GAIN
        )
        self._yaw_ref = KinematicShaper(
            g.yaw_rate_max, g.yaw_rate_max, g.yaw_accel_max, _SHAPER_GAIN, wrap=True
        )
        self._gains = g
        self._set_tilt_limits(g)
        self._integral_ne = [0.0, 0.0]
        self._saturated = False
        self._initialised = False

    def _set_tilt_limits(self, g: ControllerGains) -> None:
        self._tan_tilt_max = math.tan(g.tilt_max_rad)
        self._tilt_cos_floor = math.cos(g.tilt_max_rad) * 0.5

    @property
    def gains(self) -> ControllerGains:
        """The settings in force."""
        return self._gains

    @gains.setter
    def gains(self, g: ControllerGains) -> None:
        for chan, lam, k, eta in (
            (self._z, g.lambda_z, g.k_z, g.eta_z),
            (self._phi, g.lambda_phi, g.k_phi, g.eta_phi),
            (self._theta, g.lambda_theta, g.k_theta, g.eta_theta),
            (self._psi, g.lambda_psi, g.k_psi, g.eta_psi),
        ):
            chan.lam, chan.k, chan.eta = lam, k, eta
        self._z_ref.speed_pos_max, self._z_ref.speed_neg_max = g.speed_down_max, g.speed_up_max
        self._z_ref.accel_max = g.accel_z_max
        for shaper in (self._roll_ref, self._pitch_ref):
            shaper.speed_pos_max = shaper.speed_neg_max = g.tilt_rate_max
            shaper.accel_max = g.tilt_accel_max
        self._yaw_ref.speed_pos_max = self._yaw_ref.speed_neg_max = g.yaw_rate_max
        self._yaw_ref.accel_max = g.yaw_accel_max
        self._gains = g
        self._set_tilt_limits(g)

    @property
    def period_s(self) -> float:
        """Controller period, s of sim time."""
        return 1.0 / self._gains.rate_hz

    def stop(self) -> None:
        """The motors are stopped: start afresh from the vehicle's state at the next update."""
        self._initialised = False

    def reset(self, state: tuple[float, ...]) -> None:
        """Start afresh from the vehicle's state: references at the vehicle, integrators 0."""
        phi, theta, psi = state[6], state[7], state[8]
        self._z_ref.reset(state[2], state[5])
        self._roll_ref.reset(phi)
        self._pitch_ref.reset(theta)
        self._yaw_ref.reset(psi)
        for chan in (self._z, self._phi, self._theta, self._psi):
            chan.reset()
        self._integral_ne = [0.0, 0.0]
        self._saturated = False
        self._initialised = True

    def kernel_constants(self) -> tuple[float, ...]:
        """Every setting :meth:`update` reads, in the order of sitl/_flight.c's ``SP_CTRL_DT``
        onward: the period, the PD gains and limits, the tilt limits, the channels' lambda, k
        and eta, and each shaper's speed limits, acceleration and gain (z, roll, pitch, yaw)."""
        g = self._gains
        channels = (self._z, self._phi, self._theta, self._psi)
        shapers = (self._z_ref, self._roll_ref, self._pitch_ref, self._yaw_ref)
        return (
            1.0 / g.rate_hz, g.kp, g.kd, g.ki, g.i_accel_max, g.speed_xy_max,
            self._tan_tilt_max, self._tilt_cos_floor,
            *(c.lam for c in channels), *(c.k for c in channels), *(c.eta for c in channels),
            *(x for s in shapers for x in (s.speed_pos_max, s.speed_neg_max, s.accel_max, s.gain)),
        )  # fmt: skip

    def state_vector(self) -> tuple[float, ...]:
        """The controller's state as sitl/_flight.c holds it (``ST_SHAPER`` to
        ``ST_INITIALISED``): each shaper's position, speed and acceleration, the channels'
        gamma, then psi, the north and east integrals, saturated and initialised (as 0 or 1)."""
        channels = (self._z, self._phi, self._theta, self._psi)
        shapers = (self._z_ref, self._roll_ref, self._pitch_ref, self._yaw_ref)
        return (
            *(x for s in shapers for x in (s.position, s.speed, s.accel)),
            *(c.gamma for c in channels), *(c.psi for c in channels), *self._integral_ne,
            float(self._saturated), float(self._initialised),
        )  # fmt: skip

    def load_state_vector(self, v: Sequence[float]) -> None:
        """Take back a state written by sitl/_flight.c (the layout of :meth:`state_vector`)."""
        for i, s in enumerate((self._z_ref, self._roll_ref, self._pitch_ref, self._yaw_ref)):
            s.position, s.speed, s.accel = v[3 * i], v[3 * i + 1], v[3 * i + 2]
        for i, c in enumerate((self._z, self._phi, self._theta, self._psi)):
            c.gamma, c.psi = v[12 + i], v[16 + i]
        self._integral_ne = [v[20], v[21]]
        self._saturated, self._initialised = v[22] != 0.0, v[23] != 0.0

    def update(
        self, state: tuple[float, ...], setpoint: Setpoint, landed: bool = False
    ) -> ControlOutput:
        """One controller period.

        Parameters
        ----------
        state : the 12-state vector of :mod:`sitl.dynamics` (NED, SI).
        setpoint : what to fly to.
        landed : the vehicle rests on the ground; integrators are held (no wind-up).

        Returns
        -------
        The rotor speeds to command and what the controller saw (see :class:`ControlOutput`).
        """
        if not self._initialised:
            self.reset(state)
        g = self._gains
        dt = 1.0 / g.rate_hz
        n, e, d, vn, ve, vd, phi, theta, psi, p, q, r = state
        phi_dot, theta_dot, psi_dot = euler_rates(phi, theta, p, q, r)
        integrate = not (self._saturated or landed)
        pos, vel = setpoint.position_ned, setpoint.velocity_ned

        # Altitude: synergetic channel z, rows (2.38)/(2.47) of U1.
        self._z_ref.update(dt, pos[2] if pos else None, vel[2] if vel else 0.0)
        zr = self._z_ref
        a_down = self._z.acceleration(d, vd, zr.position, zr.speed, zr.accel, dt, integrate)
        lift_per_mass = max(GRAVITY - a_down, 0.0)

        # Position: PD (2.42)/(2.44), generalised to any yaw and tilt-limited (ERRATA.md).
        a_n, a_e = self._horizontal_accel(n, e, vn, ve, pos, vel, dt, integrate)
        a_h_max = lift_per_mass * self._tan_tilt_max
        a_h = math.hypot(a_n, a_e)
        if a_h > a_h_max:
            scale = a_h_max / a_h
            a_n, a_e = a_n * scale, a_e * scale
        spsi, cpsi = math.sin(psi), math.cos(psi)
        a_fwd = cpsi * a_n + spsi * a_e
        a_right = -spsi * a_n + cpsi * a_e
        thrust_per_mass = math.hypot(a_fwd, a_right, lift_per_mass) or 1e-9
        phi_des = math.asin(_unit_clamp(a_right / thrust_per_mass))
        theta_des = math.asin(_unit_clamp(-a_fwd / (thrust_per_mass * math.cos(phi_des))))

        # Attitude: synergetic channels phi, theta, psi on shaped references.
        self._roll_ref.update(dt, phi_des)
        self._pitch_ref.update(dt, theta_des)
        if setpoint.yaw_rad is not None:
            self._yaw_ref.update(dt, setpoint.yaw_rad, setpoint.yaw_rate_rad_s or 0.0)
        elif setpoint.yaw_rate_rad_s is not None:
            self._yaw_ref.update(dt, None, setpoint.yaw_rate_rad_s)
        else:
            self._yaw_ref.update(dt, self._yaw_ref.position)
        rr, pr, yr = self._roll_ref, self._pitch_ref, self._yaw_ref
        a_phi = self._phi.acceleration(phi, phi_dot, rr.position, rr.speed, rr.accel, dt, integrate)
        a_theta = self._theta.acceleration(
            theta, theta_dot, pr.position, pr.speed, pr.accel, dt, integrate
        )
        a_psi = self._psi.acceleration(psi, psi_dot, yr.position, yr.speed, yr.accel, dt, integrate)

        # Inputs from the simplified model (2.25): each channel's row solved for its U.
        prm = self.params
        tilt_cos = max(math.cos(phi) * math.cos(theta), self._tilt_cos_floor)
        u1 = prm.mass_kg * lift_per_mass / tilt_cos
        u2 = prm.ixx * a_phi - (prm.iyy - prm.izz) * theta_dot * psi_dot
        u3 = prm.iyy * a_theta - (prm.izz - prm.ixx) * phi_dot * psi_dot
        u4 = prm.izz * a_psi - (prm.ixx - prm.iyy) * phi_dot * theta_dot
        result = mix(prm, u1, u2, u3, u4, prm.rotor_speed_min_armed)
        self._saturated = result.saturated
        return ControlOutput(
            result,
            (rr.position, pr.position, yr.position),
            (pos[0] if pos else n, pos[1] if pos else e, zr.position),
            (self._z.psi, self._phi.psi, self._theta.psi, self._psi.psi),
        )

    def _horizontal_accel(
        self,
        n: float,
        e: float,
        vn: float,
        ve: float,
        pos: tuple[float, float, float] | None,
        vel: tuple[float, float, float] | None,
        dt: float,
        integrate: bool,
    ) -> tuple[float, float]:
        """Desired north/east acceleration (m/s^2): ``kp e + kd (v_ff - v) + ki int(e)``."""
        g = self._gains
        vn_ff, ve_ff = (vel[0], vel[1]) if vel else (0.0, 0.0)
        if pos is None:
            self._integral_ne = [0.0, 0.0]
            return g.kd * (vn_ff - vn), g.kd * (ve_ff - ve)
        en, ee = pos[0] - n, pos[1] - e
        leash = g.speed_xy_max * g.kd / g.kp
        dist = math.hypot(en, ee)
        if dist > leash:
            en, ee = en * leash / dist, ee * leash / dist
        a_n = g.kp * en + g.kd * (vn_ff - vn)
        a_e = g.kp * ee + g.kd * (ve_ff - ve)
        if g.ki > 0.0:
            if integrate:
                self._integral_ne[0] += en * dt
                self._integral_ne[1] += ee * dt
            limit = g.i_accel_max / g.ki
            for i in (0, 1):
                self._integral_ne[i] = min(max(self._integral_ne[i], -limit), limit)
            a_n += g.ki * self._integral_ne[0]
            a_e += g.ki * self._integral_ne[1]
        return a_n, a_e
