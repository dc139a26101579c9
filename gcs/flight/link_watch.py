"""Which vehicles are in the swarm: a silent one, or one heard out of GUIDED, is lost.

:class:`LinkWatch` judges every vehicle's heartbeat (at the guard rate, called by the phase
that flies), drops the lost ones from the swarm (a vehicle in BRAKE after its GCS failsafe
is one of them), hands every lost one heard again to ``on_return`` (the take-back,
gcs/flight/recovery.py), and fails the mission when fewer than 2 stay in the swarm for too
long.
"""

from __future__ import annotations

from collections.abc import Callable

from gcs.flight.context import FlightContext
from gcs.flight.members import MissionFailed, Particle

__all__ = ["HEARTBEAT_PERIOD_SIM_S", "LOST_AFTER_HEARTBEATS", "LinkWatch"]

HEARTBEAT_PERIOD_SIM_S = 1.0  # a vehicle heart-beats at 1 Hz of its sim time
# Lost after this many heartbeat periods of silence (sim time): the second missed beat is
# half a period overdue, so a killed vehicle is marked within 3 periods of its death.
# There is no wall-time floor: a vehicle wrongly dropped because a busy machine starved it
# still flies GUIDED and rejoins at the next check. What would make the measure wrong is
# the GCS itself stalled (its sockets unread), so silence counts only over a window the
# GCS was awake through (see LinkLoss._check_links).
LOST_AFTER_HEARTBEATS = 2.5
# ... but never less than this wall time: at a high --speedup 2.5 periods are a fraction of a
# wall second, and a busy machine (or a radio bridge starved of CPU) delays heartbeats that
# long (1.5 s held in the suite with two CPU burners beside it; 1.0 s did not); a drone
# dropped for that loses its place for nothing. At --speedup 1.6 or less the heartbeat rule
# alone applies.
LOST_AFTER_MIN_WALL_S = 1.5
# The mission fails when fewer than 2 vehicles have been in the swarm for this long (wall
# s): a busy machine can starve every vehicle process at once for a second or more (seen
# with six sitl processes and a test run beside them on 2 cores); that drops them all as
# lost, and they rejoin as soon as they are heard, but it must not end the mission.
FAIL_AFTER_MIN_WALL_S = 3.0
REGROUP_TIMEOUT_SIM_S = 120.0  # fewer than 2 in the swarm, others heard: wait this long


class LinkWatch:
    """Loss of vehicles and the wait for 2 in the swarm. ``on_return(p)``: a lost vehicle
    is heard again and may be taken back (``p.take_back_after_s`` has passed); the callee
    says whether it is already being taken back (``returning(sysid)``)."""

    def __init__(
        self,
        ctx: FlightContext,
        on_return: Callable[[Particle], None],
        returning: Callable[[int], bool],
    ) -> None:
        self.ctx = ctx
        self.on_return = on_return
        self.returning = returning
        self._awake_since_wall = -float("inf")  # when the loop last woke on time (clock wall s)

    async def check(self, late_s: float = 0.0) -> None:
        """:meth:`judge`; while fewer than 2 vehicles are in the swarm the search
        waits for them (their take-backs go on), MissionFailed when that lasts
        FAIL_AFTER_MIN_WALL_S (at least the loss window) with none of them heard, or
        REGROUP_TIMEOUT_SIM_S while some are heard but not yet back (a busy machine or a
        GCS stall can run every vehicle's failsafe at once; landed, they need a minute)."""
        ctx = self.ctx
        silent = self.judge(late_s)
        window = self.loss_window_wall_s()
        end = ctx.clock.wall() + max(FAIL_AFTER_MIN_WALL_S, window)
        regroup_end = ctx.clock.now() + REGROUP_TIMEOUT_SIM_S
        while len(ctx.active()) < 2:
            heard = [p.vehicle.sysid for p in ctx.particles
                     if not p.active and p.vehicle.alive(window)]  # fmt: skip
            if ctx.clock.wall() > end and (not heard or ctx.clock.now() > regroup_end):
                left = len(ctx.active())
                why = (f"no heartbeat for {LOST_AFTER_HEARTBEATS:g} heartbeat periods from "
                       f"vehicle(s) {', '.join(str(s) for s in silent)}" if not heard
                       else f"vehicle(s) {', '.join(str(s) for s in heard)} heard but not "
                       f"taken back within {REGROUP_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
                raise MissionFailed(f"all vehicles lost: {why}" if left == 0
                                    else f"fewer than 2 vehicles remain: {why}")  # fmt: skip
            late_s = await ctx.clock.sleep(ctx.guard_period_s)
            silent = self.judge(late_s)

    def loss_window_wall_s(self) -> float:
        """Wall seconds of silence after which a vehicle is lost: LOST_AFTER_HEARTBEATS
        heartbeat periods of sim time, at least LOST_AFTER_MIN_WALL_S."""
        heartbeats_s = LOST_AFTER_HEARTBEATS * HEARTBEAT_PERIOD_SIM_S / self.ctx.clock.speedup
        return max(heartbeats_s, LOST_AFTER_MIN_WALL_S)

    def judge(self, late_s: float) -> list[int]:
        """Drop every active vehicle silent for LOST_AFTER_HEARTBEATS heartbeat periods (sim
        time) from the swarm, and every one heard out of GUIDED or disarmed (its GCS
        failsafe ran: BRAKE, LAND or RTL; it ignores GUIDED targets now); hand every lost
        one heard again to ``on_return``. ``late_s``: how late (wall s) the calling loop
        woke for this check; a GCS that slept through part of the window has not read its
        sockets, so vehicles are judged only once it has been awake on time for a whole
        window. Returns the silent ones' system ids."""
        ctx = self.ctx
        window = self.loss_window_wall_s()
        now = ctx.clock.wall()
        if late_s > 0.5 * window:
            self._awake_since_wall = now
        judged = now - self._awake_since_wall >= window
        lost = []
        for p in ctx.particles:
            v = p.vehicle
            alive = v.alive(window)
            if not alive:
                lost.append(v.sysid)
            if p.active and not alive and judged:
                silent_s = (now - v.state.heartbeat_wall) * ctx.clock.speedup
                ctx.drop(p, f"vehicle {v.sysid} lost: no heartbeat for {silent_s:.1f} sim s; "
                            "dropped from the swarm")  # fmt: skip
            elif p.active and alive and not v.follows_targets():
                armed = "armed" if v.state.armed else "disarmed"
                ctx.drop(p, f"vehicle {v.sysid} lost: heard in {v.mode_name()}, "
                            f"{armed}; dropped from the swarm")  # fmt: skip
            elif (not p.active and p.lost_at_s and alive and not self.returning(v.sysid)
                  and ctx.clock.now() >= p.take_back_after_s):  # fmt: skip
                self.on_return(p)
        return lost
