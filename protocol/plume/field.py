"""What every plume model shares: the plume frame and the strongest point of a field in a box.

Plume frame (ERRATA.md "Frames"): origin at the base of the stack, x downwind, y crosswind
(y = z x x, to the left looking downwind), z up. The mission frame is NED: the stack's base
sits at ``source_ned`` and the wind blows toward ``wind_to_deg`` (degrees clockwise from north).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["box_maximum", "plume_frame"]


def plume_frame(
    points_ned: np.ndarray, source_ned: tuple[float, float, float], wind_to_deg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED mission-frame points (..., 3), m, to plume-frame (x downwind, y crosswind, z up)
    arrays, m, for a stack base at ``source_ned`` and wind toward ``wind_to_deg``."""
    rel = np.asarray(points_ned, dtype=float) - np.asarray(source_ned, dtype=float)
    w = math.radians(wind_to_deg)
    cw, sw = math.cos(w), math.sin(w)
    return rel[..., 0] * cw + rel[..., 1] * sw, rel[..., 0] * sw - rel[..., 1] * cw, -rel[..., 2]


def box_maximum(
    field: Callable[[np.ndarray], np.ndarray],
    min_ned: tuple[float, float, float],
    max_ned: tuple[float, float, float],
) -> tuple[tuple[float, float, float], float]:
    """The strongest point of a vectorised ``field`` ((..., 3) NED m -> (...)) inside the box
    [min_ned, max_ned] and its value: a 41-point grid per axis, then bounded refinement
    (scipy L-BFGS-B) from the grid's best point."""
    from scipy.optimize import minimize

    lo, hi = np.asarray(min_ned, float), np.asarray(max_ned, float)
    axes = [np.linspace(a, b, 41) if b > a else np.array([a]) for a, b in zip(lo, hi, strict=False)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    values = field(grid)
    start = grid.reshape(-1, 3)[int(np.argmax(values))]
    peak = values.max()
    scale = peak if peak > 0.0 else 1.0
    result = minimize(
        lambda p: -float(field(p[None, :])[0]) / scale,
        start,
        bounds=list(zip(lo, hi, strict=True)),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    best = tuple(float(v) for v in result.x)
    return best, float(field(np.array([best]))[0])  # type: ignore[return-value]
