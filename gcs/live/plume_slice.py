"""The plume field on a coloured grid, for the Rerun view (``world/plume``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.plume import plume_from_section
from protocol.scenario import Scenario

__all__ = ["PlumeSlice", "colour_ramp", "plume_slice"]

# viridis at five stops: low concentration dark blue, high yellow
_STOPS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]])


@dataclass(frozen=True)
class PlumeSlice:
    """A grid of the field on one plane of the search volume.

    vertices_ned : (rows*cols, 3) m, mission frame; triangles : (k, 3) vertex indices;
    concentration : (rows*cols,) the plume's (time-averaged) value at each vertex (unit of Q);
    axis : the axis (0 n, 1 e, 2 d) the plane is normal to, at ``level`` m.
    """

    vertices_ned: np.ndarray
    triangles: np.ndarray
    concentration: np.ndarray
    axis: int
    level: float


def colour_ramp(values: np.ndarray) -> np.ndarray:
    """RGB (uint8) for ``values`` scaled to their maximum with a square-root stretch, so the
    plume's thin tails stay visible."""
    top = float(np.max(values)) if values.size else 0.0
    x = np.sqrt(np.clip(values / top, 0.0, 1.0)) if top > 0 else np.zeros_like(values)
    pos = x * (len(_STOPS) - 1)
    lo = np.minimum(pos.astype(int), len(_STOPS) - 2)
    frac = (pos - lo)[:, None]
    return (_STOPS[lo] * (1 - frac) + _STOPS[lo + 1] * frac).round().astype(np.uint8)


def plume_slice(scenario: Scenario, cells: int = 80) -> PlumeSlice:
    """The field on the search volume's plane: the flat axis when the volume is a plane
    (the thesis' vertical search plane), else the horizontal plane through the true maximum.
    The grid lines pass through the true maximum, so the slice's peak is that maximum. For
    an unsteady plume the field is its time average (the filaments are drawn live)."""
    lo = np.array(scenario.search.min_ned)
    hi = np.array(scenario.search.max_ned)
    plume = plume_from_section(scenario.plume)
    truth, _ = plume.true_maximum(scenario.search.min_ned, scenario.search.max_ned)
    flat = [i for i in range(3) if hi[i] - lo[i] <= 1e-9]
    axis = flat[0] if flat else 2
    level = float(lo[axis]) if flat else float(truth[axis])
    u_axis, v_axis = (i for i in range(3) if i != axis)
    u = np.unique(np.append(np.linspace(lo[u_axis], hi[u_axis], cells + 1), truth[u_axis]))
    v = np.unique(np.append(np.linspace(lo[v_axis], hi[v_axis], cells + 1), truth[v_axis]))
    uu, vv = np.meshgrid(u, v, indexing="ij")
    vertices = np.empty((uu.size, 3))
    vertices[:, axis] = level
    vertices[:, u_axis] = uu.ravel()
    vertices[:, v_axis] = vv.ravel()
    rows, cols = len(u), len(v)
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return PlumeSlice(vertices, triangles, plume.mean_concentration(vertices), axis, level)
