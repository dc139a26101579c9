"""The compiled batch (sitl/_flight.c, issue 10 item 4): :meth:`Simulation.advance` flies
exactly what as many :meth:`Simulation.step` calls fly, to the last bit, over flights that
reach every branch the kernel repeats (take-off from rest, landing back on the ground, a
saturating climb, yaw across +-pi, velocity and yaw-rate targets, the position integral,
gains changed in flight, no ground); it stops where it is told; it refuses what it cannot
fly; and the build is not older than its source."""

import dataclasses
import math
from array import array
from pathlib import Path

import pytest

import sitl
from sitl.control import ControllerGains, Setpoint
from sitl.environment.disturbance import GustDisturbance
from sitl.simulation import NATIVE, Simulation
from sitl.vehicle_params import QuadrotorParams

pytestmark = pytest.mark.skipif(not NATIVE, reason="sitl/_flight.c is not built")

ON_GROUND = (0.0,) * 8 + (3.0, 0.0, 0.0, 0.0)  # resting, yaw 3 rad
# (set point, steps): a flight through every branch of the kernel
FLIGHT = (
    (Setpoint(position_ned=(0.0, 0.0, -3.0), yaw_rad=3.1), 1500),  # lift off from rest
    (Setpoint(position_ned=(40.0, -30.0, -60.0), yaw_rad=3.1), 2500),  # saturates, far leash
    (Setpoint(position_ned=(40.0, -30.0, -60.0), yaw_rad=-3.1), 1500),  # yaw across +-pi
    (Setpoint(velocity_ned=(2.0, -1.0, 0.5), yaw_rate_rad_s=0.8), 1200),  # velocity, yaw rate
    (Setpoint(velocity_ned=(0.0, 0.0, 0.0)), 500),  # yaw held where it is
    (Setpoint((38.0, -28.0, -50.0), (1.0, 0.0, 0.0), 1.0, -0.0), 900),  # feed-forward, yaw
    (Setpoint(position_ned=(38.0, -28.0, 1.0)), 60000),  # down, lands and rests
)


def _same(a: Simulation, b: Simulation) -> None:
    assert a.plant.state == b.plant.state
    assert a.time_s == b.time_s
    assert a.plant.rotor_speeds == b.plant.rotor_speeds
    assert a.plant.resting == b.plant.resting
    assert a.last_control == b.last_control
    assert a.controller.state_vector() == b.controller.state_vector()


def _fly_both(a: Simulation, b: Simulation, setpoint: Setpoint, steps: int, batch: int) -> None:
    """``steps`` of ``setpoint``: ``a`` one step() at a time, ``b`` in advance() batches."""
    for _ in range(steps):
        a.step(setpoint)
    left = steps
    while left:
        left -= b.advance(min(batch, left), setpoint)
    _same(a, b)


@pytest.mark.parametrize("batch", [1, 7, 10, 20_000])
def test_batches_fly_bit_for_bit_what_single_steps_fly(batch):
    a, b = Simulation(initial_state=ON_GROUND), Simulation(initial_state=ON_GROUND)
    yaws = []
    for setpoint, steps in FLIGHT:
        _fly_both(a, b, setpoint, steps, batch)
        yaws.append(a.plant.state[8])
    assert a.plant.on_ground and a.plant.resting  # it came down and rests
    assert math.dist(a.plant.state[:2], (38.0, -28.0)) < 0.5  # where it was sent
    assert yaws[1] > 3.05 and yaws[2] < -3.05  # the yaw went the short way across +-pi


