"""Offline flight of one vehicle: plant, controller and disturbances in one sim-time loop.

No networking. This is what ``plumefleet simulate`` runs, what the control tests fly and
what benchmarks/physics.py times; the SITL process steps the same :class:`Simulation`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

from sitl.control import ControllerGains, ControlOutput, FlightController, Setpoint
from sitl.dynamics import NO_WRENCH, STATE_NAMES, Plant
from sitl.environment.disturbance import Disturbance, total_wrench
from sitl.vehicle_params import QuadrotorParams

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
