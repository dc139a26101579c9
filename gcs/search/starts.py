"""Start positions: the scenario's rows, then seeded random points in the search volume."""

from __future__ import annotations

import numpy as np

from protocol.scenario import Scenario

__all__ = ["start_positions"]


def start_positions(scenario: Scenario, count: int, seed: int) -> list[tuple[float, float, float]]:
    """``count`` start positions (NED m): the scenario's own first, extras drawn uniformly
    in the search volume (at least 3 m above the ground) with ``seed``."""
    starts = [tuple(p) for p in scenario.fleet.start_ned[:count]]
    rng = np.random.default_rng(seed)
    lo = np.array(scenario.search.min_ned, float)
    hi = np.array(scenario.search.max_ned, float)
    hi[2] = min(hi[2], -3.0)
    lo[2] = min(lo[2], hi[2])
    while len(starts) < count:
        starts.append(tuple(float(x) for x in rng.uniform(lo, hi)))
    return starts  # type: ignore[return-value]
