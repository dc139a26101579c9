"""Source estimate: the Gaussian plume (3.6) fitted to every gas sample by least squares.

Unknowns: the source's crosswind offset from the scenario's assumed source (m), the stack
height H (m) and the strength Q, and optionally the two sigmas. The wind (speed and
direction) and the sigma form come from the scenario. ``scipy.optimize.least_squares``
minimises the residuals relative to the largest reading (so Q's unit does not matter);
one-sigma uncertainties come from the Jacobian at the optimum,
``cov = s^2 (J^T J)^-1`` with ``s^2 = 2 cost / (m - p)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from sitl.environment import GaussianPlume

__all__ = ["SourceEstimate", "fit_source"]


@dataclass(frozen=True, slots=True)
class SourceEstimate:
    """The fitted source, all in the mission frame (NED, m) and Q's unit.

    Attributes
    ----------
    position_ned : the stack's outlet (base shifted crosswind, lifted by H).
    q, q_sigma : source strength and its one-sigma uncertainty.
    crosswind_m, crosswind_sigma : crosswind offset of the source from the assumed one.
    stack_height, stack_height_sigma : H and its uncertainty, m.
    sigma_y, sigma_z : fitted (or given) dispersion coefficients, m (constant-sigma plumes).
    max_position_ned, max_concentration : where the fitted plume peaks in the search box.
    samples : how many samples were fitted; ``cost`` the final half sum of squares.
    """

    position_ned: tuple[float, float, float]
    q: float
    q_sigma: float
    crosswind_m: float
    crosswind_sigma: float
    stack_height: float
    stack_height_sigma: float
    sigma_y: float
    sigma_z: float
    max_position_ned: tuple[float, float, float]
    max_concentration: float
    samples: int
    cost: float

    def to_json(self) -> dict:
        """The summary.json form (DESIGN.md: position_ned, q, sigma, max_position_ned)."""
        return {
            "position_ned": list(self.position_ned),
            "q": self.q,
            "sigma": {
                "q": self.q_sigma,
                "crosswind_m": self.crosswind_sigma,
                "stack_height_m": self.stack_height_sigma,
            },
            "crosswind_m": self.crosswind_m,
            "stack_height_m": self.stack_height,
            "sigma_y_m": self.sigma_y,
            "sigma_z_m": self.sigma_z,
            "max_position_ned": list(self.max_position_ned),
            "max_concentration": self.max_concentration,
            "samples": self.samples,
        }


def _crosswind_unit(plume: GaussianPlume) -> np.ndarray:
    w = math.radians(plume.wind_to_deg)
    # plume-frame y in NED (see GaussianPlume.to_plume_frame): y = n sin w - e cos w
    return np.array([math.sin(w), -math.cos(w), 0.0])


def _model(prior: GaussianPlume, params: np.ndarray, fit_sigmas: bool) -> GaussianPlume:
    offset, height, q = params[:3]
    source = np.asarray(prior.source_ned) + offset * _crosswind_unit(prior)
    changes = {"source_ned": tuple(source), "stack_height": max(height, 0.0), "q": q}
    if fit_sigmas:
        changes |= {"sigma_y": params[3], "sigma_z": params[4]}
    return dataclasses.replace(prior, **changes)


def fit_source(
    points_ned: np.ndarray,
    values: np.ndarray,
    prior: GaussianPlume,
    search_min: tuple[float, float, float],
    search_max: tuple[float, float, float],
    fit_sigmas: bool = False,
) -> SourceEstimate:
    """Fit the plume to samples and report the estimate with uncertainties.

    Parameters
    ----------
    points_ned : (M, 3) where each sample was taken, NED m.
    values : (M,) the concentrations measured there.
    prior : the scenario's plume: the wind and sigma form are kept, the start values of the
        unknowns taken from it.
    search_min, search_max : the search box (for the fitted plume's maximum).
    fit_sigmas : also fit constant sigma_y, sigma_z.
    """
    pts = np.asarray(points_ned, float)
    vals = np.asarray(values, float)
    n_params = 5 if fit_sigmas else 3
    if len(vals) <= n_params:
        raise ValueError(f"need more than {n_params} samples to fit, got {len(vals)}")
    scale = float(vals.max()) or 1.0
    start = [0.0, prior.stack_height, prior.q]
    lower = [-1e4, 0.0, 1e-12 * prior.q]
    upper = [1e4, 1e4, 1e6 * prior.q]
    if fit_sigmas:
        start += [prior.sigma_y, prior.sigma_z]
        lower += [0.1, 0.1]
        upper += [1e4, 1e4]
    # start the crosswind offset and height at the strongest reading
    best = pts[int(np.argmax(vals))]
    rel = best - np.asarray(prior.source_ned)
    start[0] = float(rel @ _crosswind_unit(prior))
    start[1] = float(-rel[2])

    def residuals(p: np.ndarray) -> np.ndarray:
        return (_model(prior, p, fit_sigmas).concentration_grid(pts) - vals) / scale

    result = least_squares(residuals, start, bounds=(lower, upper), x_scale="jac",
                           xtol=1e-12, ftol=1e-12, gtol=1e-12)  # fmt: skip
    dof = max(1, len(vals) - n_params)
    s2 = 2.0 * result.cost / dof
    try:
        cov = np.linalg.inv(result.jac.T @ result.jac) * s2
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sig = np.full(n_params, np.inf)
    fitted = _model(prior, result.x, fit_sigmas)
    peak, peak_value = fitted.true_maximum(search_min, search_max)
    base = np.asarray(fitted.source_ned)
    return SourceEstimate(
        position_ned=(float(base[0]), float(base[1]), float(base[2] - fitted.stack_height)),
        q=float(result.x[2]),
        q_sigma=float(sig[2]),
        crosswind_m=float(result.x[0]),
        crosswind_sigma=float(sig[0]),
        stack_height=float(fitted.stack_height),
        stack_height_sigma=float(sig[1]),
        sigma_y=float(fitted.sigma_y),
        sigma_z=float(fitted.sigma_z),
        max_position_ned=peak,
        max_concentration=float(peak_value),
        samples=len(vals),
        cost=float(result.cost),
    )
