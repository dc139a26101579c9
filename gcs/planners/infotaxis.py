"""Bayesian source-term search: a posterior over where the maximum is, infotaxis to sample.

After Vergassola, Villermaux and Shraiman, "'Infotaxis' as a strategy for searching without
gradients", Nature 445 (2007) 406-409 (a posterior over the source position on a grid; move
where the expected information gain about it is largest), and Ristic, Skvortsov and
Gunatilaka, "A study of cognitive strategies for an autonomous search", Information Fusion
28 (2016) 1-9 (source term estimation feeding the search).

Source term: near its maximum the field is modelled as a Gaussian bump in the search box's
free axes, ``ln f(x) = a - (x - c)^T W (x - c)`` with W symmetric positive definite (any
widths, any orientation: a plume's ridge runs along the wind, whatever the box's axes):
exact for the thesis' plume (3.6) on its search plane, and free of the plume's dispersion
model (nothing of the wind or the sigmas is handed to it). For every candidate maximum c on
a grid (the box and as far again beyond each wall: a plume's maximum in a box downwind
of its source is often on the upwind wall, where the bump's centre lies outside) the height
a and the widths W are the weighted least-squares fit to the log readings
(:func:`profile_fit`; the logs of the readings above the floor are first averaged per
``bin_m`` cube, the swarm's readings of one period weighing 1 together, since an unsteady
plume's meander moves it past every drone at once), and the posterior is
``p(c) ~ exp(-SSR(c) / (2 sigma^2))`` (a profile likelihood; cells whose fit is not a
maximum get none). ``sigma^2`` is the larger of the sensor's relative noise squared (plus
``model_rel^2``, per unit of weight) and the best cell's residual variance, so a field the
bump does not fit well (an unsteady plume) widens the posterior instead of fooling it. The
posterior is recomputed from all readings each period, so nothing degenerates; its grid is
re-centred on the posterior (mean +- 4 sigma, at least +- ``step_m``).

Sampling: each drone goes to the candidate point (a step of up to ``step_m`` in each grid
direction, or staying) of largest expected information gain about c under a Gaussian
approximation of the predictive distribution, ``1/2 ln(1 + Var_p[ln f(x)] / s^2(x))``
(:func:`information_gain`) with ``s^2(x) = sigma^2 + (floor / E_p[f(x)])^2``, the floor
being the sensor's absolute noise or ``floor_rel`` of the best reading (a point where the
field is lost in it says nothing); no two drones to points closer than the separation. Once
the posterior of the maximum in the box (each cell's bump's maximum inside the box,
:func:`gcs.planners.gradient.box_maximum`) is narrower than ``settle_m`` (largest
one-sigma, m) the swarm gathers in formation on its mean, which is the planner's estimate
of the maximum.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.planners.base import Observation, Planner
from gcs.planners.formation import formation_targets
from gcs.planners.gradient import box_maximum

__all__ = ["InfotaxisPlanner", "bump_log", "information_gain", "profile_fit"]

GRID_CELLS = 800  # candidate maxima on the grid
PREDICT_CELLS = 200  # the most probable cells predict the maximum and the information


def profile_fit(
    centres: np.ndarray, points: np.ndarray, logs: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted least squares of ``ln f = a - (x - c)^T W (x - c)`` for each of K centres.

    Parameters
    ----------
    centres : (K, d) candidate maxima c, m.
    points : (M, d) where the readings were taken, m.
    logs : (M,) the log readings; ``weights`` (M,) their weights.

    Returns
    -------
    (a (K,), W (K, d, d) symmetric (1/m^2), SSR (K,)): the fitted log height, the widths
    and the weighted sum of squared residuals; SSR is inf where the fit is singular.
    """
    d = centres.shape[1]
    u = points[None, :, :] - centres[:, None, :]  # (K, M, d)
    pairs = [(k, m) for k in range(d) for m in range(k, d)]
    cols = [np.ones(u.shape[:2])]
    cols += [-(1.0 if k == m else 2.0) * u[..., k] * u[..., m] for k, m in pairs]
    design = np.stack(cols, axis=2)  # (K, M, 1 + d(d+1)/2)
    wd = design * weights[None, :, None]
    gram = np.einsum("kmi,kmj->kij", wd, design)
    rhs = np.einsum("kmi,m->ki", wd, logs)
    gram += 1e-12 * np.eye(gram.shape[1]) * np.diagonal(gram, axis1=1, axis2=2)[:, None, :]
    try:
        theta = np.linalg.solve(gram, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.zeros(len(centres)), np.zeros((len(centres), d, d)), np.full(len(centres), np.inf)
    resid = logs[None, :] - np.einsum("kmi,ki->km", design, theta)
    ssr = np.einsum("km,m,km->k", resid, weights, resid)
    w = np.zeros((len(centres), d, d))
    for i, (k, m) in enumerate(pairs, start=1):
        w[:, k, m] = w[:, m, k] = theta[:, i]
    return theta[:, 0], w, ssr


def bump_log(points: np.ndarray, centres: np.ndarray, a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(K, M) ``a - (x - c)^T W (x - c)`` of K bumps at (M, d) points."""
    u = points[None, :, :] - centres[:, None, :]
    return a[:, None] - np.einsum("kmi,kij,kmj->km", u, w, u)


def information_gain(
    predicted: np.ndarray, probability: np.ndarray, noise2: np.ndarray
) -> np.ndarray:
    """Expected information gain (nats) of one reading at each of M points from the cells'
    (K, M) ``predicted`` log values, their (K,) ``probability`` (summing to 1) and the (M,)
    noise variance of a log reading there: ``1/2 ln(1 + Var_p / noise2)``, the mutual
    information of a Gaussian reading of a Gaussian quantity."""
    mean = probability @ predicted
    var = probability @ (predicted - mean) ** 2
    return 0.5 * np.log1p(var / np.maximum(noise2, 1e-300))


def _grid(lo: np.ndarray, hi: np.ndarray, cells: int) -> np.ndarray:
    """(K, d) centres of a regular grid of about ``cells`` cells over the box [lo, hi]."""
    span = np.maximum(hi - lo, 1e-9)
    per_axis = span * (cells / np.prod(span)) ** (1.0 / lo.size)
    counts = np.maximum(1, np.round(per_axis)).astype(int)
    axes = [lo[k] + span[k] * (np.arange(counts[k]) + 0.5) / counts[k] for k in range(lo.size)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, lo.size)


class InfotaxisPlanner(Planner):
    """Grid posterior over the maximum; drones sampled where information is highest.

    Parameters
    ----------
    step_m : the largest move per period, m.
    separation_m : no two drones are sent to points closer than this, m.
    noise_rel, noise_abs : the sensor's noise (the scenario's [sensor]).
    model_rel : the smallest relative misfit allowed the bump model.
    floor_rel : readings below this fraction of the best are left out (and carry no
        information in the sampling rule).
    settle_m : the posterior width (m) at which the swarm gathers on its mean.
    formation_m : the ring radius of that formation, m.
    bin_m : readings are averaged per cube of this side before fitting, m.
    """

    name = "infotaxis"

    def __init__(
        self,
        min_ned: tuple[float, float, float],
        max_ned: tuple[float, float, float],
        n: int,
        seed: int = 0,
        *,
        step_m: float = 4.0,
        separation_m: float = 2.0,
        noise_rel: float = 0.0,
        noise_abs: float = 0.0,
        model_rel: float = 0.05,
        floor_rel: float = 0.02,
        settle_m: float = 0.25,
        formation_m: float = 3.0,
        bin_m: float = 1.0,
    ) -> None:
        super().__init__(min_ned, max_ned, n, seed)
        self.step_m = step_m
        self.separation_m = separation_m
        self.noise_abs = noise_abs
        self.rel2 = noise_rel**2 + model_rel**2
        self.floor_rel = floor_rel
        self.settle_m = settle_m
        self.formation_m = formation_m
        self.bin_m = bin_m
        self._bins: dict[tuple[int, ...], list[float]] = {}  # cube: [sum x.., sum ln, count]
        span = self.hi[self.free] - self.lo[self.free]
        self._ext_lo, self._ext_hi = self.lo[self.free] - span, self.hi[self.free] + span
        self._grid_lo, self._grid_hi = self._ext_lo, self._ext_hi
        self._mean: np.ndarray | None = None
        self._spread = math.inf
        self._leader: int | None = None
        d = int(self.free.sum())
        dirs = np.stack(np.meshgrid(*[[-1.0, 0.0, 1.0]] * d, indexing="ij"), -1).reshape(-1, d)
        dirs = dirs[np.any(dirs != 0.0, axis=1)]
        self._dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)

    # -- the posterior -------------------------------------------------------------------------
    def _add(self, points: np.ndarray, values: np.ndarray) -> None:
        """Bin this period's readings above the floor, together weighing 1 (an unsteady
        plume's meander moves it past every drone at once, so readings of one period share
        their error); a bin keeps [sum w x (3), sum w ln c, sum w, count]."""
        floor = self.floor_rel * max(self.gbest[1], 0.0)
        keep = values > max(floor, 0.0)
        w = 1.0 / max(int(keep.sum()), 1)
        for x, v in zip(points[keep], values[keep], strict=True):
            key = tuple(int(k) for k in np.floor(x / self.bin_m))
            acc = self._bins.setdefault(key, [0.0] * (x.size + 3))
            for k in range(x.size):
                acc[k] += w * x[k]
            acc[-3] += w * math.log(v)
            acc[-2] += w
            acc[-1] += 1.0

    def _data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(bin mean points (M, d), mean log readings (M,), weights (M,), readings per unit
        of weight); bins whose readings have fallen below the floor since are left out."""
        acc = np.array(list(self._bins.values())).reshape(-1, self.free.size + 3)
        weights = acc[:, -2]
        logs = acc[:, -3] / weights
        floor = self.floor_rel * max(self.gbest[1], 0.0)
        keep = logs > math.log(floor) if floor > 0.0 else np.ones(len(logs), bool)
        pts = (acc[:, :-3] / weights[:, None])[:, self.free]
        per_weight = float(acc[:, -1].sum() / weights.sum()) if len(acc) else 1.0
        return pts[keep], logs[keep], weights[keep], per_weight

    def posterior(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
        """(cells (K, d), probability (K,), a (K,), W (K, d, d), sigma^2) of the cells whose
        fit is a maximum on the current grid, or None before the readings can fix a bump."""
        pts, logs, counts, per_weight = self._data()
        d = pts.shape[1]
        if len(logs) < 2 * (d + 1):
            return None
        cells = _grid(self._grid_lo, self._grid_hi, GRID_CELLS)
        a, w, ssr = profile_fit(cells, pts, logs, counts)
        ok = np.isfinite(ssr)
        ok[ok] = np.linalg.eigvalsh(w[ok]).min(axis=1) > 0.0
        if not ok.any():
            return None
        dof = max(1.0, counts.sum() - (1 + d * (d + 1) / 2))
        sigma2 = max(self.rel2 / per_weight, float(ssr[ok].min()) / dof)
        logp = -0.5 * ssr[ok] / sigma2
        p = np.exp(logp - logp.max())
        return cells[ok], p / p.sum(), a[ok], w[ok], sigma2

    def _regrid(self, cells: np.ndarray, p: np.ndarray, w: np.ndarray) -> None:
        """Keep the posterior of the maximum in the box (its mean and largest one-sigma) and
        centre the next grid on the posterior of c: mean +- 4 sigma, at least +- ``step_m``
        (so the estimate can follow the drones) and +- 2 ``bin_m``, within the grid's outer
        bounds."""
        top = np.argsort(p)[::-1][:PREDICT_CELLS]
        q = p[top] / p[top].sum()
        lo, hi = self.lo[self.free] - cells[top], self.hi[self.free] - cells[top]
        inside = cells[top] + box_maximum(np.zeros_like(cells[top]), -2.0 * w[top], lo, hi)
        mean = q @ inside
        self._mean = mean
        self._spread = float(np.sqrt(q @ (inside - mean) ** 2).max())
        centre = p @ cells
        std = np.sqrt(p @ (cells - centre) ** 2)
        half = np.maximum(4.0 * std, max(2.0 * self.bin_m, self.step_m))
        self._grid_lo = np.clip(centre - half, self._ext_lo, self._ext_hi)
        self._grid_hi = np.clip(centre + half, self._ext_lo, self._ext_hi)

    # -- planning ------------------------------------------------------------------------------
    def plan(self, obs: Observation) -> np.ndarray:
        self._add(obs.sample_points, obs.sample_values)
        post = self.posterior()
        if post is None:  # too little to fit a bump: each drone steps toward the best reading
            return self._toward(obs, self.gbest[0])
        cells, p, a, w, sigma2 = post
        self._regrid(cells, p, w)
        if self.settled:
            targets, self._leader = formation_targets(
                self.estimate,
                obs.positions,
                obs.active,
                self.formation_m,
                self.separation_m,
                self.free,
                self.lo,
                self.hi,
            )
            return targets
        self._leader = None
        return self._informative_targets(obs, cells, p, a, w, sigma2)

    def _toward(self, obs: Observation, goal: np.ndarray) -> np.ndarray:
        """Every drone a step of at most ``step_m`` toward ``goal``."""
        step = goal - obs.positions
        dist = np.linalg.norm(step, axis=1, keepdims=True)
        return obs.positions + step * np.minimum(1.0, self.step_m / np.maximum(dist, 1e-9))

    def _informative_targets(
        self,
        obs: Observation,
        cells: np.ndarray,
        p: np.ndarray,
        a: np.ndarray,
        w: np.ndarray,
        sigma2: float,
    ) -> np.ndarray:
        """Each active drone to its most informative candidate, greedily, kept apart."""
        top = np.argsort(p)[::-1][:PREDICT_CELLS]
        prob = p[top] / p[top].sum()
        floor = max(self.noise_abs, self.floor_rel * max(self.gbest[1], 0.0))
        steps = np.concatenate([np.zeros((1, self._dirs.shape[1])), self.step_m * self._dirs,
                                0.5 * self.step_m * self._dirs])  # fmt: skip
        free = self.free
        targets = obs.positions.copy()
        chosen: list[np.ndarray] = []
        for i in np.flatnonzero(obs.active):
            cand = np.clip(obs.positions[i][free] + steps, self.lo[free], self.hi[free])
            log_f = bump_log(cand, cells[top], a[top], w[top])
            expected = prob @ np.exp(log_f)
            lost = np.minimum(floor / np.maximum(expected, 1e-300), 1e150)  # no overflow
            noise2 = sigma2 + lost**2
            gain = information_gain(log_f, prob, noise2)
            for other in chosen:
                gain[np.linalg.norm(cand - other, axis=1) < self.separation_m] = -np.inf
            best = cand[int(np.argmax(gain))]
            chosen.append(best)
            targets[i, free] = best
        return targets

    # -- what the mission reads ----------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray:
        """The posterior mean of the maximum (fixed axes: the box's)."""
        if self._mean is None:
            return self.gbest[0]
        out = self.lo.copy()
        out[self.free] = self._mean
        return out

    @property
    def leader(self) -> int | None:
        """The drone on the formation's centre once gathered, else the best reading's."""
        return self._leader if self._leader is not None else self.gbest_holder

    @property
    def settled(self) -> bool:
        return self._spread <= self.settle_m

    def _state(self) -> dict[str, Any]:
        return {
            "bins": [[list(k), v] for k, v in self._bins.items()],
            "grid": [self._grid_lo.tolist(), self._grid_hi.tolist()],
            "mean": None if self._mean is None else self._mean.tolist(),
            "spread": self._spread,
            "leader": self._leader,
        }

    def _load(self, own: dict[str, Any]) -> None:
        d = int(self.free.sum())
        self._bins = {tuple(int(x) for x in k): [float(x) for x in v] for k, v in own["bins"]}
        lo, hi = (np.array(g, float).reshape(d) for g in own["grid"])
        self._grid_lo, self._grid_hi = lo, hi
        self._mean = None if own["mean"] is None else np.array(own["mean"], float).reshape(d)
        self._spread = float(own["spread"])
        self._leader = None if own["leader"] is None else int(own["leader"])
