"""The source estimate without the true model (issue 12 item 3): gcs/search/source_fit.py
fitting the sigmas (or the stability class) and the wind direction the scenario calls
unknown, with one-sigma uncertainties checked by their coverage over many noisy sample sets.

Samples come from the analytic plume (3.6) along the paths an offline particle swarm
(gcs/planners/pso.py, the mission's own planner) flies from the paper's start positions:
each drone moves toward its target with a first-order lag, read at 5 Hz, 1 % noise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs.planners.pso import ParticleSwarm
from gcs.search.source_fit import average_by_location, downwind_directions, fit_source
from protocol.plume import GaussianPlume, plume_from_section
from protocol.scenario import ScenarioError, load_scenario, parse_scenario, scenario_to_dict

PAPER = load_scenario("paper")
LO, HI = PAPER.search.min_ned, PAPER.search.max_ned
TRUE_MAX = (1.0, 0.0, -20.0)  # (3.6) at x = 1 with constant sigmas: y = 0, z = H


def pso_samples(plume, scenario, noise_rel: float, seed: int, iterations: int = 40):
    """(points, readings) along an offline PSO flight: 5 readings per 1 s iteration on the
    way to each target (the drone covers 1 - e^(-3 t) of the step), relative noise; an
    unsteady plume is read at each reading's time (from t = 30 s)."""
    rng = np.random.default_rng(seed)
    pos = np.array(scenario.fleet.start_ned, float)
    lo, hi = scenario.search.min_ned, scenario.search.max_ned
    swarm = ParticleSwarm(scenario.pso, lo, hi, len(pos), seed=seed)
    active = np.ones(len(pos), bool)
    fitness, where = plume.concentration_at(pos, 30.0), pos.copy()
    share = 1.0 - np.exp(-3.0 * np.arange(1, 6) / 5.0)
    pts, vals = [], []
    for k in range(iterations):
        target = swarm.step(pos, fitness, active, sample_positions=where)
        path = pos[None] + (target - pos)[None] * share[:, None, None]
        field = [plume.concentration_at(p, 30.0 + k + 0.2 * (j + 1)) for j, p in enumerate(path)]
        read = np.array(field) * (1.0 + noise_rel * rng.standard_normal(path.shape[:2]))
        pts.append(path.reshape(-1, 3))
        vals.append(read.reshape(-1))
        best = read.argmax(axis=0)
        fitness = read[best, np.arange(len(pos))]
        where = path[best, np.arange(len(pos))]
        pos = path[-1]
    return np.concatenate(pts), np.concatenate(vals)


def test_unknown_sigmas_and_wind_direction_put_the_maximum_within_1_m_at_1_percent_noise():
    truth = plume_from_section(PAPER.plume)
    # the prior the fit gets: the scenario's plume with sigmas and direction deliberately
    # wrong, to show that none of them is used when they are unknown
    wrong = dataclasses.replace(truth, sigma_y=7.0, sigma_z=70.0, wind_to_deg=50.0, q=1.0)
    for seed in (0, 1, 2):
        pts, vals = pso_samples(truth, PAPER, 0.01, seed, iterations=30)
        est = fit_source(pts, vals, wrong, LO, HI, unknown=["sigma", "wind_direction"],
                         noise_rel=0.01)  # fmt: skip
        error = math.dist(est.max_position_ned, TRUE_MAX)
        assert error < 1.0, (seed, est.max_position_ned)
        assert error < 4.0 * math.hypot(*est.max_sigma_m) + 0.05
        assert set(est.fitted) == {"crosswind_m", "stack_height_m", "q", "sigma_y_m",
                                   "sigma_z_m", "wind_to_deg"}  # fmt: skip
        # the direction stays where the whole search plane is downwind: |w| < atan(1/100)
        assert est.given == {
            "wind_speed": 3.0,
            "source_base_ned": [0.0, 0.0, 0.0],
            "reflection": False,
            "wind_to_deg_range": [-0.5729, 0.5729],
        }
        # in one plane 1 m downwind a turn of the wind, a crosswind shift, a wider sigma_y
        # and Q trade off exactly: said, not given a made-up sigma
        assert "wind_to_deg" in est.not_identifiable and est.sigma["wind_to_deg"] is None
        assert abs(est.sigma_z - 20.0) < 4.0 * est.sigma["sigma_z_m"]
        assert abs(est.stack_height - 20.0) < 4.0 * est.sigma["stack_height_m"]


