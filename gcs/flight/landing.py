"""The final action: hold, land on separate spots, or return to launch; then wait for touchdown.

:class:`Landing` is the mission's last phase: the swarm spreads out over landing spots of its
own (proposed through the sender, gcs/flight/targets.py, which keeps guarding every vehicle
until the last touchdown); a vehicle that braked on its GCS failsafe meanwhile is taken back
(gcs/flight/recovery.py) and given a spot too. Then each vehicle lands once the column under
it is clear (the lowest first: two braked one above the other must not come down together),
or returns to launch.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.flight.context import FlightContext
from gcs.flight.link_watch import LinkWatch
from gcs.flight.members import Particle
from gcs.flight.recovery import Recovery
from gcs.flight.takeoff import START_TIMEOUT_SIM_S, TakeOff
from gcs.link.vehicle_link import CommandFailed, VehicleLink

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
    """Spread out, land or RTL, wait until all are disarmed."""

    def __init__(
        self, ctx: FlightContext, takeoff: TakeOff, links: LinkWatch, recovery: Recovery
    ) -> None:
        self.ctx = ctx
        self.takeoff = takeoff
        self.links = links
        self.recovery = recovery

    def _landing_spots(self) -> dict[int, np.ndarray]:
        """:func:`landing_spots` for the swarm's drones, clear of every other vehicle's
        column (one in LAND or RTL, its failsafe having run, comes down where it is; one in
        BRAKE keeps its column until it is taken back; one on the ground stands there)."""
        ctx = self.ctx
        active = ctx.active()
        others = [p for p in ctx.particles  # in the air or on the ground: a column taken
                  if not p.active and p.vehicle.state.position_local is not None]  # fmt: skip
        pos = ctx.fleet.positions([p.vehicle.sysid for p in [*active, *others]])
        spacing = 2.0 * max(ctx.scenario.mission.separation_m, 1.0)
        own = np.array([not p.vehicle.follows_targets() for p in active] + [True] * len(others))
        spots = landing_spots(pos, spacing, own)
        return {p.vehicle.sysid: spot for p, spot in zip(active, spots, strict=False)}

    def _assign_spots(self) -> set[int]:
        """Give every swarm member a landing spot (its target); the system ids served."""
        spots = self._landing_spots()
        for p in self.ctx.active():
            p.target = spots[p.vehicle.sysid]
        self.ctx.enter("landing spread")
        return set(spots)

    def _awaiting_take_back(self) -> list[int]:
        """The vehicles out of the swarm that are heard, armed and hold where they are (a
        GCS failsafe braked them, or PX4 holds): they land only once taken back."""
        window = self.links.loss_window_wall_s()
        return [p.vehicle.sysid for p in self.ctx.particles
                if not p.active and p.vehicle.state.armed and p.vehicle.alive(window)
                and not p.vehicle.dialect.lands_on_its_own(p.vehicle.state.mode)]  # fmt: skip

    async def _spread_out_for_landing(self) -> None:
        """Fly every member to its spot; the links are judged meanwhile, so one that braked
        on its GCS failsafe (a stall) is taken back where it stands and the spots are dealt
        again. Done when every member flying GUIDED is over its spot, no take-back is under
        way and none is waiting to be taken back (a stall may brake the whole swarm at
        once: it is no smaller for that)."""
        ctx = self.ctx
        served = self._assign_spots()
        end = ctx.clock.now() + START_TIMEOUT_SIM_S
        late_s = 0.0
        while ctx.clock.now() < end:
            self.links.judge(late_s)
            served &= {p.vehicle.sysid for p in ctx.active()}  # a dropped one's spot lapses
            if any(p.vehicle.sysid not in served for p in ctx.active()):
                served = self._assign_spots()  # one taken back (its target where it braked)
            if not self.recovery.tasks and not self._awaiting_take_back() and all(
                math.dist(p.vehicle.position_ned[:2], p.target[:2]) < 0.5
                for p in ctx.active() if p.vehicle.follows_targets()
            ):  # fmt: skip
                return  # (one whose GCS failsafe landed it is landing already)
            late_s = await ctx.clock.sleep(ctx.guard_period_s)
        waiting = ", ".join(map(str, self._awaiting_take_back()))
        ctx.event("landing spots not all reached; landing anyway"
                  + (f" (not taken back: {waiting})" if waiting else ""))  # fmt: skip

    async def final_action(self, transition) -> None:
        """The scenario's final action; ``transition(name)`` announces it."""
        ctx = self.ctx
        action = ctx.scenario.mission.final_action
        transition(f"final action: {action}")
        if action == "hold":
            return
        if action == "land":
            ctx.event("spreading out over separate landing spots")
            await self._spread_out_for_landing()
            await self.recovery.close()  # no take-back once they land
        command = "land" if action == "land" else "return_to_launch"
        await self.takeoff.each(action, lambda p: self._end_flight(p, command))
        end = ctx.clock.now() + LANDING_TIMEOUT_SIM_S
        window = self.links.loss_window_wall_s()
        # every vehicle heard, also one out of the swarm (its failsafe landing it)
        while any(p.vehicle.state.armed and p.vehicle.alive(window) for p in ctx.particles):
            if ctx.clock.now() > end:
                ctx.event("vehicles still armed after the landing timeout")
                return
            await ctx.clock.sleep(0.5)
        ctx.event("all vehicles landed and disarmed")

    async def _end_flight(self, p: Particle, command: str) -> None:
        """``land()`` (once nothing airborne is under it) or ``return_to_launch()``; refused
        is fine when the vehicle is on the ground or already in LAND or RTL (its GCS
        failsafe ran in a radio drop-out). From here on it flies on its own (no more
        targets)."""
        v: VehicleLink = p.vehicle
        if command == "land" and v.state.armed:  # the lowest first
            await self.takeoff.wait_for_clear_column(p, above=False)
        p.phase = "landing"
        try:
            await getattr(v, command)()
        except CommandFailed:
            if v.state.armed and not v.dialect.lands_on_its_own(v.state.mode):
                raise
            self.ctx.event(f"vehicle {v.sysid}: already {v.mode_name()}"
                           f"{'' if v.state.armed else ', landed'}")  # fmt: skip
