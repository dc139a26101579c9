"""Source estimate: the Gaussian plume (3.6) fitted to the gas samples by least squares.

Always fitted: the source's crosswind offset from the scenario's stack base (m), the stack
height H (m) and the strength Q (as log Q). Fitted only when the scenario says they are
unknown (``unknown``, see :data:`UNKNOWNS`): the dispersion (``"sigma"``: log sigma_y and
log sigma_z of a constant-sigma plume, or for a plume with a stability class the class
A-F, chosen by the lowest cost with the others fitted for each) and the wind direction
(``"wind_direction"``, kept in the range that puts the whole search box downwind of the
stack, :func:`downwind_directions`: the scenario's premise that the plume is in the box;
without it, samples all on one side of the peak in a plane fit a turned wind whose upwind
edge lies between them and the peak as well as the true one). Everything else is given
by the scenario's ``[plume]``: the wind speed U (Q/U is all the field fixes, so Q is
reported at the given U), the stack base, the initial sigmas, the reflection term, and the
unknowns' values only where they are given. No fitted value starts from the scenario's
own (possibly true) value: crosswind offset and H start at the strongest reading, Q is
solved linearly for each start, the sigmas and the direction from a grid of starts
screened by cost, the best few refined.

Weights: with a sensor noise model (``noise_rel``, ``noise_abs``: one-sigma, as
``[sensor]``) each residual is divided by the noise expected at the fitted value (iterated
twice, so the weights come from the model and not from the noisy reading); without one,
by the largest reading. ``counts`` weights averaged samples (:func:`average_by_location`).

Uncertainties: ``cov = s^2 (J^T J)^+`` with J the Jacobian of the weighted residuals at
the optimum (central differences) and ``s^2 = 2 cost / (m - p)``. A parameter the samples
cannot fix (a null direction of J: e.g. in one vertical plane just downwind of the stack,
a turn of the wind and a crosswind shift of the source look alike) gets no sigma and is
listed in ``not_identifiable``; the peak's position is still determined, and its sigma is
propagated from the covariance (delta method).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np

from protocol.plume import STABILITY_CLASSES, GaussianPlume
from protocol.scenario import ESTIMATE_UNKNOWNS

__all__ = ["UNKNOWNS", "SourceEstimate", "average_by_location", "downwind_directions", "fit_source"]

UNKNOWNS = ESTIMATE_UNKNOWNS
_SIGMA_STARTS_M = (3.0, 8.0, 20.0, 50.0, 120.0)
_WIND_STEP_DEG = 30.0
_WIND_STARTS_DEG = [float(w) for w in range(0, 360, 30)]
_LOG_SIGMA_BOUNDS = (math.log(0.1), math.log(1e4))
_REFINED_STARTS = 3
_NULL_RCOND = 1e-6  # singular values of the column-scaled Jacobian below this are null
_NULL_SHARE = 1e-8  # a parameter with more of its unit vector in the null space is not fixed
_PEAK_STEP_M = 0.01  # finite-difference step of the field around its peak
_WEIGHT_FLOOR = 1e-4  # of the largest reading: no residual weighs more than that


@dataclass(frozen=True, slots=True)
class SourceEstimate:
    """The fitted source, all in the mission frame (NED, m) and Q's unit.

    Attributes
    ----------
    position_ned : the stack's outlet (base shifted crosswind, lifted by H).
    q, crosswind_m, stack_height : Q, the crosswind offset of the source from the assumed
        base (m, along the fitted wind's crosswind axis) and H (m).
    sigma_y, sigma_z : the constant dispersion coefficients (m), fitted or given; None for a
        plume with a stability class.
    stability_class : the class (fitted or given), or None.
    wind_to_deg : the wind direction (degrees clockwise from north, toward), fitted or given.
    fitted : the names of the fitted parameters; ``given`` the scenario's values used as known.
    sigma : one-sigma uncertainty per fitted name (None: not identifiable).
    not_identifiable : fitted names the samples cannot fix.
    class_delta_chi2 : for a fitted class, each class's chi^2 above the best one's.
    max_position_ned, max_concentration : where the fitted plume peaks in the search box;
        ``max_sigma_m`` the peak position's one-sigma per axis (n, e, d), m.
    samples : how many samples (or averaged cells) were fitted; ``cost`` the final half sum
        of squared weighted residuals.
    """

    position_ned: tuple[float, float, float]
    q: float
    crosswind_m: float
    stack_height: float
    sigma_y: float | None
    sigma_z: float | None
    stability_class: str | None
    wind_to_deg: float
    fitted: tuple[str, ...]
    given: dict
    sigma: dict
    not_identifiable: tuple[str, ...]
    class_delta_chi2: dict | None
    max_position_ned: tuple[float, float, float]
    max_concentration: float
    max_sigma_m: tuple[float, float, float]
    samples: int
    cost: float

    @property
    def q_sigma(self) -> float | None:
        return self.sigma["q"]

    @property
    def crosswind_sigma(self) -> float | None:
        return self.sigma["crosswind_m"]

    @property
    def stack_height_sigma(self) -> float | None:
        return self.sigma["stack_height_m"]

    def to_json(self) -> dict:
        """The summary.json form (DESIGN.md: position_ned, q, sigma, max_position_ned; and
        what was fitted and what was given)."""
        return {
            "position_ned": list(self.position_ned),
            "q": self.q,
            "sigma": dict(self.sigma),
            "crosswind_m": self.crosswind_m,
            "stack_height_m": self.stack_height,
            "sigma_y_m": self.sigma_y,
            "sigma_z_m": self.sigma_z,
            "stability_class": self.stability_class,
            "wind_to_deg": self.wind_to_deg,
            "fitted": list(self.fitted),
            "given": dict(self.given),
            "not_identifiable": list(self.not_identifiable),
            "class_delta_chi2": self.class_delta_chi2,
            "max_position_ned": list(self.max_position_ned),
            "max_sigma_m": list(self.max_sigma_m),
            "max_concentration": self.max_concentration,
            "samples": self.samples,
        }


def average_by_location(
    points_ned: np.ndarray, values: np.ndarray, cell_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Average samples per cube of side ``cell_m`` (m), for a fit on time-averaged readings.

    An unsteady (filament) plume's readings at one place fluctuate about the time-averaged
    field that (3.6) describes; the mean of a cell's readings estimates it there.

    Returns
    -------
    points : (K, 3) the mean sample position in each occupied cell, NED m.
    means : (K,) the mean reading there.
    counts : (K,) how many readings each mean holds (pass as ``counts`` to :func:`fit_source`).
    """
    if not cell_m > 0.0:
        raise ValueError(f"averaging cell must be positive, got {cell_m!r} m")
    pts = np.asarray(points_ned, float).reshape(-1, 3)
    vals = np.asarray(values, float).reshape(-1)
    _, cell, counts = np.unique(
        np.floor(pts / cell_m).astype(np.int64), axis=0, return_inverse=True, return_counts=True
    )
    cell = cell.reshape(-1)
    sums = np.zeros((len(counts), 4))
    np.add.at(sums, cell, np.column_stack([pts, vals]))
    means = sums / counts[:, None]
    return means[:, :3], means[:, 3], counts.astype(float)


@dataclass(frozen=True, slots=True)
class _Layout:
    """Which parameters are free and how a parameter vector becomes a plume.

    Vector: [crosswind_m, stack_height_m, log q, (log sigma_y, log sigma_z), (wind rad)]."""

    prior: GaussianPlume
    fit_sigmas: bool
    fit_wind: bool
    wind_range_deg: tuple[float, float] = (-math.inf, math.inf)

    @property
    def names(self) -> tuple[str, ...]:
        names = ("crosswind_m", "stack_height_m", "q")
        names += ("sigma_y_m", "sigma_z_m") if self.fit_sigmas else ()
        return names + (("wind_to_deg",) if self.fit_wind else ())

    def wind_deg(self, p: np.ndarray) -> float:
        return math.degrees(p[-1]) if self.fit_wind else self.prior.wind_to_deg

    def plume(self, p: np.ndarray) -> GaussianPlume:
        source = np.asarray(self.prior.source_ned) + p[0] * _crosswind_unit(self.wind_deg(p))
        changes = {
            "source_ned": tuple(source),
            "stack_height": max(float(p[1]), 0.0),
            "q": math.exp(p[2]),
            "wind_to_deg": self.wind_deg(p) % 360.0,
        }
        if self.fit_sigmas:
            changes |= {"sigma_y": math.exp(p[3]), "sigma_z": math.exp(p[4])}
        return dataclasses.replace(self.prior, **changes)

    def bounds(self) -> tuple[list[float], list[float]]:
        lower, upper = [-1e4, 0.0, -np.inf], [1e4, 1e4, np.inf]
        if self.fit_sigmas:
            lower += [_LOG_SIGMA_BOUNDS[0]] * 2
            upper += [_LOG_SIGMA_BOUNDS[1]] * 2
        if self.fit_wind:
            lower.append(math.radians(self.wind_range_deg[0]))
            upper.append(math.radians(self.wind_range_deg[1]))
        return lower, upper

    def starts(self, best_ned: np.ndarray) -> list[np.ndarray]:
        """Start vectors (log q still 0): crosswind offset and H at the strongest reading,
        the sigmas and the wind from the grids when free."""
        sigmas = itertools.product(_SIGMA_STARTS_M, repeat=2) if self.fit_sigmas else [()]
        winds = [self.prior.wind_to_deg]
        if self.fit_wind:
            lo, hi = self.wind_range_deg
            k = math.ceil((hi - lo) / _WIND_STEP_DEG) if math.isfinite(hi - lo) else 0
            winds = [lo + (hi - lo) * (i + 0.5) / k for i in range(k)] or _WIND_STARTS_DEG
        out = []
        for sig, wind in itertools.product(list(sigmas), winds):
            rel = best_ned - np.asarray(self.prior.source_ned)
            p = [float(rel @ _crosswind_unit(wind)), max(float(-rel[2]), 0.0), 0.0]
            p += [math.log(s) for s in sig]
            p += [math.radians(wind)] if self.fit_wind else []
            out.append(np.array(p))
        return out


def downwind_directions(
    base_ned: tuple[float, float, float],
    search_min: tuple[float, float, float],
    search_max: tuple[float, float, float],
) -> tuple[float, float]:
    """The wind directions (degrees toward, clockwise from north; lo < hi, unwrapped) that
    put every corner of the search box downwind of the stack base (x > 0 in (3.6)'s frame):
    the scenario's premise that the plume is in the box. A corner at azimuth a is downwind
    for directions within 90 degrees of a. Unbounded (-inf, inf) when no direction does it
    (the box surrounds the stack)."""
    rel = [(n - base_ned[0], e - base_ned[1]) for n in (search_min[0], search_max[0])
           for e in (search_min[1], search_max[1])]  # fmt: skip
    if any(math.hypot(*r) < 1e-9 for r in rel):
        return -math.inf, math.inf
    mean = np.mean(rel, axis=0)
    ref = math.degrees(math.atan2(mean[1], mean[0]))
    off = [(math.degrees(math.atan2(e, n)) - ref + 180.0) % 360.0 - 180.0 for n, e in rel]
    lo, hi = ref + max(off) - 90.0, ref + min(off) + 90.0
    return (lo, hi) if hi - lo > 1e-6 else (-math.inf, math.inf)


def _crosswind_unit(wind_to_deg: float) -> np.ndarray:
    w = math.radians(wind_to_deg)
    # plume-frame y in NED (see GaussianPlume.to_plume_frame): y = n sin w - e cos w
    return np.array([math.sin(w), -math.cos(w), 0.0])


def fit_source(
    points_ned: np.ndarray,
    values: np.ndarray,
    prior: GaussianPlume,
    search_min: tuple[float, float, float],
    search_max: tuple[float, float, float],
    *,
    unknown: Collection[str] = (),
    noise_rel: float = 0.0,
    noise_abs: float = 0.0,
    counts: np.ndarray | None = None,
) -> SourceEstimate:
    """Fit the plume (3.6) to samples and report the estimate with uncertainties.

    Parameters
    ----------
    points_ned : (M, 3) where each sample was taken, NED m.
    values : (M,) the concentrations measured there (finite).
    prior : the scenario's plume: its form (constant sigmas or a class, reflection), wind
        speed and stack base are given; so are its sigmas and wind direction unless named
        in ``unknown``. Its Q, H and source offset are never used.
    search_min, search_max : the search box (for the fitted plume's maximum), NED m.
    unknown : a subset of :data:`UNKNOWNS` to fit as well.
    noise_rel, noise_abs : the sensor's one-sigma noise (relative, and absolute in Q's unit
        per m^3); both 0: weigh every sample alike.
    counts : (M,) how many readings each value averages (default 1 each).

    Raises
    ------
    ValueError : bad input (shapes, non-finite values, an unknown name, too few samples).
    """
    pts = np.asarray(points_ned, float).reshape(-1, 3)
    vals = np.asarray(values, float).reshape(-1)
    n_of = np.ones(len(vals)) if counts is None else np.asarray(counts, float).reshape(-1)
    if len(pts) != len(vals) or len(n_of) != len(vals):
        raise ValueError("points, values and counts must have one row per sample")
    if not (np.isfinite(pts).all() and np.isfinite(vals).all() and (n_of > 0).all()):
        raise ValueError("samples must be finite and counts positive")
    bad = sorted(set(unknown) - set(UNKNOWNS))
    if bad:
        raise ValueError(f"cannot fit {', '.join(bad)} (known: {', '.join(UNKNOWNS)})")
    fit_class = "sigma" in unknown and prior.stability_class is not None
    layouts = [
        _Layout(
            dataclasses.replace(prior, stability_class=c) if fit_class else prior,
            fit_sigmas="sigma" in unknown and not fit_class,
            fit_wind="wind_direction" in unknown,
            wind_range_deg=downwind_directions(prior.source_ned, search_min, search_max),
        )
        for c in (STABILITY_CLASSES if fit_class else [prior.stability_class])
    ]
    n_params = len(layouts[0].names)
    if len(vals) <= n_params:
        raise ValueError(f"need more than {n_params} samples to fit, got {len(vals)}")
    peak = float(vals.max())
    if not peak > 0.0:
        raise ValueError("no positive reading to fit the plume to")
    fits = [_fit_layout(layout, pts, vals, n_of, noise_rel, noise_abs) for layout in layouts]
    best = min(range(len(fits)), key=lambda i: fits[i][1].cost)
    layout, result, weights = fits[best]
    dof = max(1, len(vals) - n_params)
    s2 = 2.0 * result.cost / dof
    class_chi2 = None
    if fit_class:
        class_chi2 = {
            lay.prior.stability_class: 2.0 * (res.cost - result.cost) / s2 for lay, res, _ in fits
        }

    def residuals(p: np.ndarray) -> np.ndarray:
        return weights * (layout.plume(p).concentration_grid(pts) - vals)

    cov, null_index = _covariance(_jacobian(residuals, result.x), s2)
    null = {layout.names[i] for i in null_index}
    fitted = layout.plume(result.x)
    max_pos, max_val = fitted.true_maximum(search_min, search_max)
    max_sigma = _peak_sigma(layout, result.x, cov, max_pos, search_min, search_max)
    sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    # derivatives of the reported values by the internal ones: q = e^lq, sigma = e^ls, deg
    scale = [1.0, 1.0, fitted.q]
    scale += [fitted.sigma_y, fitted.sigma_z] if layout.fit_sigmas else []
    scale += [math.degrees(1.0)] if layout.fit_wind else []
    sigma = {
        name: None if name in null else float(s * k)
        for name, s, k in zip(layout.names, sig, scale, strict=True)
    }
    outlet = np.asarray(fitted.source_ned) - np.array([0.0, 0.0, fitted.stack_height])
    constant = fitted.stability_class is None
    return SourceEstimate(
        position_ned=tuple(float(v) for v in outlet),
        q=float(fitted.q),
        crosswind_m=float(result.x[0]),
        stack_height=float(fitted.stack_height),
        sigma_y=float(fitted.sigma_y) if constant else None,
        sigma_z=float(fitted.sigma_z) if constant else None,
        stability_class=fitted.stability_class,
        wind_to_deg=float(fitted.wind_to_deg),
        fitted=layout.names + (("stability_class",) if fit_class else ()),
        given=_given(prior, unknown, layout.wind_range_deg),
        sigma=sigma,
        not_identifiable=tuple(n for n in layout.names if n in null),
        class_delta_chi2=class_chi2,
        max_position_ned=max_pos,
        max_concentration=float(max_val),
        max_sigma_m=max_sigma,
        samples=len(vals),
        cost=float(result.cost),
    )


def _noise(model: np.ndarray, peak: float, noise_rel: float, noise_abs: float) -> np.ndarray:
    """One-sigma noise expected at each model value (floored), or the peak without a model."""
    if noise_rel == 0.0 and noise_abs == 0.0:
        return np.full(len(model), peak)
    return noise_rel * np.abs(model) + noise_abs + _WEIGHT_FLOOR * peak


def _fit_layout(layout: _Layout, pts, vals, n_of, noise_rel, noise_abs):
    """The best least-squares fit for one layout: the starts screened with Q solved
    linearly, the best few refined, then the weights re-computed from the fitted model
    twice. Returns (layout, scipy result, weights)."""
    peak = float(vals.max())
    weights = np.sqrt(n_of) / _noise(vals, peak, noise_rel, noise_abs)
    screened = []
    for start in layout.starts(pts[int(np.argmax(vals))]):
        unit = layout.plume(start).concentration_grid(pts) * weights
        denom = float(unit @ unit)
        q = float(unit @ (weights * vals)) / denom if denom > 0.0 else 0.0
        if q > 0.0:
            start[2] = math.log(q)
            screened.append((float(np.sum((q * unit - weights * vals) ** 2)), start))
    if not screened:
        raise ValueError("no start of the fit sees any of the samples")
    screened.sort(key=lambda item: item[0])
    lower, upper = layout.bounds()
    from scipy.optimize import least_squares  # 0.5 s CPU: kept off the ground station's start

    def solve(x0: np.ndarray, w: np.ndarray):
        x0 = np.clip(x0, np.array(lower) + 1e-9, np.array(upper) - 1e-9)
        return least_squares(
            lambda p: w * (layout.plume(p).concentration_grid(pts) - vals),
            x0,
            bounds=(lower, upper),
            x_scale="jac",
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
        )

    result = min((solve(x0, weights) for _, x0 in screened[:_REFINED_STARTS]), key=lambda r: r.cost)
    if noise_rel > 0.0 or noise_abs > 0.0:
        for _ in range(2):
            model = layout.plume(result.x).concentration_grid(pts)
            weights = np.sqrt(n_of) / _noise(model, peak, noise_rel, noise_abs)
            result = solve(result.x, weights)
    return layout, result, weights


def _jacobian(fun, x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``fun`` at ``x``."""
    cols = []
    for i in range(len(x)):
        h = 1e-5 * max(1.0, abs(x[i]))
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] -= h
        cols.append((fun(up) - fun(down)) / (2.0 * h))
    return np.column_stack(cols)


def _covariance(jac: np.ndarray, s2: float) -> tuple[np.ndarray, set[int]]:
    """``s^2 (J^T J)^+`` through the SVD of the column-scaled J, and the indices of the
    parameters with a share in a null direction."""
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0.0] = 1.0
    _, s, vt = np.linalg.svd(jac / norms, full_matrices=False)
    keep = s > _NULL_RCOND * s[0]
    inv = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    cov = s2 * inv / np.outer(norms, norms)
    null_share = (vt[~keep] ** 2).sum(axis=0)
    return cov, {i for i, share in enumerate(null_share) if share > _NULL_SHARE}


def _peak_sigma(layout, x, cov, peak, search_min, search_max) -> tuple[float, float, float]:
    """One-sigma of the fitted peak's position per axis (n, e, d), m, by the delta method.

    At an interior maximum the gradient g of the field in the free axes vanishes, so its
    shift with the parameters is ``dpeak/dp = -H^-1 dg/dp`` (H the field's Hessian there);
    g and H by central differences of the field, then ``var = diag(D cov D^T)``. Axes on
    which the peak lies on the search box's face (or the box is flat) get 0."""
    peak = np.asarray(peak, float)
    free = [i for i in range(3) if search_min[i] + 1e-6 < peak[i] < search_max[i] - 1e-6]
    if not free:
        return (0.0, 0.0, 0.0)
    step = np.eye(3)[free] * _PEAK_STEP_M  # (k, 3)

    def gradient(plume: GaussianPlume, at: np.ndarray) -> np.ndarray:
        c = plume.concentration_grid(np.concatenate([at + step, at - step]))
        return (c[: len(free)] - c[len(free) :]) / (2.0 * _PEAK_STEP_M)

    fitted = layout.plume(x)
    hessian = np.column_stack([(gradient(fitted, peak + d) - gradient(fitted, peak - d))
                               / (2.0 * _PEAK_STEP_M) for d in step])  # fmt: skip
    shifts = []
    for i in range(len(x)):
        h = 1e-5 * max(1.0, abs(x[i]))
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] -= h
        shifts.append((gradient(layout.plume(up), peak) - gradient(layout.plume(down), peak))
                      / (2.0 * h))  # fmt: skip
    try:
        moves = -np.linalg.solve(hessian, np.column_stack(shifts))  # (k, p)
    except np.linalg.LinAlgError:
        return (math.inf, math.inf, math.inf)
    sigma = [0.0, 0.0, 0.0]
    for row, axis in zip(moves, free, strict=True):
        sigma[axis] = float(math.sqrt(max(row @ cov @ row, 0.0)))
    return tuple(sigma)  # type: ignore[return-value]


def _given(prior: GaussianPlume, unknown: Collection[str], wind_range_deg) -> dict:
    """The scenario's values the fit took as known (and the wind range the box allows)."""
    given = {
        "wind_speed": prior.wind_speed,
        "source_base_ned": list(prior.source_ned),
        "reflection": prior.reflection,
    }
    if "wind_direction" not in unknown:
        given["wind_to_deg"] = prior.wind_to_deg
    elif math.isfinite(wind_range_deg[0]):
        given["wind_to_deg_range"] = [round(w, 4) for w in wind_range_deg]
    if prior.stability_class is not None:
        given |= {
            "initial_sigma_y_m": prior.initial_sigma_y,
            "initial_sigma_z_m": prior.initial_sigma_z,
        }
        if "sigma" not in unknown:
            given["stability_class"] = prior.stability_class
    elif "sigma" not in unknown:
        given |= {"sigma_y_m": prior.sigma_y, "sigma_z_m": prior.sigma_z}
    return given
