"""A formation around a centre point: one drone on it, the others on a ring (or sphere).

Used by the planners that move the swarm as one body (the gradient climb, the Bayesian
search once it knows where the maximum is). Slots lie in the search box's free axes (a
vertical search plane keeps its fixed coordinate), the ring is wide enough that neighbours
on it stay ``separation_m`` apart, and drones take the slots that minimise the summed
distance flown (``scipy.optimize.linear_sum_assignment``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["formation_offsets", "formation_radius", "formation_targets"]

MARGIN = 1.25  # ring neighbours this many separations apart at least


def formation_radius(radius_m: float, separation_m: float, ring: int, free_axes: int) -> float:
    """The ring radius (m): ``radius_m`` or more, so that ``ring`` drones on it (and the
    centre drone) keep ``MARGIN * separation_m`` apart. On a circle, neighbours are
    ``2 r sin(pi / ring)`` apart; on a sphere (Fibonacci points) the spacing is about
    ``r sqrt(4 pi / ring)``; on a line the slots are ``r`` apart."""
    need = MARGIN * separation_m
    if ring <= 1 or free_axes <= 1:
        return max(radius_m, need)
    spacing = 2.0 * math.sin(math.pi / ring) if free_axes == 2 else math.sqrt(4.0 * math.pi / ring)
    return max(radius_m, need, need / min(spacing, 1.0))


def formation_offsets(count: int, radius_m: float, free: np.ndarray) -> np.ndarray:
    """(count, 3) slot offsets from the centre (NED m): row 0 is the centre, the others
    evenly on a circle (two free axes), a Fibonacci sphere (three) or a line (one) of
    ``radius_m``; fixed axes get 0."""
    axes = np.flatnonzero(free)
    out = np.zeros((count, 3))
    ring = count - 1
    if ring <= 0 or axes.size == 0:
        return out
    k = np.arange(ring)
    if axes.size == 1:
        out[1:, axes[0]] = radius_m * (k // 2 + 1) * np.where(k % 2 == 0, 1.0, -1.0)
    elif axes.size == 2:
        angle = 2.0 * math.pi * k / ring
        out[1:, axes[0]] = radius_m * np.cos(angle)
        out[1:, axes[1]] = radius_m * np.sin(angle)
    else:
        z = 1.0 - 2.0 * (k + 0.5) / ring
        phi = math.pi * (3.0 - math.sqrt(5.0)) * k
        rho = np.sqrt(1.0 - z * z)
        out[1:] = radius_m * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    return out


def formation_targets(
    centre: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray,
    radius_m: float,
    separation_m: float,
    free: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, int | None]:
    """Targets (N, 3) putting the active drones in formation around ``centre`` (NED m),
    and the index of the drone given the centre slot (None with no active drone).

    Slots are clipped to the box ``[lo, hi]`` (a maximum on the box's wall keeps the
    centre drone on it; the ring flattens there); inactive rows are their positions."""
    targets = np.array(positions, dtype=float)
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return targets, None
    r = formation_radius(radius_m, separation_m, idx.size - 1, int(free.sum()))
    slots = np.clip(centre + formation_offsets(idx.size, r, free), lo, hi)
    cost = np.linalg.norm(positions[idx][:, None, :] - slots[None, :, :], axis=2)
    from scipy.optimize import linear_sum_assignment  # 0.5 s CPU: only for this planner

    rows, cols = linear_sum_assignment(cost)
    targets[idx[rows]] = slots[cols]
    return targets, int(idx[rows[cols == 0][0]])
