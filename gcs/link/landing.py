"""The final action: hold, land on separate spots, or return to launch; then wait for touchdown.

:class:`Landing` is a part of :class:`gcs.mission.Mission` (a mixin over its ``scenario``,
``fleet``, ``clock``, ``guard``, ``particles`` and ``event``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gcs.link.members import flies_guided, mode_name
from gcs.link.takeoff import START_TIMEOUT_SIM_S
from gcs.link.vehicle_link import CommandFailed, VehicleLink
from protocol.modes import CopterMode

__all__ = ["Landing", "landing_spots"]

LANDING_TIMEOUT_SIM_S = 300.0


def landing_spots(positions: np.ndarray, spacing: float, lands_itself: np.ndarray) -> np.ndarray:
    """Distinct ground columns for N drones at ``positions`` ((N, 3) NED, m), each at its
    own altitude: on a grid of ``spacing`` around their centre, each drone taking the
    nearest free spot. In a vertical search plane the drones stand above one another:
    landing straight down would bring them together. A drone that ``lands_itself`` ((N,)
    bool: it is in LAND or RTL, deaf to targets) keeps its own column, and no other drone
    gets a spot closer to it than ``spacing``."""
    own = np.flatnonzero(lands_itself)
    k = math.ceil(math.sqrt(len(positions) + 4 * len(own)))  # each own column bars <= 4 spots
    centre = positions.mean(axis=0)
    grid = [centre[:2] + spacing * np.array([i - (k - 1) / 2, j - (k - 1) / 2])
            for i in range(k) for j in range(k)]  # fmt: skip
    grid = [g for g in grid
            if all(np.linalg.norm(g - positions[a, :2]) >= spacing for a in own)]  # fmt: skip
    spots = positions.astype(float).copy()
    placed = set(own.tolist())
    used: set[int] = set()
    pairs = sorted((float(np.linalg.norm(positions[a, :2] - g)), a, b)
                   for a in range(len(positions)) if a not in placed
                   for b, g in enumerate(grid))  # fmt: skip
    for _, a, b in pairs:
        if a not in placed and b not in used:
            spots[a, :2] = grid[b]
            placed.add(a)
            used.add(b)
    return spots


class Landing:
    """Spread out, land or RTL, wait until all are disarmed (mixed into
    :class:`gcs.mission.Mission`)."""

    def _landing_spots(self) -> dict[int, np.ndarray]:
        """:func:`landing_spots` for the swarm's drones (one already landing, its GCS failsafe
        having run in a radio drop-out, comes down where it is)."""
        active = self._active()
        pos = self.fleet.positions([p.vehicle.sysid for p in active])
        spacing = 2.0 * max(self.scenario.mission.separation_m, 1.0)
        own = np.array([not flies_guided(p.vehicle) for p in active], dtype=bool)
        spots = landing_spots(pos, spacing, own)
        return {p.vehicle.sysid: spot for p, spot in zip(active, spots, strict=True)}

    async def _spread_out_for_landing(self) -> None:
        spots = self._landing_spots()
        for p in self._active():
            p.target = spots[p.vehicle.sysid]
        lo = np.minimum(np.array(self.scenario.search.min_ned), np.min(list(spots.values()), 0))
        hi = np.maximum(np.array(self.scenario.search.max_ned), np.max(list(spots.values()), 0))
        guard = dataclasses.replace(self.guard, min_ned=tuple(lo), max_ned=tuple(hi))
        end = self.clock.now() + START_TIMEOUT_SIM_S
        while self.clock.now() < end:
            self._guard_tick(None, guard)
            if all(math.dist(p.vehicle.position_ned[:2], p.target[:2]) < 0.5
                   for p in self._active() if flies_guided(p.vehicle)):  # fmt: skip
                return  # (one whose GCS failsafe ran in a radio drop-out is landing already)
            await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
        self.event("landing spots not all reached; landing anyway")

    async def _final_action(self) -> None:
        action = self.scenario.mission.final_action
        self.transition(f"final action: {action}")
        if action == "hold":
            return
        if action == "land":
            self.event("spreading out over separate landing spots")
            await self._spread_out_for_landing()
        command = "land" if action == "land" else "return_to_launch"
        await self._each(action, lambda p: self._end_flight(p.vehicle, command))
        end = self.clock.now() + LANDING_TIMEOUT_SIM_S
        window = self._loss_window_wall_s()
        # every vehicle heard, also one out of the swarm (its failsafe landing it)
        while any(p.vehicle.state.armed and p.vehicle.alive(window) for p in self.particles):
            if self.clock.now() > end:
                self.event("vehicles still armed after the landing timeout")
                return
            active = self._active()
            self._record_separation(active, self.fleet.positions([p.vehicle.sysid for p in active]))
            await self.clock.sleep(0.5)
        self.event("all vehicles landed and disarmed")

    async def _end_flight(self, v: VehicleLink, command: str) -> None:
        """``v.land()`` or ``v.return_to_launch()``; refused is fine when the vehicle is on
        the ground or already in LAND or RTL (its GCS failsafe ran in a radio drop-out)."""
        try:
            await getattr(v, command)()
        except CommandFailed:
            if v.state.armed and v.state.mode not in (CopterMode.LAND, CopterMode.RTL):
                raise
            self.event(f"vehicle {v.sysid}: already {mode_name(v.state.mode)}"
                       f"{'' if v.state.armed else ', landed'}")  # fmt: skip
