"""The planner interface and the planners beyond PSO, against independent derivations:
least squares exact on a known quadratic, the Gaussian plume's log-curvature, a brute-force
box maximum, the Gaussian mutual information, a posterior that concentrates on a synthetic
source; every planner flown on the benchmark's fleet model through the mission's separation
guard and stopping rule; one real ``plumefleet run --planner`` mission."""

import json
import math
import socket
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from gcs.planners import PLANNERS, Observation, make_planner
from gcs.planners.formation import MARGIN, formation_targets
from gcs.planners.gradient import (
    block_jackknife_sigma,
    fit_log_quadratic,
    fit_mean_quadratic,
    peak_sigma,
    quadratic_peak,
)
from gcs.planners.infotaxis import information_gain, profile_fit
from plumefleet.sweep.fleet_model import fly_fleet_model
from plumefleet.sweep.grid import SweepCase, case_scenario
from protocol.plume import GaussianPlume
from protocol.scenario import PLANNER_NAMES, load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mavclient import run_plumefleet

PAPER = load_scenario("paper")


def test_registry_is_the_scenario_s_list_of_names():
    assert tuple(PLANNERS) == PLANNER_NAMES
    with pytest.raises(KeyError, match=r"unknown planner 'nope'.*gradient"):
        make_planner("nope", PAPER, 6, 0)


def test_log_quadratic_fit_is_exact_on_a_quadratic():
    rng = np.random.default_rng(1)
    u = rng.uniform(-5.0, 5.0, (40, 3))
    g = np.array([0.3, -1.2, 0.7])
    h = np.array([[-2.0, 0.4, 0.1], [0.4, -1.0, -0.3], [0.1, -0.3, -0.5]])
    y = 1.5 + u @ g + 0.5 * np.einsum("mi,ij,mj->m", u, h, u)
    a, g_fit, h_fit, cov = fit_log_quadratic(u, y)
    assert np.abs(cov).max() < 1e-20  # no residual: no uncertainty
    assert a == pytest.approx(1.5, abs=1e-9)
    np.testing.assert_allclose(g_fit, g, atol=1e-9)
    np.testing.assert_allclose(h_fit, h, atol=1e-9)
    np.testing.assert_allclose(quadratic_peak(g, h), -np.linalg.solve(h, g), atol=1e-12)
    with pytest.raises(ValueError, match="need more than 10 points"):
        fit_log_quadratic(u[:10], y[:10])


def test_log_of_the_paper_plume_fits_its_sigmas_and_peak():
    # (3.6) at x = 1 m: ln C = const - y^2 / (2 sy^2) - (z - H)^2 / (2 sz^2), so the
    # curvature of ln C in (e, d) is -1/sy^2 = -1/900 and -1/sz^2 = -1/400, the peak (0, -20)
    plume = GaussianPlume()
    rng = np.random.default_rng(2)
    pts = np.column_stack([np.ones(30), rng.uniform(-10, 40, 30), rng.uniform(-60, -5, 30)])
    centre = np.array([1.0, 15.0, -30.0])
    _, g, h, _ = fit_log_quadratic((pts - centre)[:, 1:], np.log(plume.concentration_grid(pts)))
    np.testing.assert_allclose(np.diag(h), [-1 / 900, -1 / 400], rtol=1e-6)
    assert abs(h[0, 1]) < 1e-10
    np.testing.assert_allclose(centre[1:] + quadratic_peak(g, h), [0.0, -20.0], atol=1e-6)


