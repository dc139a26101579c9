"""Plumes that change during the flight (issue 23 item 2, protocol/plume/changing.py): a
second source, a strength that changes, a wind that turns. Each field checked against the
steady Gaussian plume (3.6) built by hand for that moment; the truth is the maximum after the
last change; the scenario keys are checked; the vehicle's own tool reads the field the
vehicles sample; and the built-in families are searched on the fleet model."""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from mavclient import ROOT

from plumefleet.sweep.fleet_model import fly_fleet_model
from protocol.plume import ChangingPlume, GaussianPlume, plume_from_section
from protocol.scenario import BUILT_IN_SCENARIOS, ScenarioError, load_scenario, parse_scenario

POINTS = np.array([[1.0, e, -d] for e in (-30.0, 0.0, 12.0, 55.0) for d in (5.0, 20.0, 40.0)])


def _gaussian(**kw) -> GaussianPlume:
    """The two-sources scenario's plume (3.6) with ``kw`` changed."""
    keys = {"q": 20.0, "wind_speed": 3.0, "stack_height": 20.0, "sigma_y": 12.0, "sigma_z": 10.0}
    return GaussianPlume(**(keys | kw))


def test_two_sources_add_and_the_stronger_one_is_the_answer():
    plume = plume_from_section(load_scenario("two-sources").plume)
    assert isinstance(plume, ChangingPlume)
    first, second = _gaussian(), _gaussian(q=12.0, source_ned=(0.0, 60.0, 0.0))
    want = first.concentration_grid(POINTS) + second.concentration_grid(POINTS)
    for t in (0.0, 100.0):  # nothing changes in time
        np.testing.assert_allclose(plume.concentration_at(POINTS, t), want, rtol=1e-12)
    s = load_scenario("two-sources")
    (n, e, d), value = plume.true_maximum(s.search.min_ned, s.search.max_ned)
    # the stronger stack's outlet (y 0, z H: constant sigmas); the weaker's tail adds 4e-5 of it
    assert (n, abs(e), d) == pytest.approx((1.0, 0.0, -20.0), abs=0.01)
    assert value == pytest.approx(20.0 / (2 * math.pi * 12.0 * 10.0 * 3.0), rel=1e-4)
    assert plume.steady_equivalent(s.search.min_ned, s.search.max_ned) == first
    assert plume.truth == "field after its last change"


def test_a_strength_change_ramps_from_q_to_q_after():
    s = load_scenario("strength-change")
    plume = plume_from_section(s.plume)
    base = plume_from_section(dataclasses.replace(s.plume, q_after=None, q_change_at_s=None,
                                                  q_change_s=None))  # fmt: skip
    assert isinstance(base, GaussianPlume)
    for t, q in ((0.0, 20.0), (29.9, 20.0), (32.5, 13.0), (35.0, 6.0), (500.0, 6.0)):
        want = dataclasses.replace(base, q=q).concentration_grid(POINTS)
        np.testing.assert_allclose(plume.concentration_at(POINTS, t), want, rtol=1e-12)
    # where it peaks stays: the search's answer is the same point, weaker
    (pos, value), (pos0, value0) = (p.true_maximum(s.search.min_ned, s.search.max_ned)
                                    for p in (plume, base))  # fmt: skip
    assert pos == pytest.approx(pos0, abs=1e-3) and value == pytest.approx(value0 * 6 / 20)


def test_a_turning_wind_turns_both_the_field_and_its_maximum():
    s = load_scenario("wind-turn")
    plume = plume_from_section(s.plume)
    base = plume.base
    assert base.wind_to_deg == 60.0
    for t, wind in ((0.0, 60.0), (40.0, 60.0), (45.0, 45.0), (50.0, 30.0), (300.0, 30.0)):
        want = dataclasses.replace(base, wind_to_deg=wind).concentration_grid(POINTS)
        np.testing.assert_allclose(plume.concentration_at(POINTS, t), want, rtol=1e-12)
    before, _ = base.true_maximum(s.search.min_ned, s.search.max_ned)
    after, _ = plume.true_maximum(s.search.min_ned, s.search.max_ned)
    assert math.dist(before, after) > 10.0  # the answer moved with the wind
    turned = dataclasses.replace(base, wind_to_deg=30.0)
    assert after == pytest.approx(turned.true_maximum(s.search.min_ned, s.search.max_ned)[0],
                                  abs=1e-3)  # fmt: skip


@pytest.mark.parametrize(
    ("keys", "said"),
    [
        ({"second_q": 5.0}, "second_q: needs second_source_ned"),
        ({"second_source_ned": [0.0, 5.0, 0.0]}, "second_source_ned: needs second_q"),
        ({"second_source_ned": [0.0, 5.0, 0.0], "second_q": -1.0}, "second_q: must be a positive"),
        ({"q_after": 3.0}, "q_after: needs q_change_at_s"),
        ({"q_change_s": 3.0}, "q_change_s: needs q_change_at_s"),
        ({"q_after": 3.0, "q_change_at_s": -1.0}, "q_change_at_s: must be a number of seconds"),
        ({"wind_turn_deg": 200.0, "wind_turn_at_s": 1.0}, "wind_turn_deg: must be a number"),
        ({"wind_turn_at_s": 1.0}, "wind_turn_at_s: needs wind_turn_deg"),
        ({"second_source_ned": [0.0, 5.0], "second_q": 1.0}, "a list of three numbers"),
    ],
)
def test_bad_change_keys_are_named(keys, said):
    tables = {"plume": keys}
    with pytest.raises(ScenarioError, match=said.replace("(", r"\(")):
        parse_scenario(tables, "bad.toml")


def test_a_filament_plume_takes_no_change_keys():
    with pytest.raises(ScenarioError, match='wind_turn_deg: applies only to model = "gaussian"'):
        parse_scenario({"plume": {"model": "filament", "wind_turn_deg": 10.0,
                                  "wind_turn_at_s": 1.0}}, "bad.toml")  # fmt: skip


def test_the_vehicle_s_plume_tool_reads_the_field_at_a_sim_time():
    def at(t: float) -> float:
        out = subprocess.run([sys.executable, "-m", "plumefleet", "plume", "--scenario",
                              "strength-change", "--at", "1,0,-20", "--time", str(t)],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
        assert out.returncode == 0, out.stderr
        return float(out.stdout)

    peak = 20.0 / (2 * math.pi * 30.0 * 20.0 * 3.0)
    assert at(0.0) == pytest.approx(peak, rel=1e-6)
    assert at(40.0) == pytest.approx(peak * 6.0 / 20.0, rel=1e-6)


def test_every_built_in_scenario_prints_loads_and_flies_on_the_fleet_model():
    for name in BUILT_IN_SCENARIOS:
        out = subprocess.run([sys.executable, "-m", "plumefleet", "scenario", name], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert out.returncode == 0 and "[plume]" in out.stdout, out.stderr
    for name in ("two-sources", "strength-change", "wind-turn"):
        run = fly_fleet_model(load_scenario(name), "gradient", 0)
        assert run["iterations"] > 5 and run["min_separation_m"] > 1.0, (name, run)
