"""Getting the fleet into the air: configure -> GUIDED -> arm -> take off -> go to start.

:class:`TakeOff` is the mission's first phase, given the flight phases' view
(gcs/flight/context.py). Every step runs on all active vehicles at once (:meth:`TakeOff.each`),
and a vehicle whose step fails leaves the swarm to be taken back later
(gcs/flight/recovery.py). Configure sets each vehicle's GCS-loss action and reads it back
(gcs/flight/failsafe_setup.py). A climb starts only where the column above the vehicle is
clear of every airborne vehicle. The take-back and the landing reuse its steps; it sends no
target itself: it proposes them (the sender, gcs/flight/targets.py, sends).
"""

from __future__ import annotations

import asyncio
import logging
import math

import numpy as np

from gcs.flight.context import FlightContext
from gcs.flight.failsafe_setup import set_gcs_failsafe
from gcs.flight.link_watch import HEARTBEAT_PERIOD_SIM_S, LinkWatch
from gcs.flight.members import MissionFailed, Particle
from gcs.flight.targets import TargetSender
from gcs.link.link_budget import budget_vehicles
from gcs.link.vehicle_link import CommandFailed, streams_for

__all__ = ["TakeOff"]

log = logging.getLogger("plumefleet.gcs")

START_TIMEOUT_SIM_S = 240.0
CLIMB_TIMEOUT_SIM_S = 60.0
COLUMN_TIMEOUT_SIM_S = 60.0  # how long a climb waits for the column above it to clear
TAKE_OFF_TRIES = 3  # arm and take off again when a take-off failed because the vehicle disarmed
ARM_TIMEOUT_SIM_S = 120.0  # ArduCopter refuses arming for ~30 sim s after boot (no position yet)