def test_mean_fit_finds_an_intermittent_field_s_peak_where_the_log_fit_does_not():
    # readings of a field that is there only now and then (probability p, more often near the
    # peak), mean / p when it is: E[reading] is the bump exp(-1/2 |(u - c) / s|^2) exactly,
    # sampled mostly on one side of c. Over 20 draws the mean fit's peak is c (its scatter is
    # what its model sigma says); the log fit of the readings above a floor is pulled 0.4 m
    # toward where the field was seldom.
    c, s = np.array([1.0, -0.5]), np.array([3.0, 2.0])
    mean_fit, log_fit, sigma = [], [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        u = rng.uniform([-6.0, -5.0], [3.0, 4.0], (3000, 2))
        mean = np.exp(-0.5 * (((u - c) / s) ** 2).sum(axis=1))
        p = 0.1 + 0.8 * mean
        y = np.where(rng.random(len(u)) < p, mean / p, 0.0)
        _, g, h, cov = fit_mean_quadratic(u, y)
        mean_fit.append(quadratic_peak(g, h))
        sigma.append(peak_sigma(g, h, cov))
        ok = y > 0.05 * y.max()
        _, g, h, _ = fit_log_quadratic(u[ok], np.log(y[ok]))
        log_fit.append(quadratic_peak(g, h))
    mean_fit, log_fit, sigma = np.array(mean_fit), np.array(log_fit), np.array(sigma)
    assert np.all(np.abs(mean_fit.mean(axis=0) - c) < 3.0 * sigma.mean(axis=0) / math.sqrt(20))
    np.testing.assert_allclose(mean_fit.std(axis=0), sigma.mean(axis=0), rtol=0.4)
    assert c[0] - log_fit[:, 0].mean() > 0.3


def test_mean_fit_is_exact_on_a_steady_gaussian():
    rng = np.random.default_rng(6)
    u = rng.uniform(-8.0, 8.0, (60, 2))
    y = 0.3 * np.exp(-0.5 * ((u[:, 0] - 1.5) ** 2 / 9.0 + (u[:, 1] + 2.0) ** 2 / 4.0))
    a, g, h, cov = fit_mean_quadratic(u, y)
    assert a + 0.5 * g @ quadratic_peak(g, h) == pytest.approx(math.log(0.3), abs=1e-9)
    np.testing.assert_allclose(quadratic_peak(g, h), [1.5, -2.0], atol=1e-9)
    np.testing.assert_allclose(np.diag(h), [-1 / 9, -1 / 4], atol=1e-9)
    assert np.abs(cov).max() < 1e-15


def test_block_jackknife_counts_a_swing_every_drone_saw_at_once():
    # ten blocks of ten periods; in block k the whole (noise-free) bump sits shifted by d_k
    # along the first axis, as a meandering plume swings past every drone at once. The peak
    # is then about the mean of the d_k, whose standard error is std(d) / sqrt(10): the
    # delete-a-block jackknife gives that (exactly, for an estimator linear in the d_k),
    # the fit's own covariance a third of it.
    rng = np.random.default_rng(7)
    shifts = rng.normal(0.0, 0.5, 10)
    axes = [np.linspace(-5.0, 5.0, 5), np.linspace(-4.0, 4.0, 5)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    u = np.tile(grid, (100, 1))
    periods = np.repeat(np.arange(100), len(grid))
    shift = np.repeat(shifts, 10 * len(grid))
    y = np.exp(-0.5 * (((u[:, 0] - shift) / 3.0) ** 2 + (u[:, 1] / 2.0) ** 2))
    w = np.full(len(y), 1.0 / len(grid))
    box = np.array([-50.0, -50.0]), np.array([50.0, 50.0])
    jack = block_jackknife_sigma(u, y, w, periods, 10, 0.05, *box)
    assert jack[0] == pytest.approx(shifts.std(ddof=1) / math.sqrt(10), rel=0.02)
    assert jack[1] < 1e-9
    _, g, h, cov = fit_mean_quadratic(u, y, w)
    assert quadratic_peak(g, h)[0] == pytest.approx(shifts.mean(), abs=0.01)
    assert peak_sigma(g, h, cov)[0] < 0.5 * jack[0]
    assert np.all(np.isinf(block_jackknife_sigma(u, y, w, periods, 25, 0.05, *box)))


def test_box_maximum_matches_a_brute_force_search():
    g = np.array([4.0, 1.0])
    h = np.array([[-1.0, 0.6], [0.6, -0.8]])  # unconstrained maximum far outside the box
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 2.0])
    u = quadratic_peak(g, h, lo, hi)
    axes = [np.linspace(lo[k], hi[k], 601) for k in range(2)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    values = grid @ g + 0.5 * np.einsum("mi,ij,mj->m", grid, h, grid)
    np.testing.assert_allclose(u, grid[np.argmax(values)], atol=0.01)
    assert u[0] == pytest.approx(1.0)  # on the wall


def test_formation_puts_one_drone_on_the_centre_and_keeps_the_others_apart():
    free = np.array([False, True, True])
    lo, hi = np.array([1.0, -100.0, -100.0]), np.array([1.0, 100.0, -1.0])
    pos = np.array([[1, 70, -25], [1, 30, -50], [1, 40, -40], [1, 5, -45], [1, 10, -15],
                    [1, 60, -40]], float)  # fmt: skip
    centre = np.array([1.0, 0.0, -20.0])
    targets, lead = formation_targets(centre, pos, np.ones(6, bool), 1.0, 2.0, free, lo, hi)
    np.testing.assert_allclose(targets[lead], centre)
    gaps = np.linalg.norm(targets[:, None] - targets[None], axis=2)[np.triu_indices(6, 1)]
    assert gaps.min() >= MARGIN * 2.0 - 1e-9
    assert np.all(targets[:, 0] == 1.0)


def test_information_gain_is_the_gaussian_mutual_information():
    # two equally likely cells predicting ln f = +-d: variance d^2, so 1/2 ln(1 + d^2 / s^2)
    predicted = np.array([[0.3, 1.0], [-0.3, -1.0]])
    gain = information_gain(predicted, np.array([0.5, 0.5]), np.array([0.01, 0.01]))
    np.testing.assert_allclose(gain, [0.5 * math.log(1 + 0.09 / 0.01), 0.5 * math.log(101)])


def test_profile_fit_is_exact_at_the_true_centre():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-20.0, 20.0, (50, 2))
    w_true = np.array([[0.01, 0.004], [0.004, 0.02]])
    c_true = np.array([3.0, -4.0])
    u = pts - c_true
    logs = 0.7 - np.einsum("mi,ij,mj->m", u, w_true, u)
    cells = np.array([c_true, c_true + np.array([5.0, 0.0])])
    a, w, ssr = profile_fit(cells, pts, logs, np.ones(50))
    assert a[0] == pytest.approx(0.7, abs=1e-9)
    np.testing.assert_allclose(w[0], w_true, atol=1e-10)
    assert ssr[0] < 1e-16 < ssr[1]


