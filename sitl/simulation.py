"""Offline flight of one vehicle: plant, controller and disturbances in one sim-time loop.

No networking. This is what ``plumefleet simulate`` runs, what the control tests fly and
what benchmarks/physics.py times; the SITL process steps the same :class:`Simulation`.
"""

from __future__ import annotations

import math
import os
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

from sitl.control import ControllerGains, ControlOutput, FlightController, Setpoint
from sitl.dynamics import NO_WRENCH, STATE_NAMES, Plant
from sitl.environment.disturbance import Disturbance, total_wrench
from sitl.mixer import MixerResult
from sitl.vehicle_params import GRAVITY, QuadrotorParams

try:  # the compiled batch (sitl/_flight.c, built by pip install); PLUMEFLEET_NATIVE=0 skips it
    from sitl import _flight
except ImportError:  # a source tree that was never built: the Python modules fly alone
    _flight = None
if os.environ.get("PLUMEFLEET_NATIVE") == "0":
    _flight = None

NATIVE = _flight is not None
"""True when :meth:`Simulation.advance` flies its batches in compiled code."""

_NO_OUTPUT = (0.0,) * 19  # a last controller output not yet made (sitl/_flight.c ST_OUT_*)

__all__ = ["CSV_COLUMNS", "Sample", "Simulation"]

CSV_COLUMNS = (
    "t",
    *STATE_NAMES[:9],
    "p",
    "q",
    "r",
    "w1",
    "w2",
    "w3",
    "w4",
    "roll_ref",
    "pitch_ref",
    "yaw_ref",
    "psi1",
    "psi2",
    "psi3",
    "psi4",
    "lyapunov",
    "saturated",
)


@dataclass(frozen=True, slots=True)
class Sample:
    """The vehicle and controller at one instant (one CSV row, see ``CSV_COLUMNS``)."""

    t: float
    state: tuple[float, ...]
    rotor_speeds: tuple[float, float, float, float]
    control: ControlOutput

    def row(self) -> tuple[float, ...]:
        """Values in ``CSV_COLUMNS`` order."""
        c = self.control
        return (
            self.t,
            *self.state,
            *self.rotor_speeds,
            *c.attitude_ref_rad,
            *c.macro,
            c.lyapunov,
            float(c.mixer.saturated),
        )


