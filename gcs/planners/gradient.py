"""Swarm gradient climb: a least-squares quadratic over the drones' readings, climbed in formation.

The swarm flies as one body (:mod:`gcs.planners.formation`: one drone on the centre, the
others on a ring around it) and uses its recent readings together as one spatially spread
sensor, in the manner of the cooperative source-seeking literature (Ogren, Fiorelli and
Leonard, IEEE TAC 49(8) 2004, least-squares gradient estimation over a formation; Bachmayer
and Leonard, CDC 2002). We fit the logarithm of the concentration, since the log of a
Gaussian plume (3.6) is exactly a quadratic in the crosswind and vertical coordinates:

    ``ln c(x) ~ a + g . u + 1/2 u^T H u``,   ``u = x - centre`` in the box's free axes,

to the readings' mean, by quasi-likelihood with a log link (:func:`fit_mean_quadratic`,
started from the weighted linear least squares of the logs, :func:`fit_log_quadratic`; the
swarm's readings of one period together weigh 1): the mean of an unsteady plume's readings
is its time-averaged field (3.6), the mean of their logs is not. Where H is negative
definite the fitted maximum is the Newton point ``centre - H^-1 g``, or the quadratic's
maximum inside the search box when that point lies outside (:func:`quadratic_peak`; a
plume's maximum in a box downwind of its source is often on the box's upwind wall), else the
formation climbs the gradient g; either way the centre moves at most ``step_m`` per period.
The planner's estimate of the maximum is the fitted peak; it is settled when that peak's
one-sigma is small: the larger of the delta method on the fit's covariance
(:func:`peak_sigma`) and the delete-a-block jackknife over blocks of periods
(:func:`block_jackknife_sigma`), which counts the correlation between readings that a
meandering plume brings (every drone sees the same swing at once, and a swing lasts).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from gcs.planners.base import Observation, Planner
from gcs.planners.formation import formation_targets

RING_PER_WIDTH = 0.5  # formation radius per fitted width of the field
MIN_BLOCKS, MAX_BLOCKS = 5, 10  # the block jackknife's number of blocks

__all__ = [
    "GradientPlanner",
    "block_jackknife_sigma",
    "box_maximum",
    "fit_log_quadratic",
    "fit_mean_quadratic",
    "peak_sigma",
    "quadratic_peak",
]


def _design(u: np.ndarray) -> np.ndarray:
    """Columns 1, u_k, and u_k u_l (k < l) and u_k^2 / 2 for the quadratic model."""
    d = u.shape[1]
    cols = [np.ones(len(u))] + [u[:, k] for k in range(d)]
    for k in range(d):
        for m in range(k, d):
            cols.append(0.5 * u[:, k] ** 2 if k == m else u[:, k] * u[:, m])
    return np.stack(cols, axis=1)


def fit_log_quadratic(
    u: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted least squares ``y ~ a + g . u + 1/2 u^T H u`` over (M, d) offsets ``u`` (m).

    ``weights`` (M,) (default 1 each) count how much each point is an independent reading
    (:class:`GradientPlanner` gives the swarm's readings of one period a total weight of 1).

    Returns (a, g (d,), H (d, d) symmetric, cov): ``cov`` is the covariance of the
    coefficients (a, g, then H's upper triangle row by row),
    ``s^2 (A^T W A)^-1`` with ``s^2 = sum w r^2 / (sum w - p)``. Exact for data from a
    quadratic; ValueError when there are too few points or they do not span the d axes."""
    d = u.shape[1]
    n_params = 1 + d + d * (d + 1) // 2
    w = np.ones(len(y)) if weights is None else np.asarray(weights, float)
    if len(y) < n_params + 1 or w.sum() <= n_params:
        raise ValueError(f"need more than {n_params} points, got {len(y)}")
    a_mat = _design(u)
    root = np.sqrt(w)
    coef, _, rank, _ = np.linalg.lstsq(a_mat * root[:, None], y * root, rcond=None)
    if rank < n_params:
        raise ValueError("the points do not span the quadratic")
    resid = y - a_mat @ coef
    s2 = float(w @ resid**2) / (w.sum() - n_params)
    cov = s2 * np.linalg.inv((a_mat * w[:, None]).T @ a_mat)
    g = coef[1 : 1 + d]
    h = np.zeros((d, d))
    i = 1 + d
    for k in range(d):
        for m in range(k, d):
            h[k, m] = h[m, k] = coef[i]
            i += 1
    return float(coef[0]), g, h, cov


