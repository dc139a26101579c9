"""Start positions: the scenario's rows, then seeded random points in the search volume."""

from __future__ import annotations

import numpy as np

from protocol.scenario import Scenario

__all__ = ["start_positions"]

# best-candidate sampling: draws per extra start, per start already placed (at least 32)
CANDIDATES_PER_PLACED = 10


def start_positions(scenario: Scenario, count: int, seed: int) -> list[tuple[float, float, float]]:
    """``count`` start positions (NED m): the scenario's own first, extras drawn in the
    search volume (at least 3 m above the ground) with ``seed``, each the best of
    CANDIDATES_PER_PLACED uniform draws per start so far: the one whose ground column
    (north, east) is farthest from every start's (Mitchell's best-candidate sampling,
    SIGGRAPH 1991).
    A vehicle spawns on the ground below its start and climbs straight up to it, so two
    starts above one spot would take off into each other; plain uniform draws put two of 96
    drones 0.17 m apart, these at least 1.4 m (2.08 m is the most a 200 m line holds)."""
    starts = [tuple(p) for p in scenario.fleet.start_ned[:count]]
    rng = np.random.default_rng(seed)
    lo = np.array(scenario.search.min_ned, float)
    hi = np.array(scenario.search.max_ned, float)
    hi[2] = min(hi[2], -3.0)
    lo[2] = min(lo[2], hi[2])
    while len(starts) < count:
        draws = max(32, CANDIDATES_PER_PLACED * len(starts))
        candidates = rng.uniform(lo, hi, (draws, 3))
        columns = np.array(starts, float).reshape(-1, 3)[:, :2]
        gaps = np.linalg.norm(candidates[:, None, :2] - columns[None, :, :], axis=2)
        best = int(np.argmax(gaps.min(axis=1))) if len(starts) else 0
        starts.append(tuple(float(x) for x in candidates[best]))
    return starts  # type: ignore[return-value]
