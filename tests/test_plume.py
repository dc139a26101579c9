"""The Gaussian plume (3.6) and the gas sensor, against values computed by hand."""

import math

import pytest

from protocol.plume import GaussianPlume, pasquill_gifford_sigmas, plume_from_section
from protocol.scenario import load_scenario
from sitl.environment import GasSensor

PEAK = 20.0 / (2 * math.pi * 30.0 * 20.0 * 3.0)  # Q / (2 pi sy sz u), Table 4.6


def test_paper_maximum_is_1_7684e_3_at_y0_z20():
    plume = plume_from_section(load_scenario("paper").plume)
    assert pytest.approx(1.7684e-3, abs=1e-7) == PEAK
    assert plume.concentration(1.0, 0.0, -20.0) == pytest.approx(PEAK, rel=1e-12)
    (n, e, d), value = plume.true_maximum((1.0, -100.0, -100.0), (1.0, 100.0, -1.0))
    assert (n, e, d) == pytest.approx((1.0, 0.0, -20.0), abs=1e-3)
    assert value == pytest.approx(PEAK, rel=1e-9)


@pytest.mark.parametrize(("e", "height"), [(10.0, 25.0), (-40.0, 5.0), (70.0, 60.0)])
def test_off_axis_values_match_the_formula(e, height):
    plume = GaussianPlume()
    expected = (
        PEAK * math.exp(-(e**2) / (2 * 30.0**2)) * math.exp(-((height - 20.0) ** 2) / (2 * 20.0**2))
    )
    assert plume.concentration(1.0, e, -height) == pytest.approx(expected, rel=1e-12)


def test_wind_direction_and_source_position_place_the_plume():
    plume = GaussianPlume(source_ned=(10.0, -5.0, 0.0), wind_to_deg=90.0)  # blows toward east
    assert plume.concentration(10.0, 0.0, -20.0) == pytest.approx(PEAK)  # 5 m downwind, on axis
    crosswind = PEAK * math.exp(-(3.0**2) / (2 * 30.0**2))
    assert plume.concentration(13.0, 0.0, -20.0) == pytest.approx(crosswind)
    assert plume.concentration(10.0, -6.0, -20.0) == 0.0  # upwind of the stack
    assert plume.to_plume_frame(13.0, 0.0, -20.0) == pytest.approx((5.0, 3.0, 20.0))


def test_ground_reflection_adds_the_image_source():
    plume = GaussianPlume(reflection=True)
    for height in (0.0, 10.0, 20.0):
        image = math.exp(-((height + 20.0) ** 2) / (2 * 20.0**2))
        direct = math.exp(-((height - 20.0) ** 2) / (2 * 20.0**2))
        assert plume.concentration(1.0, 0.0, -height) == pytest.approx(PEAK * (direct + image))


def test_stability_class_sigmas_match_briggs_open_country():
    # class D at 100 m: sy = 0.08 x / sqrt(1 + 0.0001 x), sz = 0.06 x / sqrt(1 + 0.0015 x)
    sy, sz = pasquill_gifford_sigmas("D", 100.0)
    assert sy == pytest.approx(8.0 / math.sqrt(1.01))
    assert sz == pytest.approx(6.0 / math.sqrt(1.15))
    # class F at 500 m: sz = 0.016 x / (1 + 0.0003 x)
    assert pasquill_gifford_sigmas("F", 500.0)[1] == pytest.approx(8.0 / 1.15)
    assert pasquill_gifford_sigmas("A", 50.0) == pytest.approx((11.0 / math.sqrt(1.005), 10.0))
    plume = GaussianPlume(stability_class="D", initial_sigma_y=2.0, initial_sigma_z=1.5)
    sy_f, sz_f = math.hypot(sy, 2.0), math.hypot(sz, 1.5)
    expected = 20.0 / (2 * math.pi * sy_f * sz_f * 3.0) * math.exp(-(4.0**2) / (2 * sy_f**2))
    assert plume.concentration(100.0, 4.0, -20.0) == pytest.approx(expected)


def test_bad_plume_settings_are_refused():
    with pytest.raises(ValueError, match="stability_class"):
        GaussianPlume(stability_class="G")
    with pytest.raises(ValueError, match="wind_speed"):
        GaussianPlume(wind_speed=0.0)


def test_sensor_noise_is_seeded_unbiased_and_never_negative():
    plume = GaussianPlume()
    a = GasSensor(plume, noise_rel=0.01, seed=7)
    b = GasSensor(plume, noise_rel=0.01, seed=7)
    readings = [a.read(1.0, 0.0, -20.0) for _ in range(4000)]
    assert readings[:50] == [b.read(1.0, 0.0, -20.0) for _ in range(50)]
    mean = sum(readings) / len(readings)
    std = math.sqrt(sum((r - mean) ** 2 for r in readings) / len(readings))
    assert mean == pytest.approx(PEAK, rel=1e-3)
    assert std == pytest.approx(0.01 * PEAK, rel=0.1)
    noisy = GasSensor(plume, noise_abs=1.0, seed=1)
    assert min(noisy.read(1.0, 0.0, -20.0) for _ in range(1000)) == 0.0
    assert GasSensor(plume).read(1.0, 0.0, -20.0) == pytest.approx(PEAK)


def test_vectorised_field_equals_the_scalar_one():
    import numpy as np

    rng = np.random.default_rng(0)
    pts = rng.uniform([-20, -80, -90], [300, 80, 0], size=(500, 3))
    for plume in (
        GaussianPlume(),
        GaussianPlume(
            stability_class="C", reflection=True, wind_to_deg=30.0, source_ned=(5, -3, 0)
        ),
    ):
        scalar = [plume.concentration(*p) for p in pts]
        np.testing.assert_allclose(plume.concentration_grid(pts), scalar, rtol=1e-12, atol=0)
