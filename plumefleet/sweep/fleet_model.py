"""One search on the fleet model: the mission's own planner, guard, stopping rule and source
fit over drones that are first-order kinematics, in process and some 100x faster than the
real vehicles.

Fleet model (NOT the sitl vehicles): each drone flies toward its guarded target as
first-order kinematics with the vehicles' limits (velocity ``Kp/Kd`` times the position
error, as the PD loop of Table 4.2 settles to, capped at 5 m/s horizontally, 5 m/s up and
3 m/s down, acceleration capped at g tan 30 deg horizontally and 4 m/s^2 vertically),
integrated at 20 Hz. The mission's own code does the rest: the planner
(:func:`gcs.planners.make_planner`) once per ``[pso] period_s`` from the same
:class:`~gcs.planners.Observation` the mission builds, the separation guard
(:class:`gcs.flight.separation.SeparationGuard`, with the planner's leader) at
``[mission] guard_rate_hz``, the stopping rule (:mod:`gcs.planners.stopping`) and the source
fit (:func:`gcs.search.source_fit.fit_source`, with the scenario's ``[estimate]``, on the
plume's steady equivalent, as the mission fits). Readings at ``[sensor] rate_hz`` from the
vehicles' own sensor model (:class:`sitl.environment.GasSensor`: the plume at the drone's
position and sim time, the sensor's lag, noise and threshold).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.flight.separation import SeparationGuard
from gcs.planners import Observation, make_planner
from gcs.planners.stopping import search_converged
from gcs.search.source_fit import average_by_location, fit_source
from gcs.search.starts import start_positions
from protocol.plume import plume_from_section
from protocol.scenario import Scenario
from sitl.environment import GasSensor

__all__ = ["CLOSE_M", "KinematicFleet", "fly_fleet_model"]

DT = 0.05  # s, fleet model step
GAIN = 2.0  # Kp / Kd, 1/s: the PD loop's speed per metre of error
SPEED_XY, SPEED_UP, SPEED_DOWN = 5.0, 5.0, 3.0  # m/s
ACCEL_XY, ACCEL_Z = 9.81 * math.tan(math.radians(30.0)), 4.0  # m/s^2
CLOSE_M = 0.5  # "close": the estimate within this of the true maximum, and staying


class KinematicFleet:
    """N drones as first-order kinematics with speed and acceleration limits (NED m, m/s)."""

    def __init__(self, positions: np.ndarray) -> None:
        self.pos = np.array(positions, float)
        self.vel = np.zeros_like(self.pos)

    def advance(self, targets: np.ndarray, dt: float) -> None:
        """Fly ``dt`` seconds toward ``targets`` (N, 3)."""
        want = GAIN * (targets - self.pos)
        xy = np.linalg.norm(want[:, :2], axis=1, keepdims=True)
        want[:, :2] *= np.minimum(1.0, SPEED_XY / np.maximum(xy, 1e-12))
        want[:, 2] = np.clip(want[:, 2], -SPEED_UP, SPEED_DOWN)
        dv = want - self.vel
        dxy = np.linalg.norm(dv[:, :2], axis=1, keepdims=True)
        dv[:, :2] *= np.minimum(1.0, ACCEL_XY * dt / np.maximum(dxy, 1e-12))
        dv[:, 2] = np.clip(dv[:, 2], -ACCEL_Z * dt, ACCEL_Z * dt)
        self.vel += dv
        self.pos += self.vel * dt


def fly_fleet_model(s: Scenario, planner: str, seed: int) -> dict[str, Any]:
    """One search of ``planner`` on scenario ``s`` (with its noise, its plume's seed) from the
    start positions of ``plumefleet run --seed SEED``; returns converged, iterations,
    sim_time_s, samples, estimate_error_m (the planner's estimate of the maximum),
    gbest_error_m (the best reading's position), fit_error_m (the source fit's maximum; None
    when it fails), close_t_s / close_samples (when the estimate came within CLOSE_M and
    stayed; None: never), min_separation_m and trace [(sim s, estimate error m)]."""
    n = len(s.fleet.start_ned)
    plume = plume_from_section(s.plume)
    truth = np.array(plume.true_maximum(s.search.min_ned, s.search.max_ned)[0])
    sensors = [
        GasSensor(plume, s.sensor.noise_rel, s.sensor.noise_abs, seed=1000 * seed + i,
                  response_s=s.sensor.response_s, threshold=s.sensor.threshold)
        for i in range(n)
    ]  # fmt: skip
    fleet = KinematicFleet(np.array(start_positions(s, n, seed)))
    plan = make_planner(planner, s, n, s.pso.seed + seed)
    guard = SeparationGuard(s.mission.separation_m, s.search.min_ned, s.search.max_ned)
    active = np.ones(n, bool)
    targets = fleet.pos.copy()
    leader = None
    t, last_pos = 0.0, fleet.pos.copy()
    steps = round(s.pso.period_s / DT)
    guard_every = max(1, round(1.0 / (s.mission.guard_rate_hz * DT)))
    sample_every = max(1, round(1.0 / (s.sensor.rate_hz * DT)))
    all_pts, all_vals, history, trace = [], [], [], []
    min_sep, samples, converged = math.inf, 0, False
    safe = targets
    for _ in range(s.pso.max_iterations):
        pts, vals, drones = [], [], []
        for k in range(steps):
            if k % guard_every == 0:
                safe, _ = guard.apply(targets, fleet.pos, leader)
            fleet.advance(safe, DT)
            t += DT
            gaps = np.linalg.norm(fleet.pos[:, None] - fleet.pos[None], axis=2)
            min_sep = min(min_sep, float(gaps[np.triu_indices(n, 1)].min()))
            if (k + 1) % sample_every == 0:
                pts.append(fleet.pos.copy())
                vals.append(np.array([g.read(*p, t) for g, p in zip(sensors, fleet.pos,
                                                                     strict=True)]))  # fmt: skip
                drones.append(np.arange(n))
        pts_a, vals_a, drones_a = np.concatenate(pts), np.concatenate(vals), np.concatenate(drones)
        samples += vals_a.size
        all_pts.append(pts_a)
        all_vals.append(vals_a)
        best = np.full(n, -np.inf)
        best_pos = fleet.pos.copy()
        for i in range(n):
            mine = drones_a == i
            j = int(np.argmax(vals_a[mine]))
            best[i], best_pos[i] = vals_a[mine][j], pts_a[mine][j]
        obs = Observation(t, fleet.pos.copy(), fleet.pos - last_pos, best, best_pos, active,
                          pts_a, vals_a, drones_a)  # fmt: skip
        last_pos = fleet.pos.copy()
        targets = plan.step(obs)
        leader = plan.leader
        gbest_pos, gbest_val = plan.gbest
        history.append(gbest_val)
        err = float(np.linalg.norm(plan.estimate - truth))
        trace.append((t, samples, err, float(np.linalg.norm(gbest_pos - truth))))
        spread = float(np.max(np.linalg.norm(fleet.pos - plan.estimate, axis=1)))
        if search_converged(s.convergence, s.mission.separation_m, history, spread, n,
                            plan.settled):  # fmt: skip
            converged = True
            break
    close_t = close_samples = None
    for t_k, samples_k, err_k, _ in trace:
        if err_k > CLOSE_M:
            close_t = close_samples = None
        elif close_t is None:
            close_t, close_samples = t_k, samples_k
    prior = plume.steady_equivalent(s.search.min_ned, s.search.max_ned)
    fit_err = _fit_error(s, prior, np.concatenate(all_pts), np.concatenate(all_vals), truth)
    return {
        "converged": converged,
        "iterations": len(trace),
        "sim_time_s": t,
        "samples": samples,
        "estimate_error_m": trace[-1][2],
        "gbest_error_m": trace[-1][3],
        "fit_error_m": fit_err,
        "close_t_s": close_t,
        "close_samples": close_samples,
        "min_separation_m": min_sep,
        "trace": [(round(a, 2), round(c, 4)) for a, _, c, _ in trace],
    }


def _fit_error(s: Scenario, prior, pts: np.ndarray, vals: np.ndarray, truth: np.ndarray):
    """The source fit's maximum's distance from the truth (m), as the mission fits; None
    when the fit fails."""
    counts = None
    if s.estimate.average_cell_m > 0.0:
        pts, vals, counts = average_by_location(pts, vals, s.estimate.average_cell_m)
    try:
        est = fit_source(pts, vals, prior, s.search.min_ned, s.search.max_ned,
                         unknown=s.estimate.unknown, noise_rel=s.sensor.noise_rel,
                         noise_abs=s.sensor.noise_abs, counts=counts)  # fmt: skip
    except (ValueError, np.linalg.LinAlgError):
        return None
    return float(np.linalg.norm(np.array(est.max_position_ned) - truth))