def test_one_sigma_uncertainties_hold_the_truth_about_68_percent_of_the_time():
    truth = plume_from_section(PAPER.plume)
    true = {"crosswind_m": 0.0, "stack_height_m": 20.0, "q": 20.0, "sigma_y_m": 30.0,
            "sigma_z_m": 20.0}  # fmt: skip
    inside: dict[str, list[bool]] = {name: [] for name in true}
    for seed in range(50):
        pts, vals = pso_samples(truth, PAPER, 0.01, 1000 + seed)
        est = fit_source(pts, vals, truth, LO, HI, unknown=["sigma"], noise_rel=0.01)
        got = {"crosswind_m": est.crosswind_m, "stack_height_m": est.stack_height, "q": est.q,
               "sigma_y_m": est.sigma_y, "sigma_z_m": est.sigma_z}  # fmt: skip
        for name, value in true.items():
            inside[name].append(abs(got[name] - value) <= est.sigma[name])
    share = {name: float(np.mean(hits)) for name, hits in inside.items()}
    pooled = float(np.mean(list(share.values())))
    # binomial: 50 draws at p = 0.683 have a standard deviation of 0.066 per parameter
    assert 0.58 <= pooled <= 0.78, share
    assert all(0.5 <= s <= 0.86 for s in share.values()), share


def test_wind_direction_and_class_are_fitted_in_a_3d_search():
    scenario = load_scenario("scenarios/elsewhere-3d.toml")
    truth = plume_from_section(scenario.plume)  # class C, wind toward 60 degrees
    lo, hi = scenario.search.min_ned, scenario.search.max_ned
    true_max, _ = truth.true_maximum(lo, hi)
    prior = dataclasses.replace(truth, stability_class="F", wind_to_deg=0.0)
    pts, vals = pso_samples(truth, scenario, 0.01, 3, iterations=30)
    est = fit_source(pts, vals, prior, lo, hi, unknown=["sigma", "wind_direction"],
                     noise_rel=0.01)  # fmt: skip
    assert est.stability_class == "C" and "stability_class" in est.fitted
    assert min(v for k, v in est.class_delta_chi2.items() if k != "C") > 25.0
    assert est.not_identifiable == ()
    assert abs(est.wind_to_deg - 60.0) < 4.0 * est.sigma["wind_to_deg"] + 0.05
    assert math.dist(est.max_position_ned, true_max) < 0.5
    assert est.to_json()["given"] == {
        "wind_speed": 4.0,
        "source_base_ned": [-30.0, 10.0, 0.0],
        "reflection": True,
        "initial_sigma_y_m": 2.0,
        "initial_sigma_z_m": 2.0,
        "wind_to_deg_range": [-18.4349, 104.0362],
    }  # fmt: skip


def test_wind_directions_that_keep_the_search_box_downwind():
    lo, hi = downwind_directions((0.0, 0.0, 0.0), LO, HI)  # the paper's plane n = 1, |e| <= 100
    assert (lo, hi) == pytest.approx(
        (-math.degrees(math.atan(0.01)), math.degrees(math.atan(0.01)))
    )
    # elsewhere-3d: corners at azimuths 14.0 (60, 15) and 71.6 degrees (20, 60) from the base
    lo, hi = downwind_directions((-30.0, 10.0, 0.0), (-10.0, 25.0, -60.0), (30.0, 70.0, -5.0))
    assert (lo, hi) == pytest.approx((math.degrees(math.atan2(60, 20)) - 90.0,
                                      math.degrees(math.atan2(15, 60)) + 90.0))  # fmt: skip
    # a box around the stack: no direction keeps it all downwind, so none is excluded
    assert downwind_directions((0.0, 0.0, 0.0), (-5.0, -5.0, -9.0), (5.0, 5.0, -1.0)) == (
        -math.inf, math.inf)  # fmt: skip


def test_a_known_model_is_given_and_reported_as_given():
    truth = plume_from_section(PAPER.plume)
    pts, vals = pso_samples(truth, PAPER, 0.01, 7, iterations=25)
    est = fit_source(pts, vals, truth, LO, HI, noise_rel=0.01)
    summary = est.to_json()
    assert summary["fitted"] == ["crosswind_m", "stack_height_m", "q"]
    assert summary["given"]["sigma_y_m"] == 30.0 and summary["given"]["wind_to_deg"] == 0.0
    assert set(summary["sigma"]) == {"crosswind_m", "stack_height_m", "q"}
    assert abs(est.q - 20.0) < 4.0 * est.q_sigma


def test_averaging_per_location_gives_the_cell_means_and_counts():
    pts = np.array([[0.2, 0.2, -0.2], [0.8, 0.4, -0.6], [2.5, 0.0, -0.5], [0.5, 0.5, -0.5]])
    vals = np.array([1.0, 3.0, 10.0, 5.0])
    centres, means, counts = average_by_location(pts, vals, 1.0)
    order = np.argsort(centres[:, 0])
    np.testing.assert_allclose(centres[order], [[0.5, 1.1 / 3, -1.3 / 3], [2.5, 0.0, -0.5]])
    np.testing.assert_allclose(means[order], [3.0, 10.0])
    np.testing.assert_array_equal(counts[order], [3, 1])
    with pytest.raises(ValueError, match="positive"):
        average_by_location(pts, vals, 0.0)


