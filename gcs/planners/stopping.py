"""When a search is over, for every planner (the mission's and the benchmark's one rule)."""

from __future__ import annotations

import math

from protocol.scenario import ConvergenceSection

__all__ = ["gather_radius", "search_converged"]


def gather_radius(c: ConvergenceSection, separation_m: float, n_active: int) -> float:
    """How close to the planner's estimate every drone must be (m): ``gather_radius_m``
    plus the disc that n drones kept ``separation_m`` apart fill, ``0.75 sep sqrt(n)``."""
    return c.gather_radius_m + 0.75 * separation_m * math.sqrt(n_active)


def search_converged(
    c: ConvergenceSection,
    separation_m: float,
    history: list[float],
    spread_m: float,
    n_active: int,
    settled: bool,
) -> bool:
    """The ``[convergence]`` rule after ``len(history)`` iterations: at least
    ``min_iterations`` (and ``stall_iterations`` + 1) done, the best reading (``history``,
    one per iteration) has not grown by more than ``stall_rel_tol`` of itself over the last
    ``stall_iterations``, every drone is within :func:`gather_radius` of the planner's
    estimate (``spread_m``), and the planner's own rule holds (``settled``)."""
    k = c.stall_iterations
    if len(history) < max(c.min_iterations, k + 1) or not settled:
        return False
    old, new = history[-k - 1], history[-1]
    stalled = new - old <= c.stall_rel_tol * abs(new)
    return stalled and spread_m <= gather_radius(c, separation_m, n_active)
