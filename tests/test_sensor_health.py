"""gcs/search/sensor_health.py: each fault kind is caught, a healthy noise-free sensor never is;
and the sitl's failing sensor (SIM_GAS_FAULT) reports what it should."""

import math

import pytest

from gcs.link.vehicle_link import GasSample
from gcs.search.sensor_health import SensorHealth
from protocol.plume import GaussianPlume
from sitl.environment import GasSensor
from sitl.environment.sensor import NEGATIVE_OFFSET

PLUME = GaussianPlume(q=1.0, wind_speed=2.0, source_ned=(0.0, 0.0, 0.0), stack_height=10.0)


def _period(t0: float, values, start=(0.0, 0.0, -10.0), step=(0.3, 0.0, 0.0), dt=0.2):
    """Readings every ``dt`` s from ``t0`` along a straight track ``step`` m per reading."""
    return [
        GasSample(t0 + k * dt, tuple(a + k * b for a, b in zip(start, step, strict=True)), v)
        for k, v in enumerate(values)
    ]


def _plume_period(t0: float, start, step, noise=0.0, seed=0):
    sensor = GasSensor(PLUME, noise_rel=noise, seed=seed)
    out = []
    for k in range(5):
        pos = tuple(a + k * b for a, b in zip(start, step, strict=True))
        out.append(GasSample(t0 + 0.2 * k, pos, sensor.read(*pos)))
    return out


def test_stuck_value_while_moving_is_caught_and_recovers():
    h = SensorHealth([1, 2])
    ok = [1e-3, 1.1e-3, 1.2e-3, 1.3e-3, 1.4e-3]
    assert h.judge({1: _period(0, ok), 2: _period(0, ok)}, 1.0) == []
    # four repeats in this period: not yet 5 in a row
    assert h.judge({1: _period(1, [1.2e-3] * 4), 2: _period(1, ok)}, 2.0) == []
    stuck = _period(2, [1.2e-3] * 3, start=(1.2, 0.0, -10.0))  # the track goes on
    [(sysid, fault)] = h.judge({1: stuck, 2: _period(2, ok)}, 3.0)
    assert sysid == 1 and fault.kind == "stuck" and fault.value == 1.2e-3
    assert "stuck at 0.0012 over 5 readings while moving 1.2 m" in fault.detail
    # still stuck while hovering: the held value again, no movement needed
    hover = _period(3, [1.2e-3] * 5, step=(0.0, 0.0, 0.0))
    assert h.judge({1: hover, 2: _period(3, ok)}, 4.0) == [] and h.faulty(1)
    well = [1.5e-3, 1.6e-3, 1.7e-3]
    assert h.judge({1: _period(4, well), 2: _period(4, ok)}, 5.0) == []  # one clean period
    assert h.judge({1: _period(5, well), 2: _period(5, ok)}, 6.0) == [(1, None)]
    assert not h.faulty(1)


def test_repeats_while_hovering_or_below_the_distance_are_not_stuck():
    h = SensorHealth([1])
    # 5 exact repeats over 0.4 m of travel (< 0.5 m) and then while hovering
    assert h.judge({1: _period(0, [2e-3] * 5, step=(0.1, 0.0, 0.0))}, 1.0) == []
    assert h.judge({1: _period(1, [2e-3] * 5, step=(0.0, 0.0, 0.0))}, 2.0) == []


def test_noise_free_plume_never_flagged_far_field_zero_included():
    """A noise-free sensor flown through the plume (changing readings) and through the far
    field (exact zeros, 60 m upwind) at 1.5 m/s: no fault in 200 periods."""
    h = SensorHealth([1, 2])
    far = _plume_period(0, (-60.0, 5.0, -10.0), (0.3, 0.0, 0.0))
    assert all(x.concentration == 0.0 for x in far)
    for k in range(200):
        near = _plume_period(k, (20.0 + 0.3 * k, -3.0 + 0.01 * k, -9.0), (0.3, 0.05, 0.0))
        far = _plume_period(k, (-60.0 - 0.3 * k, 5.0, -10.0), (-0.3, 0.0, 0.0))
        assert len({x.concentration for x in near}) == 5
        assert h.judge({1: near, 2: far}, k + 1.0) == []
    assert h.faults == {1: None, 2: None}


def test_noisy_plume_never_flagged():
    h = SensorHealth([1], negative_allowance=5 * 0.0)
    for k in range(100):
        period = _plume_period(k, (30.0, 0.0, -10.0), (0.0, 0.0, 0.0), noise=0.1, seed=k)
        assert h.judge({1: period}, k + 1.0) == []


def test_nan_and_infinity_are_faults():
    h = SensorHealth([1, 2, 3])
    ok = _period(0, [1e-3] * 5, step=(0.0, 0.0, 0.0))
    changes = h.judge({1: _period(0, [1e-3, math.nan]), 2: _period(0, [math.inf]), 3: ok}, 1.0)
    assert [(s, f.kind) for s, f in changes] == [(1, "non-finite"), (2, "non-finite")]
    assert changes[0][1].detail == "reports nan"
    assert changes[0][1].to_json()["value"] == "nan"


def test_negative_below_the_allowance_is_a_fault():
    h = SensorHealth([1, 2], negative_allowance=5e-4)  # 5 sigma of 1e-4 absolute noise
    assert h.judge({1: _period(0, [-4e-4, 1e-3]), 2: _period(0, [0.0])}, 1.0) == []
    [(sysid, fault)] = h.judge({1: _period(1, [1e-3]), 2: _period(1, [-0.2, 0.0])}, 2.0)
    assert (sysid, fault.kind, fault.value) == (2, "negative", -0.2)


def test_missing_only_while_others_report():
    h = SensorHealth([1, 2], missing_periods=3)
    for k in range(5):  # nobody reports: the link, not a sensor
        assert h.judge({1: [], 2: []}, k + 1.0) == []
    ok = _period(0, [1e-3, 2e-3])
    assert h.judge({1: [], 2: ok}, 6.0) == []
    assert h.judge({1: [], 2: ok}, 7.0) == []
    [(sysid, fault)] = h.judge({1: [], 2: ok}, 8.0)
    assert (sysid, fault.kind, fault.since_s) == (1, "missing", 8.0)
    assert h.judge({1: [], 2: ok}, 9.0) == []  # flagged once
    assert h.judge({1: ok, 2: ok}, 10.0) == []
    assert h.judge({1: ok, 2: ok}, 11.0) == [(1, None)]


@pytest.mark.parametrize(
    ("fault", "expect"),
    [(0, "value"), (1, None), (2, "nan"), (3, "negative"), (4, "stuck")],
)
def test_sitl_sensor_faults(fault, expect):
    sensor = GasSensor(PLUME, fault=fault, fault_start_s=2.0)
    a, b = (30.0, 0.0, -10.0), (40.0, 1.0, -10.0)
    before = sensor.report(*a, time_s=1.0)
    assert before == PLUME.concentration(*a) > 0.0  # works before the fault starts
    after = sensor.report(*b, time_s=2.0)
    true_b = PLUME.concentration(*b)
    if expect == "value":
        assert after == true_b
    elif expect is None:
        assert after is None
    elif expect == "nan":
        assert math.isnan(after)
    elif expect == "negative":
        assert after == pytest.approx(true_b - NEGATIVE_OFFSET) and after < 0.0
    else:
        assert after == before != true_b
