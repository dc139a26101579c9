"""Taking lost vehicles back into the swarm: after a radio drop-out, a failsafe, a restart.

:class:`Recovery` runs one task per returning vehicle (handed over by gcs/flight/link_watch.py):
it puts the vehicle in GUIDED again where it stands (one that braked on its GCS failsafe
holds its place: no landing, no climb through the swarm), re-arms and takes off one on the
ground (gcs/flight/takeoff.py: only where the column above it is clear), and proposes its hold
point through the sender (gcs/flight/targets.py) until its heartbeat says GUIDED and armed.
--resume takes every vehicle back at once; the end of the search brings back the ones lost
last for the final action. Every task it starts it owns, and :meth:`Recovery.close` ends
them all before the mission's links close.
"""

from __future__ import annotations

import asyncio

import numpy as np

from gcs.flight.context import FlightContext
from gcs.flight.link_watch import FAIL_AFTER_MIN_WALL_S, LinkWatch
from gcs.flight.members import MissionFailed, Particle
from gcs.flight.takeoff import START_TIMEOUT_SIM_S, TakeOff
from gcs.link.vehicle_link import CommandFailed, VehicleLink, streams_for
from protocol.mavlink import mavlink as mav

__all__ = ["Recovery"]

TAKE_BACK_RETRY_SIM_S = 10.0  # a take-back that failed is tried again this much later
POSITION_TIMEOUT_SIM_S = 20.0  # a returning vehicle's first position, once streams are asked


