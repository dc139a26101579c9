"""The one way out: every target of every phase leaves through one guard and one sender.

Phases only propose (a particle's ``target`` while its ``phase`` is steered). Each tick, at
``guard_rate_hz`` of sim time from take-off to the last touchdown, :class:`TargetSender`
filters every proposal with the separation guard (gcs/flight/separation.py) against every
airborne vehicle the ground station knows of: the swarm's members, vehicles being taken
back, vehicles in a failsafe and lost ones. A vehicle not heard lately is an obstacle whose
last position grows into a keep-out sphere at its top speed times the position's age, up to
how far it can have got (:meth:`TargetSender.keep_out_m`): a vehicle in GUIDED flies to its
last target and holds there, and so does one that brakes on its GCS failsafe (it stops
sooner); one that lands on it may come down its column; one that returns home, or whose
failsafe is not known, may be anywhere near (LOST_KEEP_OUT_MAX_M). It then sends the steered
vehicles their safe targets and records the closest approach of any two airborne vehicles
(summary.json ``min_separation_m``) from positions fresh enough to be where the vehicles are.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gcs.flight.context import FlightContext
from gcs.flight.members import COLUMN_PHASES, STEERED_PHASES, Particle, airborne
from gcs.flight.separation import SeparationGuard

__all__ = ["TargetSender"]

POSITION_FRESH_SIM_S = 1.0  # a position this old is where the vehicle is (10 telemetry periods)
POSITION_FRESH_MIN_WALL_S = 0.3  # ... and at least 0.3 wall s (a fast run on a busy machine)
STOP_TIME_S = 2.0  # a vehicle stops within this: BRAKE plans 2.0 s from 5 m/s (ArduCopter's)
OVERSHOOT = 1.5  # a PD loop of damping 0.35 overshoots a step by about 30 %: half again, to be safe
LOST_KEEP_OUT_MAX_M = 30.0  # a vehicle returning home, or with a failsafe not known
COLUMN_MARGIN_M = 1.0  # a kept column is this much wider than the clear one a climb waits for
# A vehicle unheard this long (sim s) is no longer kept out of: its process or its radio is
# gone for good, as far as the mission can tell (ArduPilot's AP_Avoidance likewise drops
# obstacles it has not heard of for a while). A braked one would still hover there.
OBSTACLE_FORGET_SIM_S = 30.0


class TargetSender:
    """The separation guard and the sender over every vehicle of the mission.

    ``leader``: the system id the guard lets close in on the best point (the planner's),
    or None. ``min_separation_m`` / ``closest_pair``: the closest approach of two airborne
    vehicles seen so far, and their system ids."""

    def __init__(self, ctx: FlightContext) -> None:
        self.ctx = ctx
        s = ctx.scenario
        self.guard = SeparationGuard(s.mission.separation_m, s.search.min_ned, s.search.max_ned)
        self.leader: int | None = None
        self._sent: dict[int, np.ndarray] = {}  # sysid: the last target sent to it
        self.min_separation_m = math.inf
        self.closest_pair: tuple[int, int] | None = None

    def _fresh_s(self) -> float:
        return max(POSITION_FRESH_SIM_S, POSITION_FRESH_MIN_WALL_S * self.ctx.clock.speedup)

    def keep_out_m(self, p: Particle) -> float:
        """How far from its last reported position ``p`` may be by now, m: its top speed
        times the time since that position was heard beyond :meth:`_fresh_s`, at most its
        reach. In GUIDED it
        flies to the last target it was sent and holds there (overshooting by at most
        OVERSHOOT of the way, plus its speed for STOP_TIME_S); braking on its GCS failsafe
        it stops within that too, and with it off it holds its target. Landing on it, it
        may come down to the ground below; returning home or with an action not known
        (read back at configure: gcs/flight/failsafe_setup.py), LOST_KEEP_OUT_MAX_M."""
        v = p.vehicle
        over_s = v.position_heard_s() - self._fresh_s()
        if over_s <= 0.0:
            return 0.0
        pos = np.array(v.position_ned)
        goal = self._sent.get(v.sysid, pos)
        reach = OVERSHOOT * float(np.linalg.norm(goal - pos))
        reach += STOP_TIME_S * math.hypot(*v.state.velocity_ned)
        action = p.gcs_failsafe.get("action")
        if action == "land":
            reach = max(reach, -float(pos[2]))  # its column, down to the mission's ground
        elif action not in ("brake", "hold", "off"):
            reach = LOST_KEEP_OUT_MAX_M
        return min(p.top_speed_m_s * over_s, reach)

    def in_column(self, p: Particle, above: bool, clear_m: float) -> int | None:
        """The system id of a vehicle in the column over (``above``: airborne) or under
        ``p`` (airborne or landed there): closer sideways than ``clear_m`` plus its keep-out
        radius, higher (or lower) down; None when the column is clear. A climb, or a
        landing, there would go through it."""
        n, e, d = p.vehicle.position_ned
        for q in self.ctx.particles:
            if q is p or q.vehicle.state.position_local is None:
                continue
            if above and not airborne(q.vehicle):
                continue
            qn, qe, qd = q.vehicle.position_ned
            if (qd < d if above else qd > d) and math.hypot(qn - n, qe - e) < (
                clear_m + self.keep_out_m(q)
            ):
                return q.vehicle.sysid
        return None

    def tick(self) -> None:
        """Guard every proposal against every airborne vehicle, send the steered ones,
        record the closest approach."""
        known = [p for p in self.ctx.particles
                 if p.vehicle.state.position_local is not None
                 and (airborne(p.vehicle) or p.phase in STEERED_PHASES)
                 and p.vehicle.position_heard_s() <= OBSTACLE_FORGET_SIM_S]  # fmt: skip
        if not known:
            return
        pos = self.ctx.fleet.positions([p.vehicle.sysid for p in known])
        steered = np.array([p.phase in STEERED_PHASES for p in known], dtype=bool)
        columns = self._column_points(pos[steered])
        if steered.any() and len(known) + len(columns) >= 2:
            targets = np.where(steered[:, None], np.array([p.target for p in known]), pos)
            radii = np.array([self.keep_out_m(p) for p in known]
                             + [COLUMN_MARGIN_M] * len(columns))  # fmt: skip
            lead = next((i for i, p in enumerate(known) if p.vehicle.sysid == self.leader), None)
            every = np.vstack([pos, columns]) if len(columns) else pos
            guard = self._guard_for(targets[steered])
            safe, _ = guard.apply(np.vstack([targets, columns]) if len(columns) else targets,
                                  every, lead, np.r_[steered, np.zeros(len(columns), bool)],
                                  radii)  # fmt: skip
        else:
            safe = np.array([p.target for p in known])
        for p, target in zip(known, safe[: len(known)], strict=True):
            if p.phase in STEERED_PHASES:
                p.vehicle.goto(tuple(float(x) for x in target), 0.0)
                self._sent[p.vehicle.sysid] = target
        self._record(known, pos)

    def _column_points(self, steered_pos: np.ndarray) -> np.ndarray:
        """Obstacles that keep the columns of vehicles about to climb, or climbing, clear:
        for each such column, its point at each steered vehicle's altitude (above the
        column's foot), (M, 3) NED. A vehicle taken back from the ground climbs only once
        its column is clear (gcs/flight/takeoff.py): these make the others clear it."""
        feet = [
            p.vehicle.position_ned
            for p in self.ctx.particles
            if p.phase in COLUMN_PHASES and p.vehicle.state.position_local is not None
        ]
        points = [(n, e, d) for n, e, foot_d in feet for d in steered_pos[:, 2] if d < foot_d]
        return np.array(points, dtype=float).reshape(-1, 3)

    def _guard_for(self, proposals: np.ndarray) -> SeparationGuard:
        """The guard with its box widened to hold every proposal (landing spots, a vehicle
        taken back where it braked): the guard only keeps its pushes inside it."""
        g = self.guard
        lo = np.minimum(g.min_ned, proposals.min(axis=0))
        hi = np.maximum(g.max_ned, proposals.max(axis=0))
        if np.array_equal(lo, g.min_ned) and np.array_equal(hi, g.max_ned):
            return g
        return dataclasses.replace(g, min_ned=tuple(lo), max_ned=tuple(hi))

    def _record(self, known: list[Particle], positions: np.ndarray) -> None:
        """Keep the smallest distance between two airborne vehicles seen so far, from
        positions heard at most :meth:`_fresh_s` ago: a vehicle whose link has gone dark
        flies on, so its last-heard position is not where it is."""
        fresh_s = self._fresh_s()
        keep = np.array([airborne(p.vehicle) and p.vehicle.position_heard_s() <= fresh_s
                         for p in known], dtype=bool)  # fmt: skip
        if keep.sum() < 2:
            return
        pos = positions[keep]
        gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
        np.fill_diagonal(gaps, np.inf)
        i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
        if gaps[i, j] < self.min_separation_m:
            self.min_separation_m = float(gaps[i, j])
            ids = [p.vehicle.sysid for p, k in zip(known, keep, strict=True) if k]
            self.closest_pair = (min(ids[i], ids[j]), max(ids[i], ids[j]))

    async def run(self) -> None:
        """:meth:`tick` at the guard rate, until cancelled."""
        while True:
            self.tick()
            await self.ctx.clock.sleep(self.ctx.guard_period_s)