class TakeOff:
    """Configure, GUIDED, arm, take off and fly to the start positions."""

    def __init__(self, ctx: FlightContext, links: LinkWatch, targets: TargetSender) -> None:
        self.ctx = ctx
        self.links = links
        self.targets = targets

    async def each(self, what: str, action, late_ok: bool = False) -> None:
        """``action(particle)`` for every active particle at once; a particle whose action
        raises leaves the swarm (``late_ok``, a setup step: it is taken back like a lost one
        once it answers, and joins the search late); with fewer than 2 left the mission
        fails, naming why."""
        ctx = self.ctx
        active = ctx.active()
        results = await asyncio.gather(*(action(p) for p in active), return_exceptions=True)
        reasons = []
        for p, result in zip(active, results, strict=True):
            if isinstance(result, BaseException):
                if not isinstance(result, Exception):
                    raise result  # cancelled: the mission is being aborted
                reason = (str(result) if isinstance(result, CommandFailed)
                          else f"vehicle {p.vehicle.sysid}: {what} failed: {result!r}")  # fmt: skip
                reasons.append(reason)
                if late_ok:
                    ctx.drop(p, reason + "; it joins the search when it is ready")
                else:
                    p.active = False
                    ctx.event(reason)
        if len(ctx.active()) < 2:
            raise MissionFailed(f"fewer than 2 vehicles left after {what}: " + "; ".join(reasons))

    async def configure(self) -> None:
        ctx = self.ctx
        streams = streams_for(ctx.sensor)
        link = ctx.scenario.link  # link budget (gcs/link/link_budget.py): rates sized to the link
        for line in budget_vehicles([p.vehicle for p in ctx.particles], streams,
                                    ctx.scenario.mission.guard_rate_hz, link.baud,
                                    ctx.clock.speedup, ctx.fleet.signing_key is not None,
                                    link.headroom):  # fmt: skip
            ctx.event(line)
        await self.each("configure", self.configure_vehicle, late_ok=True)

    async def configure_vehicle(self, p: Particle) -> None:
        """Streams, origin, top speed and GCS-loss action of one vehicle, each command
        retried until its deadline (gcs/link/vehicle_link.py); CommandFailed names what did
        not answer. A vehicle that refuses or lacks the failsafe parameters is flown with a
        warning (gcs/flight/failsafe_setup.py)."""
        v = p.vehicle
        await v.request_version()
        await v.request_streams(streams_for(self.ctx.sensor), warn=self.ctx.event)
        await v.request_origin()
        name, to_m_s = v.dialect.top_speed
        try:  # its keep-out sphere grows at this speed when it is not heard
            p.top_speed_m_s = max(await v.read_param(name, timeout_wall_s=1.0) * to_m_s, 1)
        except CommandFailed:
            log.info("vehicle %d: no %s; top speed taken as %.0f m/s",
                     v.sysid, name, p.top_speed_m_s)  # fmt: skip
        p.gcs_failsafe = await set_gcs_failsafe(v, self.ctx.scenario.mission, self.ctx.event)
        p.configured = True

    async def take_off(self, transition) -> None:
        """GUIDED, arm, climb: ``transition(name)`` announces each step."""
        transition("guided")
        ctx = self.ctx
        await self.each("GUIDED", self._guided_on_the_ground, late_ok=True)
        transition("arm")
        await self.each("arming", lambda p: p.vehicle.arm(ARM_TIMEOUT_SIM_S, log=ctx.event),
                        late_ok=True)  # fmt: skip
        transition("take off")
        ctx.enter("take off")
        await self.each("take-off", lambda p: self.arm_and_climb(p, p.start_ned[2]),
                        late_ok=True)  # fmt: skip

    @staticmethod
    async def _guided_on_the_ground(p: Particle) -> None:
        """ArduCopter's GUIDED before arming (its take-off needs it); PX4 enters OFFBOARD
        once its take-off has begun (:meth:`_climb`)."""
        if p.vehicle.dialect.guided_before_takeoff:
            await p.vehicle.follow_targets()

    async def arm_and_climb(self, p: Particle, target_d: float, again: bool = False) -> None:
        """Arm ``p``'s vehicle (at once when it still is), wait for a clear column above it
        and :meth:`_climb` towards ``target_d``, up to TAKE_OFF_TRIES times while it turns
        out disarmed after a failure: one armed and left waiting on the ground (for the
        others, or for a take-off that a lossy link delays) disarms itself after
        DISARM_DELAY (10 s). ``again``: events say "re-armed", "taken off" (a take-back)."""
        v, clock, event = p.vehicle, self.ctx.clock, self.ctx.event
        for tries_left in range(TAKE_OFF_TRIES - 1, -1, -1):
            await v.arm(ARM_TIMEOUT_SIM_S, log=event)
            if again:
                event(f"vehicle {v.sysid} re-armed")
            try:
                await self.wait_for_clear_column(p)
                await self._climb(p, target_d)
            except CommandFailed as exc:
                await clock.sleep(2.0 * HEARTBEAT_PERIOD_SIM_S)  # its heartbeat says
                if tries_left == 0 or v.state.armed:
                    raise
                event(f"{exc}; it disarmed on the ground: arming it again")
                continue
            if again:
                event(f"vehicle {v.sysid} taken off")
            return

    async def wait_for_clear_column(self, p: Particle, above: bool = True) -> None:
        """Wait until the column over ``p`` (``above``: to climb) or under it (to land) is
        clear of every airborne vehicle, by the separation sideways; CommandFailed after
        COLUMN_TIMEOUT_SIM_S."""
        clock = self.ctx.clock
        clear_m = max(self.ctx.scenario.mission.separation_m, 1.0)
        where, to = ("above", "climb") if above else ("below", "land")
        end = clock.now() + COLUMN_TIMEOUT_SIM_S
        said = False
        if above:
            p.phase = "climb wait"  # the sender keeps the others out of its column
        while (blocker := self.targets.in_column(p, above, clear_m)) is not None:
            if not said:
                self.ctx.event(f"vehicle {p.vehicle.sysid}: vehicle {blocker} is {where} it; "
                               f"waiting for a clear column to {to}")  # fmt: skip
                said = True
            if clock.now() > end:
                raise CommandFailed(f"vehicle {p.vehicle.sysid}: the column {where} it stayed "
                                    f"taken for {COLUMN_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await clock.sleep(0.5)

    async def _climb(self, p: Particle, target_d: float) -> None:
        """Take ``p`` off from where it stands towards mission-frame down ``target_d`` (m, at
        least 2 m up) and return once it is half way; CommandFailed if it is refused or
        has not got there within CLIMB_TIMEOUT_SIM_S. It climbs on its own (no target
        sent; an obstacle to the others). PX4 then goes from AUTO.TAKEOFF to OFFBOARD,
        holding the rest of the climb's column (its own mode would stop at the take-off
        altitude and loiter, deaf to targets)."""
        v, clock = p.vehicle, self.ctx.clock
        home_d = v.position_ned[2]
        altitude = max(2.0, home_d - target_d)
        p.phase = "climb"
        await v.takeoff(altitude)
        end = clock.now() + CLIMB_TIMEOUT_SIM_S
        while v.position_ned[2] > home_d - 0.5 * altitude:
            if clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: take-off did not climb "
                                    f"within {CLIMB_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await clock.sleep(0.2)
        if not v.dialect.guided_before_takeoff:
            n, e, _ = v.position_ned
            await v.follow_targets((n, e, target_d))

    async def go_to_start(self) -> None:
        ctx = self.ctx
        for p in ctx.particles:
            p.target = np.array(p.start_ned, float)
        ctx.enter("go to start")
        self.targets.leader = None
        tol = ctx.scenario.mission.start_tolerance_m
        end = ctx.clock.now() + START_TIMEOUT_SIM_S
        late_s = 0.0
        while True:
            self.links.judge(late_s)  # radio drop-outs and failsafes happen here too
            ready = [
                math.dist(p.vehicle.position_ned, p.start_ned) < tol
                and math.hypot(*p.vehicle.state.velocity_ned) < 0.3
                for p in ctx.active()
            ]  # fmt: skip
            if all(ready):
                return
            if ctx.clock.now() > end:
                ctx.event(f"{ready.count(False)} drone(s) not at their start; searching anyway")
                return
            late_s = await ctx.clock.sleep(ctx.guard_period_s)