def test_saturating_climb_and_the_position_integral_fly_alike():
    gains = ControllerGains(ki=0.5)
    a = Simulation(gains=gains, initial_state=ON_GROUND)
    b = Simulation(gains=gains, initial_state=ON_GROUND)
    saturated = 0
    for setpoint, steps in FLIGHT[:2]:  # lift-off, then the far climb
        for _ in range(steps // 10):
            _fly_both(a, b, setpoint, 10, 10)
            saturated += a.last_control.mixer.saturated
    assert saturated > 0  # the mixer's saturation branch ran, in both
    limit = gains.i_accel_max / gains.ki
    integral = a.controller.state_vector()[20:22]
    assert integral[0] == limit and -limit < integral[1] < 0.0  # the integral ran, clamped


def test_gains_changed_in_flight_and_no_ground_fly_alike():
    a = Simulation(initial_state=(0.0, 0.0, 5.0) + (0.0,) * 9)  # below the ground plane
    b = Simulation(initial_state=(0.0, 0.0, 5.0) + (0.0,) * 9)
    a.plant.ground = b.plant.ground = False
    hold = Setpoint(position_ned=(1.0, 1.0, 8.0), yaw_rad=-1.0)
    _fly_both(a, b, hold, 700, 10)
    slow = dataclasses.replace(a.controller.gains, speed_down_max=0.5, kp=1.0)
    a.controller.gains = b.controller.gains = slow
    _fly_both(a, b, hold, 1500, 10)
    assert a.plant.state[2] > 5.5  # flew below the plane it would have rested on


def test_a_batch_stops_before_the_step_that_would_start_at_until():
    sim = Simulation(initial_state=(0.0, 0.0, -10.0) + (0.0,) * 9)
    hold = Setpoint.hold((0.0, 0.0, -10.0))
    assert sim.advance(1000, hold, until_s=0.0105) == 11  # steps starting at 0 ... 0.010
    assert sim.time_s == pytest.approx(0.011)
    assert sim.advance(1000, hold, until_s=0.0105) == 0  # already there
    assert sim.advance(3, hold) == 3


def test_what_the_kernel_does_not_repeat_goes_through_step():
    """Disturbances and motor lag: advance() gives what step() gives (the Python path)."""
    lag = QuadrotorParams(motor_time_constant_s=0.02)
    for make in (
        lambda: Simulation(disturbances=[GustDisturbance("fn", 1.0, 0.5, seed=3)]),
        lambda: Simulation(params=lag),
    ):
        a, b = make(), make()
        _fly_both(a, b, Setpoint(position_ned=(1.0, 0.0, -2.0)), 800, 10)


def test_a_non_finite_state_is_refused_as_the_python_path_refuses_it():
    hold = Setpoint.hold((0.0, 0.0, -10.0))
    messages = []
    for native in (False, True):
        sim = Simulation(initial_state=(0.0, 0.0, math.nan) + (0.0,) * 9)
        before = sim.plant.state
        with pytest.raises(ValueError, match="mixer input is not finite") as err:
            sim.step(hold) if not native else sim.advance(10, hold)
        messages.append(str(err.value))
        assert sim.plant.state is before  # nothing flown, nothing half-written
    assert messages[0] == messages[1]


def test_the_kernel_refuses_arrays_of_the_wrong_shape():
    from sitl import _flight

    sim = Simulation()
    constants, state = sim._kernel_constants(), sim._kernel_state()
    args = (None, None, None, None, 1, math.inf)
    with pytest.raises(ValueError, match="constants must be an array"):
        _flight.fly(array("d", constants[:-1]), state, *args)
    with pytest.raises(ValueError, match="state must be an array"):
        _flight.fly(constants, array("f", state), *args)
    with pytest.raises(TypeError, match="position must be a tuple of three"):
        _flight.fly(constants, state, (1.0, 2.0), *args[1:])
    with pytest.raises(TypeError, match="exactly 8 arguments"):
        _flight.fly(constants, state)


def test_the_built_kernel_is_not_older_than_its_source():
    from sitl import _flight

    source = Path(sitl.__file__).with_name("_flight.c")
    assert Path(_flight.__file__).stat().st_mtime >= source.stat().st_mtime, (
        "sitl/_flight.c changed after it was built: run `pip install -e .` again"
    )
