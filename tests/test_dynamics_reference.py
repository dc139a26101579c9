"""The hand-written integrator and the plant's shortcuts against plain reference derivations.

sitl/dynamics.py folds the RK4 position update, caches the step constants and leaves a
vehicle resting on the ground as it is; each test here integrates the same thing the long way
(a textbook RK4 over numpy arrays of :func:`derivative`, or the plant forced down its full
path) and asks for the same numbers.
"""

import math
from dataclasses import fields

import numpy as np
import pytest

from sitl.dynamics import Plant, Wrench, derivative, rk4_step
from sitl.environment.disturbance import AXES, ConstantDisturbance, total_wrench
from sitl.mixer import inputs_from_rotor_speeds
from sitl.telemetry import _Stream
from sitl.vehicle_params import QuadrotorParams

PARAMS = QuadrotorParams(ixx=0.1, iyy=0.13, izz=0.21)
TUMBLE = (5.0, -3.0, -40.0, 1.5, -0.7, 0.4, 0.4, -0.3, 2.9, 1.2, -2.0, 0.9)


def textbook_rk4(s, dt, u, w):
    """k1..k4 of the classical RK4 over the full 12-vector, nothing folded."""
    x = np.array(s)

    def f(y):
        return np.array(derivative(tuple(y), PARAMS, u, w))

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def test_folded_rk4_equals_the_textbook_rk4_over_a_tumble():
    u = (13.0, 0.04, -0.05, 0.01)
    wrench = Wrench(0.4, -0.3, 0.2, 0.01, -0.02, 0.015)
    ours, ref = TUMBLE, np.array(TUMBLE)
    for _ in range(2000):  # 2 s at 1 kHz, through the yaw wrap and large angles
        ours = rk4_step(ours, 1e-3, PARAMS, u, wrench)
        ref = textbook_rk4(tuple(ref), 1e-3, u, wrench)
    np.testing.assert_allclose(ours, ref, rtol=1e-11, atol=1e-10)
    assert abs(ours[2] - TUMBLE[2]) > 1.0  # it really moved


def test_plant_with_cached_inputs_equals_rk4_of_2_26_each_step():
    """Plant.step reuses its step constants while the command holds; a fresh computation of
    (2.26) and rk4_step every step gives the same flight."""
    plant = Plant(PARAMS, state=TUMBLE, ground=False)
    s = TUMBLE
    for i in range(600):
        command = (310.0, 300.0 + i // 200, 305.0, 298.0)  # held for 200 steps at a time
        plant.step(1e-3, command)
        s = rk4_step(s, 1e-3, PARAMS, inputs_from_rotor_speeds(PARAMS, *command), Wrench())
        if not -math.pi <= s[8] < math.pi:
            s = (*s[:8], (s[8] + math.pi) % (2 * math.pi) - math.pi, *s[9:])
        assert plant.state == s


def test_a_command_list_changed_in_place_is_seen():
    listed, tupled = Plant(PARAMS, state=TUMBLE, ground=False), Plant(PARAMS, state=TUMBLE)
    tupled.ground = False
    command = [300.0, 300.0, 300.0, 300.0]
    for i in range(300):
        command[i % 4] += 1.0
        listed.step(1e-3, command)
        tupled.step(1e-3, tuple(command))
    assert listed.state == tupled.state


@pytest.mark.parametrize(
    "speeds, wrench",
    [
        ((30.0,) * 4, Wrench()),  # armed idle: the shortcut applies
        ((0.0,) * 4, Wrench(fd=-0.5)),  # disarmed, pushed up less than the weight
        ((30.0, 40.0, 30.0, 40.0), Wrench()),  # a yaw torque on the ground: integrated
        ((30.0,) * 4, Wrench(fn=0.3)),  # a horizontal push on the ground: integrated
        ((320.0,) * 4, Wrench()),  # more thrust than weight: lifts off
    ],
)
def test_resting_shortcut_equals_integrating_and_resting_again(speeds, wrench):
    rested, forced = Plant(PARAMS), Plant(PARAMS)
    for _ in range(1500):
        rested.step(1e-3, speeds, wrench)
        forced.state = tuple(forced.state)  # a new tuple: never the one it rested, no shortcut
        forced.step(1e-3, speeds, wrench)
        assert rested.state == forced.state
    assert rested.time_s == pytest.approx(1.5)


class _Owner:
    next_due_s = 5.0


def test_a_stream_changed_from_outside_rearms_the_schedule():
    owner = _Owner()
    stream = _Stream(owner, 0.2)
    stream.interval_s = 0.1
    assert owner.next_due_s == -math.inf
    owner.next_due_s = 5.0
    stream.next_s = 1.0
    assert owner.next_due_s == -math.inf and stream.next_s == 1.0 and stream.interval_s == 0.1


def test_disturbance_axes_are_in_the_order_of_the_wrench_fields():
    """total_wrench builds the Wrench positionally in AXES order."""
    assert tuple(f.name for f in fields(Wrench)) == AXES
    wrench = total_wrench([ConstantDisturbance("tz", 0.5), ConstantDisturbance("fe", -1.0)], 0.0)
    assert wrench == Wrench(fe=-1.0, tz=0.5)