@dataclass
class Simulation:
    """Plant and flight controller on one fixed-step clock.

    Attributes
    ----------
    params, gains : airframe and controller settings.
    physics_rate_hz : RK4 steps per sim second (1 kHz by default); the controller runs
        every ``physics_rate_hz / gains.rate_hz`` steps, which must be a whole number.
    disturbances : external forces and torques.
    """

    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    gains: ControllerGains = field(default_factory=ControllerGains)
    physics_rate_hz: float = 1000.0
    disturbances: Sequence[Disturbance] = ()
    initial_state: tuple[float, ...] = (0.0,) * 12
    plant: Plant = field(init=False)
    controller: FlightController = field(init=False)
    last_control: ControlOutput | None = field(init=False, default=None)
    _steps_per_control: int = field(init=False)
    _step_count: int = field(init=False, default=0)
    _constants: array | None = field(init=False, default=None, repr=False)
    _constants_for: tuple[object, ...] = field(init=False, default=(), repr=False)

    def __post_init__(self) -> None:
        ratio = self.physics_rate_hz / self.gains.rate_hz
        if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"controller rate {self.gains.rate_hz} Hz must divide the physics rate "
                f"{self.physics_rate_hz} Hz"
            )
        self._steps_per_control = round(ratio)
        self.plant = Plant(self.params, state=tuple(self.initial_state))
        self.controller = FlightController(self.params, self.gains)

    @property
    def dt(self) -> float:
        """Physics step, s."""
        return 1.0 / self.physics_rate_hz

    @property
    def time_s(self) -> float:
        """Sim time, s."""
        return self.plant.time_s

    def step(self, setpoint: Setpoint | None, idle_speed: float = 0.0) -> None:
        """One physics step; the controller runs first when its period is due.

        With ``setpoint`` None the controller stops (it restarts from the vehicle's state at
        the next set point) and every rotor turns at
        ``idle_speed`` rad/s (0 when disarmed, the armed idle speed on the ground).
        """
        plant = self.plant
        if setpoint is None:
            self.last_control = None
            self.controller.stop()
            command: tuple[float, ...] = (idle_speed,) * 4
        else:
            if self._step_count % self._steps_per_control == 0 or self.last_control is None:
                self.last_control = self.controller.update(plant.state, setpoint, plant.on_ground)
            command = self.last_control.mixer.rotor_speeds
        wrench = total_wrench(self.disturbances, plant.time_s) if self.disturbances else NO_WRENCH
        plant.step(self.dt, command, wrench)
        self._step_count += 1

    def advance(
        self,
        steps: int,
        setpoint: Setpoint | None,
        idle_speed: float = 0.0,
        until_s: float = math.inf,
    ) -> int:
        """Up to ``steps`` physics steps with ``setpoint`` held, stopping before the first step
        that would start at or after ``until_s`` of sim time; returns how many ran.

        Exactly what as many :meth:`step` calls do, to the last bit. The compiled kernel
        (sitl/_flight.c) flies the batch when it is built and the batch has nothing it does not
        repeat: a set point, no disturbances, no motor lag. Otherwise :meth:`step` does.
        """
        plant = self.plant
        if (
            _flight is None
            or setpoint is None
            or self.disturbances
            or self.params.motor_time_constant_s > 0.0
        ):
            done = 0
            while done < steps and plant.time_s < until_s:
                self.step(setpoint, idle_speed)
                done += 1
            return done
        state = self._kernel_state()
        done = _flight.fly(
            self._kernel_constants(),
            state,
            setpoint.position_ned,
            setpoint.velocity_ned,
            setpoint.yaw_rad,
            setpoint.yaw_rate_rad_s,
            steps,
            until_s,
        )
        if done:
            self._load_kernel_state(state)
        return done

    def _kernel_constants(self) -> array:
        """sitl/_flight.c's constants (its ``SP_*`` layout), made again when the gains, the
        airframe or the ground change."""
        params, gains, ground = self.params, self.controller.gains, self.plant.ground
        made_for = self._constants_for
        if (
            not made_for
            or made_for[0] is not gains
            or made_for[1] is not params
            or (made_for[2] != ground)
        ):
            p = params
            self._constants = array("d", (
                self.dt, float(self._steps_per_control), float(ground),
                p.mass_kg, p.ixx, p.iyy, p.izz, p.thrust_factor, p.drag_factor, p.arm_length_m,
                p.rotor_speed_max, p.rotor_speed_min_armed, GRAVITY,
                *self.controller.kernel_constants(),
            ))  # fmt: skip
            self._constants_for = (gains, params, ground)
        assert self._constants is not None
        return self._constants

    def _kernel_state(self) -> array:
        """The vehicle's state in sitl/_flight.c's ``ST_*`` layout."""
        plant, last = self.plant, self.last_control
        out = _NO_OUTPUT
        if last is not None:
            m = last.mixer
            out = (*m.rotor_speeds, *m.inputs, float(m.saturated), *last.attitude_ref_rad,
                   *last.position_ref_ned, *last.macro)  # fmt: skip
        return array("d", (
            *plant.state, plant.time_s, *plant.rotor_speeds, float(plant.resting),
            *self.controller.state_vector(), float(self._step_count), float(last is not None),
            *out,
        ))  # fmt: skip

    def _load_kernel_state(self, st: array) -> None:
        """Take back what sitl/_flight.c flew (the layout of :meth:`_kernel_state`)."""
        self.plant.load(tuple(st[0:12]), st[12], tuple(st[13:17]), st[17] != 0.0)
        self.controller.load_state_vector(st[18:42])
        self._step_count = int(st[42])
        mixer = MixerResult(tuple(st[44:48]), tuple(st[48:52]), st[52] != 0.0)
        self.last_control = ControlOutput(mixer, tuple(st[53:56]), tuple(st[56:59]),
                                          tuple(st[59:63]))  # fmt: skip

    def run(
        self, setpoint: Setpoint, duration_s: float, sample_every_s: float = 0.01
    ) -> Iterator[Sample]:
        """Fly ``setpoint`` for ``duration_s`` and yield a :class:`Sample` every
        ``sample_every_s`` of sim time (the first at the start)."""
        steps = round(duration_s * self.physics_rate_hz)
        every = max(1, round(sample_every_s * self.physics_rate_hz))
        for i in range(steps + 1):
            if i:
                self.step(setpoint)
            elif self.last_control is None:
                self.last_control = self.controller.update(
                    self.plant.state, setpoint, self.plant.on_ground
                )
            if i % every == 0:
                assert self.last_control is not None
                yield Sample(
                    self.time_s, self.plant.state, self.plant.rotor_speeds, self.last_control
                )