def test_the_posterior_concentrates_on_a_synthetic_source():
    # a rotated Gaussian bump (nothing like the planner's prior), 1 % noise, readings
    # scattered over the box: the posterior mean of the maximum ends within 0.3 m of it
    rng = np.random.default_rng(4)
    lo, hi = (1.0, -50.0, -60.0), (1.0, 50.0, -2.0)
    planner = make_planner("infotaxis", PAPER, 6, 0)
    planner.__init__(lo, hi, 6, 0, noise_rel=0.01)
    source = np.array([1.0, 12.0, -33.0])
    w = np.array([[0.004, 0.001], [0.001, 0.006]])

    def field(p):
        u = (p - source)[:, 1:]
        return 0.05 * np.exp(-np.einsum("mi,ij,mj->m", u, w, u))

    spreads = []
    for k in range(12):
        pts = np.column_stack([np.ones(30), rng.uniform(-40, 40, 30), rng.uniform(-55, -5, 30)])
        vals = field(pts) * (1 + 0.01 * rng.standard_normal(30))
        best = np.argsort(vals)[-6:]
        obs = Observation(float(k), pts[best], np.zeros((6, 3)), vals[best], pts[best],
                          np.ones(6, bool), pts, vals, np.arange(30) % 6)  # fmt: skip
        planner.step(obs)
        spreads.append(planner._spread)
    assert np.linalg.norm(planner.estimate - source) < 0.3
    assert spreads[-1] < 0.3 < spreads[1]
    assert planner.settled


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_every_planner_finds_the_paper_maximum_through_the_guard(name):
    """The benchmark's fleet model (first-order kinematics with the vehicles' limits), the
    mission's separation guard and stopping rule: converged, near the maximum, apart."""
    run = fly_fleet_model(PAPER, name, seed=0)
    assert run["converged"]
    # plain (3.7): the particle on the global best feels no pull, so the last half metre
    # is searched by nobody once the guard keeps the others away (docs/getting-started.md);
    # the others 0.1 m
    assert run["estimate_error_m"] < (1.0 if name == "pso" else 0.1)
    assert run["min_separation_m"] > 1.0  # the guard's 2 m, less what the vehicles overshoot
    assert run["fit_error_m"] < 0.05


@pytest.mark.parametrize("name", ["gradient", "infotaxis"])
def test_the_new_planners_see_through_noise(name):
    """1 % sensor noise: the best reading is metres off (docs/getting-started.md: 5.1 m for
    PSO), the planners' estimates are not."""
    noisy = case_scenario(SweepCase("paper", "paper", 0.01, name, 1))
    assert noisy.sensor.noise_rel == 0.01
    run = fly_fleet_model(noisy, name, seed=1)
    assert run["converged"] and run["estimate_error_m"] < 0.5


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_a_planner_s_state_goes_through_json_and_it_flies_on_the_same(name):
    rng = np.random.default_rng(5)
    plume = GaussianPlume()
    a, b = make_planner(name, PAPER, 6, 7), make_planner(name, PAPER, 6, 7)
    pos = np.array(PAPER.fleet.start_ned, float)

    def obs(p, t):
        pts = p + rng.normal(0.0, 0.3, p.shape) * [0, 1, 1]
        vals = plume.concentration_grid(pts)
        return Observation(t, p, np.zeros_like(p), vals, pts, np.ones(6, bool), pts, vals,
                           np.arange(6))  # fmt: skip

    for k in range(6):
        pos = a.step(obs(pos, float(k)))
    b.load_state(json.loads(json.dumps(a.state_dict())))
    nxt = obs(pos, 6.0)
    np.testing.assert_allclose(a.step(nxt), b.step(nxt))
    with pytest.raises(ValueError, match="state"):
        make_planner("gradient" if name != "gradient" else "pso", PAPER, 6, 7).load_state(
            a.state_dict()
        )


def test_plumefleet_run_flies_the_named_planner_and_says_so():
    """Real sitl processes and the GCS, in lockstep (load on the machine cannot starve it)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        bus = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        proc = run_plumefleet("run", "--planner", "infotaxis", "--drones", "4", "--lockstep",
                              "--speedup", "max", "--zenoh", bus, "--rerun", "off",
                              "--out", str(out), timeout=600)  # fmt: skip
        summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert summary["planner"] == "infotaxis"
    assert summary["converged"]
    assert summary["planner_estimate_error_m"] < 0.5
    assert summary["min_separation_m"] > 1.0