def fit_mean_quadratic(
    u: np.ndarray,
    y: np.ndarray,
    weights: np.ndarray | None = None,
    floor_rel: float = 0.05,
    iterations: int = 25,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """The same log-quadratic, fitted to the readings' MEAN: ``E y = exp(a + g . u + 1/2 u^T
    H u)``, by quasi-likelihood with a log link and the variance function ``V(mu) = mu``
    (a generalised linear model fitted by iteratively reweighted least squares: Wedderburn,
    Biometrika 61(3) 1974; McCullagh and Nelder, Generalized Linear Models, 2nd ed. 1989,
    ch. 2.5 and 9).

    Unlike :func:`fit_log_quadratic` it takes every reading, zeros included, and is unbiased
    for a fluctuating field: the log of an intermittent reading's mean is not the mean of
    its logs (an unsteady plume's readings near the edge are mostly small or zero, so a fit
    of the logs of the readings above a floor is pulled toward where the plume was seldom).
    Only the mean model has to hold (here: the time-averaged plume (3.6) is a Gaussian, its
    log a quadratic), not the readings' distribution.

    Starts from :func:`fit_log_quadratic` on the readings above ``floor_rel`` of the largest
    and iterates ``z = eta + (y - mu) / mu`` regressed with weights ``w mu``; ``cov`` is
    ``phi (A^T W A)^-1`` with the Pearson dispersion ``phi = sum w (y - mu)^2 / mu /
    (sum w - p)``. Returns (a, g, H, cov) as :func:`fit_log_quadratic`; ValueError when the
    readings cannot fix it (too few, not spanning, or the iteration does not settle)."""
    y = np.asarray(y, float)
    w = np.ones(len(y)) if weights is None else np.asarray(weights, float)
    pos = y > max(floor_rel * y.max(initial=0.0), 0.0)
    a, g, h, _ = fit_log_quadratic(u[pos], np.log(y[pos]), w[pos])
    d = u.shape[1]
    design = _design(u)
    n_params = design.shape[1]
    coef = np.concatenate([[a], g, h[np.triu_indices(d)]])
    for _ in range(iterations):
        eta = design @ coef
        if not np.all(np.isfinite(eta)) or eta.max() > 700.0:
            raise ValueError("the mean fit diverged")
        mu = np.exp(eta)
        z = eta + (y - mu) / mu
        wd = design * (w * mu)[:, None]
        gram = wd.T @ design
        if np.linalg.cond(gram) > 1e14:
            raise ValueError("the points do not span the quadratic")
        nxt = np.linalg.solve(gram, wd.T @ z)
        done = np.allclose(nxt, coef, rtol=1e-8, atol=1e-10)
        coef = nxt
        if done:
            break
    else:
        raise ValueError("the mean fit did not settle")
    mu = np.exp(design @ coef)
    phi = float(w @ ((y - mu) ** 2 / mu)) / max(w.sum() - n_params, 1e-9)
    cov = phi * np.linalg.inv((design * (w * mu)[:, None]).T @ design)
    g = coef[1 : 1 + d]
    h = np.zeros((d, d))
    h[np.triu_indices(d)] = coef[1 + d :]
    h = h + np.triu(h, 1).T
    return float(coef[0]), g, h, cov


def block_jackknife_sigma(
    u: np.ndarray,
    y: np.ndarray,
    weights: np.ndarray,
    periods: np.ndarray,
    block_periods: int,
    floor_rel: float,
    lo: np.ndarray,
    hi: np.ndarray,
) -> np.ndarray:
    """(d,) one-sigma of the fitted maximum (:func:`fit_mean_quadratic`, then
    :func:`quadratic_peak` in the box ``lo <= u <= hi``) by the delete-a-block jackknife over
    K consecutive blocks of at least ``block_periods`` periods each (K at most
    ``MAX_BLOCKS``: longer blocks as the window fills) (Kunsch, Ann. Statist. 17(3) 1989; the
    moving-block variant of the jackknife for dependent data): ``(K - 1) / K sum_k (p_k -
    p_mean)^2`` over the K fits that each leave one block out. Readings of a meandering
    plume are correlated over many periods (every drone sees the same swing at once and a
    swing lasts), which the fit's own covariance does not know: the block jackknife counts
    what that correlation does to the peak, given blocks longer than it lasts. inf with
    fewer than ``MIN_BLOCKS`` blocks or when a leave-one-out fit has no maximum."""
    count = int(periods.max(initial=-1)) + 1
    k_blocks = min(count // block_periods, MAX_BLOCKS)
    if k_blocks < MIN_BLOCKS:
        return np.full(u.shape[1], np.inf)
    block = np.minimum(periods * k_blocks // count, k_blocks - 1)
    peaks = []
    for k in range(k_blocks):
        keep = block != k
        try:
            _, g, h, _ = fit_mean_quadratic(u[keep], y[keep], weights[keep], floor_rel)
        except (ValueError, np.linalg.LinAlgError):
            return np.full(u.shape[1], np.inf)
        peak = quadratic_peak(g, h, lo, hi)
        if peak is None:
            return np.full(u.shape[1], np.inf)
        peaks.append(peak)
    p = np.array(peaks)
    return np.sqrt((k_blocks - 1) / k_blocks * ((p - p.mean(axis=0)) ** 2).sum(axis=0))


def peak_sigma(g: np.ndarray, h: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(d,) one-sigma of the peak ``-H^-1 g`` of a fit of :func:`fit_log_quadratic`, by
    the delta method: ``du = -H^-1 (dg + dH u)`` for each coefficient, then ``J cov J^T``."""
    d = g.size
    hinv = np.linalg.inv(h)
    u = -hinv @ g
    jac = np.zeros((d, cov.shape[0]))
    jac[:, 1 : 1 + d] = -hinv
    i = 1 + d
    for k in range(d):
        for m in range(k, d):
            dh = np.zeros((d, d))
            dh[k, m] = dh[m, k] = 1.0
            jac[:, i] = -hinv @ (dh @ u)
            i += 1
    return np.sqrt(np.clip(np.diag(jac @ cov @ jac.T), 0.0, None))


def box_maximum(g: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """For K concave quadratics ``g_k . u + 1/2 u^T H_k u`` ((K, d) g, (K, d, d) negative
    definite H), each one's maximum inside the box ``lo <= u <= hi`` ((d,) or (K, d)): by
    projected gradient ascent (step ``1 / |lambda_max|`` per quadratic, which converges for
    a concave quadratic) from the clipped unconstrained maximum ``-H^-1 g``. (K, d)."""
    u = np.clip(-np.linalg.solve(h, g[..., None])[..., 0], lo, hi)
    rate = 1.0 / np.abs(np.linalg.eigvalsh(h)).max(axis=1)
    for _ in range(500):
        nxt = np.clip(u + rate[:, None] * (g + np.einsum("kij,kj->ki", h, u)), lo, hi)
        if np.allclose(nxt, u, rtol=0.0, atol=1e-9):
            break
        u = nxt
    return u


def quadratic_peak(
    g: np.ndarray, h: np.ndarray, lo: np.ndarray | None = None, hi: np.ndarray | None = None
) -> np.ndarray | None:
    """The maximum of ``g . u + 1/2 u^T H u`` when H is negative definite (else None):
    ``-H^-1 g``, or with bounds ``lo <= u <= hi`` the maximum inside that box
    (:func:`box_maximum`)."""
    if np.linalg.eigvalsh(h).max() >= 0.0:
        return None
    if lo is None or hi is None:
        return -np.linalg.solve(h, g)
    return box_maximum(g[None], h[None], lo, hi)[0]


class GradientPlanner(Planner):
    """Climb the swarm's joint log-quadratic fit in formation.

    Parameters
    ----------
    step_m : the centre's largest move per period, m.
    formation_m : the smallest ring radius (widened to keep ``separation_m`` between drones),
        m; once the fit has a maximum the ring is ``RING_PER_WIDTH`` of the fitted field's
        narrowest width (``sigma = (-1/lambda_min(H))^1/2``), up to 4 ``formation_m``: a flat
        peak is only told from noise over a wide ring (the curvature's error falls as 1/r^2);
        settled, the swarm gathers on ``formation_m`` again.
    separation_m : the separation guard's distance, m.
    window : how many periods of readings are fitted together.
    fit_radius_m : only readings this close to the centre are fitted, m.
    floor_rel : the log fit that starts the mean fit leaves out readings below this
        fraction of the largest (the log of a reading lost in noise or of zero says nothing).
    settle_m : settled when the fitted maximum's one-sigma (the larger of
        :func:`peak_sigma` and :func:`block_jackknife_sigma`, largest over the free axes; 0
        on an axis where it sits on the box's wall) is at most this.
    block_periods : the block jackknife's shortest block, periods (at least ``MIN_BLOCKS``
        of them before the search can settle).
    """

    name = "gradient"

    def __init__(
        self,
        min_ned: tuple[float, float, float],
        max_ned: tuple[float, float, float],
        n: int,
        seed: int = 0,
        *,
        step_m: float = 4.0,
        formation_m: float = 3.0,
        separation_m: float = 2.0,
        window: int = 200,
        fit_radius_m: float = 15.0,
        floor_rel: float = 0.05,
        settle_m: float = 0.25,
        block_periods: int = 10,
    ) -> None:
        super().__init__(min_ned, max_ned, n, seed)
        self.block_periods = block_periods
        self.step_m = step_m
        self.formation_m = formation_m
        self.separation_m = separation_m
        self.fit_radius_m = fit_radius_m
        self.floor_rel = floor_rel
        self.settle_m = settle_m
        self._window: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=window)
        self._centre: np.ndarray | None = None
        self._estimate: np.ndarray | None = None
        self._sigma = math.inf  # one-sigma of the estimate, m
        self._ring = formation_m  # the formation's radius now, m
        self._leader: int | None = None

    def _readings(
        self, centre: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The window's readings within ``fit_radius_m`` of ``centre``: (points (M, 3), values
        (M,), weights (M,): 1 / the number of such readings in the same period, periods (M,):
        the period each was taken in, 0 the oldest in the window). A period's
        readings weigh 1 together: an unsteady plume's meander moves it past every drone at
        once, so readings of one period share their error."""
        pts = np.concatenate([p for p, _ in self._window])
        vals = np.concatenate([v for _, v in self._window])
        groups = np.concatenate([np.full(len(v), k) for k, (_, v) in enumerate(self._window)])
        keep = np.linalg.norm(pts - centre, axis=1) <= self.fit_radius_m
        _, inverse, counts = np.unique(groups[keep], return_inverse=True, return_counts=True)
        return pts[keep], vals[keep], 1.0 / counts[inverse.reshape(-1)], groups[keep]

    def _fitted_goal(self, centre: np.ndarray) -> tuple[np.ndarray, bool] | None:
        """Where the fit says to go from ``centre`` and whether that is its maximum (True,
        its one-sigma kept in ``_sigma``) or a step up its gradient (False); None when the
        readings cannot be fitted. The fit is :func:`fit_mean_quadratic` (the field's mean),
        started from :func:`fit_log_quadratic` of the readings above ``floor_rel`` of the
        largest (the log of a reading lost in noise or of zero says nothing)."""
        pts, vals, weights, periods = self._readings(centre)
        free = self.free
        u = (pts - centre)[:, free]
        try:
            _, g, h, cov = fit_mean_quadratic(u, vals, weights, self.floor_rel)
        except (ValueError, np.linalg.LinAlgError):
            return None
        goal = centre.copy()
        lo, hi = self.lo[free] - centre[free], self.hi[free] - centre[free]
        peak = quadratic_peak(g, h, lo, hi)
        if peak is not None and np.linalg.norm(peak) <= 2.0 * self.fit_radius_m:
            goal[free] += peak
            on_wall = (peak <= lo + 1e-6) | (peak >= hi - 1e-6)
            sigma = np.where(on_wall, 0.0, peak_sigma(g, h, cov))
            if sigma.max() <= self.settle_m:  # the model's sigma is small: is it honest?
                blocks = block_jackknife_sigma(u, vals, weights, periods, self.block_periods,
                                               self.floor_rel, lo, hi)  # fmt: skip
                sigma = np.maximum(sigma, np.where(on_wall, 0.0, blocks))
            self._sigma = float(sigma.max())
            width = float(np.sqrt(-1.0 / np.linalg.eigvalsh(h).min()))  # the narrowest sigma
            self._ring = min(max(RING_PER_WIDTH * width, self.formation_m), 4 * self.formation_m)
            return goal, True
        norm = float(np.linalg.norm(g))
        if norm == 0.0:
            return None
        goal[free] += self.step_m * g / norm
        return goal, False

    def plan(self, obs: Observation) -> np.ndarray:
        self._window.append((obs.sample_points, obs.sample_values))
        if self._centre is None:
            known = obs.active & np.isfinite(obs.readings)
            self._centre = self.gbest[0] if known.any() else obs.positions[obs.active].mean(axis=0)
        fitted = self._fitted_goal(self._centre)
        goal, is_peak = (self.gbest[0], False) if fitted is None else fitted
        if not is_peak:
            self._sigma = math.inf
        goal = np.clip(goal, self.lo, self.hi)
        move = goal - self._centre
        dist = float(np.linalg.norm(move))
        if dist > self.step_m:
            move *= self.step_m / dist
        self._centre = self._centre + move
        self._estimate = goal if is_peak else self._centre.copy()
        targets, self._leader = formation_targets(
            self._centre,
            obs.positions,
            obs.active,
            self.formation_m if self.settled else self._ring,
            self.separation_m,
            self.free,
            self.lo,
            self.hi,
        )
        return targets

    @property
    def estimate(self) -> np.ndarray:
        return self.gbest[0] if self._estimate is None else self._estimate.copy()

    @property
    def leader(self) -> int | None:
        """The drone on the formation's centre."""
        return self._leader

    @property
    def settled(self) -> bool:
        return self._sigma <= self.settle_m

    def _state(self) -> dict[str, Any]:
        def plain(a: np.ndarray | None) -> list | None:
            return None if a is None else a.tolist()

        return {
            "window": [[p.tolist(), v.tolist()] for p, v in self._window],
            "centre": plain(self._centre),
            "estimate": plain(self._estimate),
            "sigma": self._sigma,
            "ring": self._ring,
            "leader": self._leader,
        }

    def _load(self, own: dict[str, Any]) -> None:
        def array(a: list | None) -> np.ndarray | None:
            return None if a is None else np.array(a, float).reshape(3)

        self._window.clear()
        for p, v in own["window"]:
            self._window.append((np.array(p, float).reshape(-1, 3), np.array(v, float)))
        self._centre, self._estimate = array(own["centre"]), array(own["estimate"])
        self._sigma = float(own["sigma"])
        self._ring = float(own["ring"])
        self._leader = None if own["leader"] is None else int(own["leader"])