def test_averaged_fluctuating_readings_fit_the_mean_field():
    """Readings that fluctuate strongly about the mean (a puffy plume's intermittency:
    exponential, relative sigma 1), averaged per 2 m cell, fit the time-averaged (3.6)."""
    truth = plume_from_section(PAPER.plume)
    pts, _ = pso_samples(truth, PAPER, 0.0, 4, iterations=60)
    rng = np.random.default_rng(4)
    vals = truth.concentration_grid(pts) * rng.exponential(1.0, len(pts))
    cells, means, counts = average_by_location(pts, vals, 2.0)
    assert counts.sum() == len(pts) and len(cells) < len(pts) / 2
    est = fit_source(cells, means, truth, LO, HI, unknown=["sigma"], noise_rel=1.0,
                     counts=counts)  # fmt: skip
    # readings this noisy leave the flat peak uncertain by metres: honestly said
    assert math.dist(est.max_position_ned, TRUE_MAX) < 3.0 * math.hypot(*est.max_sigma_m)
    assert 0.5 < math.hypot(*est.max_sigma_m) < 10.0
    assert abs(est.sigma_z - 20.0) < 4.0 * est.sigma["sigma_z_m"]


def test_time_averaged_readings_of_the_unsteady_plume_find_its_mean_maximum():
    """F's filament plume (sitl/environment/filament.py), read where and when the drones
    are for 150 s: averaged per 1 m cell and fitted with the sigmas unknown, the fitted
    peak is within 1 m of the time-averaged field's maximum. (The spread of a 150 s average
    of one meandering plume about the long-term mean, 0.4-0.6 m, is not in the fit's
    sigmas: they count reading noise only.)"""
    scenario = load_scenario("unsteady")
    plume = plume_from_section(scenario.plume)
    lo, hi = scenario.search.min_ned, scenario.search.max_ned
    truth, _ = plume.true_maximum(lo, hi)
    prior = plume.steady_equivalent(lo, hi)
    for seed in (0, 1):
        pts, vals = pso_samples(plume, scenario, 0.0, seed, iterations=150)
        cells, means, counts = average_by_location(pts, vals, 1.0)
        est = fit_source(cells, means, prior, lo, hi, unknown=["sigma"], noise_rel=0.5,
                         counts=counts)  # fmt: skip
        assert math.dist(est.max_position_ned, truth) < 1.0, (seed, est.max_position_ned)


def test_bad_input_is_refused_with_a_reason():
    plume = GaussianPlume()
    pts = np.array([[1.0, float(e), -20.0] for e in range(10)])
    vals = plume.concentration_grid(pts)
    with pytest.raises(ValueError, match="cannot fit stability"):
        fit_source(pts, vals, plume, LO, HI, unknown=["stability"])
    with pytest.raises(ValueError, match="finite"):
        fit_source(pts, np.where(np.arange(10) == 3, np.nan, vals), plume, LO, HI)
    with pytest.raises(ValueError, match="more than 5 samples"):
        fit_source(pts[:5], vals[:5], plume, LO, HI, unknown=["sigma"])


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"unknown": ["sigma", "wind"]}, "[estimate] unknown: 'wind' is not one of 'sigma'"),
        ({"unknown": "sigma"}, "[estimate] unknown: must be a list of strings"),
        ({"unknown": ["sigma", "sigma"]}, "[estimate] unknown: names a parameter twice"),
        ({"unknown": [3]}, "[estimate] unknown[0]: must be a string"),
        ({"average_cell_m": -1.0}, "[estimate] average_cell_m: must be >= 0"),
        ({"unknowns": []}, "[estimate] unknowns: unknown key"),
    ],
)
def test_the_estimate_section_is_checked(table, message):
    with pytest.raises(ScenarioError, match=r"^f\.toml: " + message.replace("[", r"\[")):
        parse_scenario({"estimate": table}, "f.toml")


def test_existing_files_keep_working_and_the_section_round_trips():
    assert PAPER.estimate.unknown == () and PAPER.estimate.average_cell_m == 0.0
    tables = scenario_to_dict(PAPER) | {"estimate": {"unknown": ["wind_direction", "sigma"]}}
    scenario = parse_scenario(tables, "paper")
    assert scenario.estimate.unknown == ("wind_direction", "sigma")
    assert parse_scenario(scenario_to_dict(scenario), "paper") == scenario
