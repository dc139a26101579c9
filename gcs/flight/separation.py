"""The separation guard: the GCS keeps drones apart on its own, between PSO iterations.

The Morse term of (3.4) with the thesis' values (alpha 4, beta 0.3, rs 1 m) pushes at most
alpha * beta = 1.2 m per iteration, while drones close at several m/s and, flown by a PD
loop (Kp 2, Kd 1, damping 0.35), overshoot their targets. So at the telemetry rate the
guard edits the target each drone is sent: for every neighbour j, the component of the
step ``target - position`` toward j is capped at

    ``k_pd * (gap - separation_m) / approach_time_s``

where ``k_pd = Kd / Kp`` (0.5 s) turns a desired approach speed into the target distance at
which a PD loop flies that speed. Drones therefore slow down as they near each other, stop
``separation_m`` apart, and are pushed back out when closer (the cap goes negative). They
keep sliding freely sideways. It needs only reported positions, so it behaves the same for
SITL and for real autopilots. The targets stay inside the search box.

Vehicles the GCS does not steer (lost, in a failsafe, climbing or landing on their own) are
obstacles: they are not moved, and each may carry a keep-out radius (a lost one's last
position grown by its top speed times the position's age, gcs/flight/targets.py) that the
steered drones keep ``separation_m`` clear of.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SeparationGuard"]


@dataclass(frozen=True, slots=True)
class SeparationGuard:
    """Keep every pair of drones at least ``separation_m`` apart.

    Attributes
    ----------
    separation_m : the safety distance, m (0 turns the guard off).
    min_ned, max_ned : the search box targets must stay in.
    approach_time_s : time constant of the approach: at a gap of separation + x metres a
        drone may close at x / approach_time_s m/s.
    k_pd : target distance per unit of desired speed for the vehicles' position loop,
        Kd / Kp in seconds (Table 4.2: 1 / 2).
    range_m : neighbours farther than this are ignored.
    passes : projection passes (each neighbour's cap is applied in turn).
    """

    separation_m: float
    min_ned: tuple[float, float, float]
    max_ned: tuple[float, float, float]
    approach_time_s: float = 1.5
    k_pd: float = 0.5
    range_m: float = 30.0
    passes: int = 3

    def apply(
        self,
        targets: np.ndarray,
        positions: np.ndarray,
        leader: int | None = None,
        steered: np.ndarray | None = None,
        radii_m: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Safe targets for this tick.

        Parameters
        ----------
        targets : (N, 3) the targets the planner wants, NED m.
        positions : (N, 3) the drones' reported positions, NED m.
        leader : index of the drone holding the global best, or None. It keeps only half
            the separation itself (the others still keep the whole of it from the leader),
            so it can search the last metre around the best point while its neighbours,
            drawn toward that same point, make room: first, every other target closer than
            ``separation_m`` to the leader's target is moved out to that distance (see
            :meth:`_room_for_leader`).
        steered : (N,) bool, the drones whose targets are sent (default: all). The others
            are obstacles only: their rows come back unchanged.
        radii_m : (N,) keep-out radius of each drone, m (default 0): the others keep
            ``separation_m`` from the sphere, not from the point.

        Returns
        -------
        (safe targets (N, 3), bool mask of drones whose target the guard changed).

        Each drone's step is projected against its neighbours one after another in index
        order, ``passes`` times (Gauss-Seidel per drone). Drones do not depend on each
        other's projections, so this runs for all drones at once: one vectorised update per
        neighbour index, O(N) numpy operations on (N, 3) arrays instead of O(N^2) Python
        iterations (48 drones: 1.6 ms of CPU a tick, 10x less than the loop it replaced).
        """
        sep = self.separation_m
        out = np.array(targets, dtype=float)
        changed = np.zeros(len(out), dtype=bool)
        if sep <= 0.0 or len(out) < 2:
            return out, changed
        positions = np.asarray(positions, dtype=float)
        lo, hi = np.asarray(self.min_ned, float), np.asarray(self.max_ned, float)
        free_axes = hi - lo > 1e-6
        if leader is not None:
            roomed = self._room_for_leader(out, positions, leader, free_axes)
            changed = ~np.all(np.isclose(roomed, out), axis=1)
            out = np.clip(roomed, lo, hi)
        n = len(out)
        steered = np.ones(n, bool) if steered is None else np.asarray(steered, bool)
        radii = np.zeros(n) if radii_m is None else np.asarray(radii_m, float)
        units, caps, near = self._constraints(positions, leader, free_axes, radii)
        near &= steered[:, None]  # an obstacle's own step is never projected
        guarded = near.any(axis=1)
        step = out - positions
        columns = np.flatnonzero(near.any(axis=0))
        for _ in range(self.passes):
            moved = False
            for j in columns:
                u = units[:, j]
                excess = np.einsum("ij,ij->i", step, u) - caps[:, j]
                push = near[:, j] & (excess > 1e-9)
                if push.any():
                    step[push] -= excess[push, None] * u[push]
                    moved = True
            if not moved:  # a pass that moved nothing: every later pass would repeat it
                break
        safe = np.clip(positions + step, lo, hi)
        moved_here = guarded & ~np.all(np.isclose(safe, out), axis=1)
        out[moved_here] = safe[moved_here]
        changed |= moved_here
        out[~steered] = np.asarray(targets, float)[~steered]
        return out, changed & steered

    def _room_for_leader(
        self, targets: np.ndarray, positions: np.ndarray, leader: int, free_axes: np.ndarray
    ) -> np.ndarray:
        """The others' targets moved out of the ball of radius ``separation_m`` around the
        leader's target, radially (in the box's free axes). Drawn by (3.7) toward the best
        point the leader searches, a drone that reached it would otherwise hold the leader
        off: the pair caps stop the two in a stand-off short of the point, the leader's
        search fails there and the swarm stalls a metre or more from the maximum (a drone
        with no reading of its own, pulled only by the global best, sits right on it).
        A target on the leader's own goes out on the side its drone is, else east or west
        by index."""
        free = free_axes.astype(float)
        goal = targets[leader]
        away = (targets - goal) * free
        dist = np.linalg.norm(away, axis=1)
        inside = dist < self.separation_m
        inside[leader] = False
        if not inside.any():
            return targets
        flat = inside & (dist < 1e-9)
        away[flat] = (positions[flat] - goal) * free
        dist[flat] = np.linalg.norm(away[flat], axis=1)
        still = flat & (dist < 1e-9)
        away[still] = np.array([0.0, 1.0, 0.0]) * free
        away[still, 1] *= np.where(np.flatnonzero(still) > leader, 1.0, -1.0)
        dist[still] = np.linalg.norm(away[still], axis=1)
        usable = inside & (dist > 1e-9)  # no free axis to move along: left to the caps
        out = targets.copy()
        out[usable] = goal + away[usable] * (self.separation_m / dist[usable])[:, None]
        return out

    def _constraints(
        self,
        positions: np.ndarray,
        leader: int | None,
        free_axes: np.ndarray,
        radii: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For every ordered pair (i, j): the unit vector from i toward j in the box's free
        axes (drones on top of each other separate along east, by index), the cap on i's
        step along it (from the gap to j's keep-out sphere of radius ``radii[j]``), and
        whether j is i's neighbour (its sphere closer than ``range_m``)."""
        n = len(positions)
        free = free_axes.astype(float)
        diff = positions[None, :, :] - positions[:, None, :]  # [i, j] = p_j - p_i
        gaps = np.linalg.norm(diff, axis=2)
        np.fill_diagonal(gaps, np.inf)
        toward = diff * free
        norms = np.linalg.norm(toward, axis=2)
        np.fill_diagonal(norms, 1.0)  # no drone is its own neighbour
        stacked = norms < 1e-9
        if stacked.any():  # on top of each other: separate along a fixed axis
            i, j = np.nonzero(stacked)
            fallback = np.zeros((i.size, 3))
            fallback[:, 1] = np.where(i > j, 1.0, -1.0)
            toward[i, j] = fallback * free
            norms[i, j] = np.linalg.norm(toward[i, j], axis=1)
            norms[norms == 0.0] = 1.0
        units = toward / norms[:, :, None]
        own_sep = np.full(n, self.separation_m)
        if leader is not None:
            own_sep[leader] = 0.5 * self.separation_m
        clear = gaps - radii[None, :]  # [i, j]: i's distance to j's keep-out sphere
        caps = (self.k_pd / self.approach_time_s) * (clear - own_sep[:, None])
        return units, caps, clear < self.range_m