class Recovery:
    """Lost vehicles heard again rejoin the swarm, each by a task of its own."""

    def __init__(self, ctx: FlightContext, takeoff: TakeOff, links: LinkWatch) -> None:
        self.ctx = ctx
        self.takeoff = takeoff
        self.links = links
        self.tasks: dict[int, asyncio.Task] = {}  # sysid: its take-back

    def returning(self, sysid: int) -> bool:
        return sysid in self.tasks

    def start(self, p: Particle) -> None:
        """Take ``p`` back in a task of its own (the search never waits for it)."""
        self.tasks[p.vehicle.sysid] = asyncio.create_task(self._take_back(p))

    async def close(self) -> None:
        """End every take-back and wait until each has ended (before the links close)."""
        tasks = list(self.tasks.values())
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self.tasks.clear()

    async def _take_back(self, p: Particle) -> None:
        """A lost vehicle heard again rejoins the swarm: at once if it still flies in GUIDED;
        otherwise (a vehicle that braked on its GCS failsafe, a restarted autopilot on the
        ground, or one whose failsafe ran LAND or RTL) once it is in GUIDED again where it
        stands and, if it is on the ground, has asked-for streams again (a rebooted
        autopilot streams nothing until asked), has been re-armed (with the usual back-off)
        and has taken off towards its target altitude where the column above it is clear;
        one whose setup failed is configured first. It rejoins once its heartbeat says
        GUIDED and armed. Every command is retried until its deadline (a lossy link), a
        failure is an event, tried again after TAKE_BACK_RETRY_SIM_S."""
        ctx, v = self.ctx, p.vehicle
        try:
            late = not p.configured
            if late:
                ctx.event(f"vehicle {v.sysid} answers: configuring it to join late")
                await self.takeoff.configure_vehicle(p)
            st = v.state
            # disarmed: restarted, or landed by its failsafe (ArduCopter disarms on touchdown);
            # the landed state is not trusted here, its stream may be off on a budget
            grounded = not st.armed
            if grounded or not v.dialect.follows_targets(st.mode):
                ctx.event(f"vehicle {v.sysid} is back in {v.mode_name()}, "
                          f"{'armed' if st.armed else 'disarmed'}"
                          f"{' on the ground' if grounded else ''}: taking it back")  # fmt: skip
                if grounded and not late:  # streams asked for just now when late
                    await self._fresh_position(v)
                if not grounded or v.dialect.guided_before_takeoff:  # PX4: after take-off
                    await v.follow_targets()
                if grounded:
                    # its target, but not below the search volume (a landed one's is the ground)
                    target_d = min(float(p.target[2]), ctx.scenario.search.max_ned[2])
                    await self.takeoff.arm_and_climb(p, target_d, again=True)
                n, e, d = v.position_ned  # where it stands; out of LAND low down: above the floor
                await self._heard_flying_guided(p, (n, e, min(d, ctx.scenario.search.max_ned[2])))
                if ctx.swarm_phase == "go to start":  # else the next iteration gives it one
                    p.target = np.array(p.start_ned, float)
            ctx.rejoin(p)
            ctx.event(f"vehicle {v.sysid} is back: rejoins the swarm")
        except CommandFailed as exc:
            p.phase = "lost"
            p.take_back_after_s = ctx.clock.now() + TAKE_BACK_RETRY_SIM_S
            ctx.event(f"vehicle {v.sysid} not taken back ({exc}); trying again in "
                      f"{TAKE_BACK_RETRY_SIM_S:.0f} sim s")  # fmt: skip
        finally:
            self.tasks.pop(v.sysid, None)

    async def take_back_all(self) -> None:
        """--resume: every vehicle is taken back by :meth:`_take_back` (GUIDED again; re-armed
        and taken off if its GCS failsafe landed it), all at once, retried every
        TAKE_BACK_RETRY_SIM_S, for up to START_TIMEOUT_SIM_S; those taken back hold where
        they are meanwhile. One still out then is lost (taken back later as any lost
        vehicle); MissionFailed when fewer than 2 are back."""
        ctx = self.ctx
        for p in ctx.particles:
            p.active = False
            p.phase = "lost"
            p.target = np.array(p.vehicle.position_ned, float)
        end = ctx.clock.now() + START_TIMEOUT_SIM_S
        while not all(p.active for p in ctx.particles) and ctx.clock.now() < end:
            for p in ctx.particles:
                if (not p.active and not self.returning(p.vehicle.sysid)
                        and ctx.clock.now() >= p.take_back_after_s):  # fmt: skip
                    self.start(p)
            await ctx.clock.sleep(ctx.guard_period_s)
        await self.close()
        for p in ctx.particles:
            if not p.active:
                p.lost_at_s.append(round(ctx.clock.now(), 2))
                ctx.event(f"vehicle {p.vehicle.sysid} lost: not taken back within "
                          f"{START_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
        if len(ctx.active()) < 2:
            raise MissionFailed("fewer than 2 vehicles taken back after the resume")

    async def end_take_backs(self) -> None:
        """The search is over: wait up to FAIL_AFTER_MIN_WALL_S for vehicles lost within
        that time (a busy machine starves some out) to be heard again, then stop every
        take-back and bring every lost vehicle heard flying in GUIDED (also one stopped
        mid-take-off) back for the final action (one in LAND or RTL ends its flight itself).
        One armed in GUIDED but on the ground (its take-back stopped after the re-arm, before
        the take-off) is not flying: it stays out, and disarms on its own as ArduCopter does."""
        ctx, links = self.ctx, self.links
        recent_s = FAIL_AFTER_MIN_WALL_S * ctx.clock.speedup
        end = ctx.clock.wall() + FAIL_AFTER_MIN_WALL_S
        while ctx.clock.wall() < end and any(
            not p.active and p.lost_at_s and ctx.clock.now() - p.lost_at_s[-1] < recent_s
            for p in ctx.particles
        ):
            links.judge(await ctx.clock.sleep(ctx.guard_period_s))
        await self.close()
        window = links.loss_window_wall_s()
        for p in ctx.particles:
            v = p.vehicle
            grounded = v.state.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            flying = v.follows_targets() and not grounded
            if not p.active and p.lost_at_s and v.alive(window) and flying:
                p.target = np.array(v.position_ned, float)  # hold there until the final action
                ctx.rejoin(p)
                ctx.event(f"vehicle {v.sysid} is back: rejoins for the final action")

    async def _heard_flying_guided(self, p: Particle, hold_ned: tuple[float, ...]) -> None:
        """Propose ``hold_ned`` (mission frame, m) for ``p`` until its heartbeat says GUIDED
        and armed (ACKs come before the heartbeat that shows them, and the link watch goes
        by the heartbeat); CommandFailed when that takes POSITION_TIMEOUT_SIM_S. The hold
        keeps one that left LAND just above the ground from settling there and disarming;
        the sender guards it against every other vehicle like any target."""
        clock = self.ctx.clock
        end = clock.now() + POSITION_TIMEOUT_SIM_S
        p.target = np.array(hold_ned, float)
        p.phase = "recovery"
        while not p.vehicle.follows_targets():
            if clock.now() > end:
                raise CommandFailed(f"vehicle {p.vehicle.sysid}: heartbeat not GUIDED and "
                                    f"armed within {POSITION_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await clock.sleep(0.2)

    async def _fresh_position(self, v: VehicleLink) -> None:
        """Ask a returning vehicle for the mission's streams again and wait until it reports
        a position (the one held may be from before it went silent); CommandFailed when
        none comes within POSITION_TIMEOUT_SIM_S."""
        ctx = self.ctx
        held_t = v.state.position_t
        await v.request_streams(streams_for(ctx.sensor), warn=ctx.event)
        end = ctx.clock.now() + POSITION_TIMEOUT_SIM_S
        while v.state.position_t == held_t:
            if ctx.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: no LOCAL_POSITION_NED within "
                                    f"{POSITION_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await ctx.clock.sleep(0.2)
