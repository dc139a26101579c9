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
        self, targets: np.ndarray, positions: np.ndarray, leader: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Safe targets for this tick.

        Parameters
        ----------
        targets : (N, 3) the targets the planner wants, NED m.
        positions : (N, 3) the drones' reported positions, NED m.
        leader : index of the drone holding the global best, or None. It keeps only half
            the separation itself (the others still keep the whole of it from the leader),
            so it can search the last metre around the best point while its neighbours,
            drawn toward that same point, make room.

        Returns
        -------
        (safe targets (N, 3), bool mask of drones whose target the guard changed).
        """
        sep = self.separation_m
        out = np.array(targets, dtype=float)
        changed = np.zeros(len(out), dtype=bool)
        if sep <= 0.0 or len(out) < 2:
            return out, changed
        lo, hi = np.asarray(self.min_ned, float), np.asarray(self.max_ned, float)
        free = (hi - lo > 1e-6).astype(float)
        diff = positions[None, :, :] - positions[:, None, :]  # [i, j] = p_j - p_i
        gaps = np.linalg.norm(diff, axis=2)
        np.fill_diagonal(gaps, np.inf)
        gain = self.k_pd / self.approach_time_s
        for i in range(len(out)):
            near = np.flatnonzero(gaps[i] < self.range_m)
            if near.size == 0:
                continue
            step = out[i] - positions[i]
            own_sep = 0.5 * sep if i == leader else sep
            for _ in range(self.passes):
                moved = False
                for j in near:
                    toward = diff[i, j] * free
                    norm = np.linalg.norm(toward)
                    if norm < 1e-9:  # on top of each other: separate along a fixed axis
                        toward = np.array([0.0, 1.0 if i > j else -1.0, 0.0]) * free
                        norm = np.linalg.norm(toward) or 1.0
                    u = toward / norm
                    cap = gain * (gaps[i, j] - own_sep)
                    excess = float(step @ u) - cap
                    if excess > 1e-9:
                        step = step - excess * u
                        moved = True
                if not moved:
                    break
            safe = np.clip(positions[i] + step, lo, hi)
            if not np.allclose(safe, out[i]):
                changed[i] = True
                out[i] = safe
        return out, changed
