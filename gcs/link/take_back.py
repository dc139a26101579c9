"""Taking lost vehicles back into the swarm: after a radio drop-out, a failsafe, a restart.

:class:`TakeBack` is a part of :class:`gcs.mission.Mission` (a mixin over its ``scenario``,
``clock``, ``sensor``, ``status``, ``particles`` and ``event``): one task per returning
vehicle (started by gcs/link/link_loss.py) puts it in GUIDED again, re-arms and takes it off
(gcs/link/takeoff.py) if it is on the ground; --resume takes every vehicle back at once; the
end of the search brings back the ones lost last for the final action.
"""

from __future__ import annotations

import asyncio

import numpy as np

from gcs.link.link_loss import FAIL_AFTER_MIN_WALL_S
from gcs.link.members import MissionFailed, Particle, flies_guided, mode_name
from gcs.link.takeoff import START_TIMEOUT_SIM_S
from gcs.link.vehicle_link import CommandFailed, VehicleLink, streams_for
from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode

__all__ = ["TakeBack"]

TAKE_BACK_RETRY_SIM_S = 10.0  # a take-back that failed is tried again this much later
POSITION_TIMEOUT_SIM_S = 20.0  # a returning vehicle's first position, once streams are asked


class TakeBack:
    """Lost vehicles heard again rejoin the swarm (mixed into :class:`gcs.mission.Mission`)."""

    async def _take_back(self, p: Particle) -> None:
        """A lost vehicle heard again rejoins the swarm: at once if it still flies in GUIDED;
        otherwise (a restarted autopilot on the ground, or one whose GCS failsafe ran LAND or
        RTL) once it is in GUIDED again and, if it is on the ground, has asked-for streams
        again (a rebooted autopilot streams nothing until asked), has been re-armed (with the
        usual back-off) and has taken off towards its target altitude; one whose setup failed
        is configured first. It rejoins once its heartbeat says GUIDED and armed. Runs as a
        task of its own so the search never waits; every command is retried until its
        deadline (a lossy link), a failure is an event, tried again after
        TAKE_BACK_RETRY_SIM_S."""
        v = p.vehicle
        try:
            late = not p.configured
            if late:
                self.event(f"vehicle {v.sysid} answers: configuring it to join late")
                await self._configure_vehicle(p)
            st = v.state
            # disarmed: restarted, or landed by its failsafe (ArduCopter disarms on touchdown);
            # the landed state is not trusted here, its stream may be off on a budget
            grounded = not st.armed
            if grounded or st.mode != CopterMode.GUIDED:
                self.event(f"vehicle {v.sysid} is back in {mode_name(st.mode)}, "
                           f"{'armed' if st.armed else 'disarmed'}"
                           f"{' on the ground' if grounded else ''}: taking it back")  # fmt: skip
                if grounded and not late:  # streams asked for just now when late
                    await self._fresh_position(v)
                await v.set_mode(CopterMode.GUIDED)
                if grounded:
                    # its target, but not below the search volume (a landed one's is the ground)
                    target_d = min(float(p.target[2]), self.scenario.search.max_ned[2])
                    await self._arm_and_climb(v, target_d, again=True)
                n, e, d = v.position_ned  # out of LAND or RTL low down: hold, above the floor
                hold = (n, e, min(d, self.scenario.search.max_ned[2]))
                await self._heard_flying_guided(v, hold)
                going_to_start = self.status == "go to start positions"
                # the next iteration gives it a target (before the search: its start)
                p.target = np.array(p.start_ned if going_to_start else hold, float)
            p.active = True
            p.rejoined_at_s.append(round(self.clock.now(), 2))
            self.event(f"vehicle {v.sysid} is back: rejoins the swarm")
        except CommandFailed as exc:
            p.take_back_after_s = self.clock.now() + TAKE_BACK_RETRY_SIM_S
            self.event(f"vehicle {v.sysid} not taken back ({exc}); trying again in "
                       f"{TAKE_BACK_RETRY_SIM_S:.0f} sim s")  # fmt: skip
        finally:
            self._taking_back.pop(v.sysid, None)

    async def _take_back_all(self) -> None:
        """--resume: every vehicle is taken back by :meth:`_take_back` (GUIDED again; re-armed
        and taken off if its GCS failsafe landed it), all at once, retried every
        TAKE_BACK_RETRY_SIM_S, for up to START_TIMEOUT_SIM_S; those taken back hold where
        they are meanwhile. One still out then is lost (taken back later as any lost
        vehicle); MissionFailed when fewer than 2 are back."""
        self.transition("take back")
        for p in self.particles:
            p.active = False
        end = self.clock.now() + START_TIMEOUT_SIM_S
        while not all(p.active for p in self.particles) and self.clock.now() < end:
            for p in self.particles:
                sysid = p.vehicle.sysid
                if (not p.active and sysid not in self._taking_back
                        and self.clock.now() >= p.take_back_after_s):  # fmt: skip
                    self._taking_back[sysid] = asyncio.create_task(self._take_back(p))
            self._guard_tick(None)
            await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
        for task in self._taking_back.values():
            task.cancel()
        for p in self.particles:
            if not p.active:
                p.lost_at_s.append(round(self.clock.now(), 2))
                self.event(f"vehicle {p.vehicle.sysid} lost: not taken back within "
                           f"{START_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
        if len(self._active()) < 2:
            raise MissionFailed("fewer than 2 vehicles taken back after the resume")

    async def _end_take_backs(self) -> None:
        """The search is over: wait up to FAIL_AFTER_MIN_WALL_S for vehicles lost within
        that time (a busy machine starves some out) to be heard again, then stop every
        take-back and bring every lost vehicle heard flying in GUIDED (also one stopped
        mid-take-off) back for the final action (one in LAND or RTL ends its flight itself).
        One armed in GUIDED but on the ground (its take-back stopped after the re-arm, before
        the take-off) is not flying: it stays out, and disarms on its own as ArduCopter does."""
        recent_s = FAIL_AFTER_MIN_WALL_S * self.clock.speedup
        end = self.clock.wall() + FAIL_AFTER_MIN_WALL_S
        while self.clock.wall() < end and any(
            not p.active and p.lost_at_s and self.clock.now() - p.lost_at_s[-1] < recent_s
            for p in self.particles
        ):
            self._judge_links(await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz))
        for task in self._taking_back.values():
            task.cancel()
        window = self._loss_window_wall_s()
        for p in self.particles:
            v = p.vehicle
            grounded = v.state.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            flying = flies_guided(v) and not grounded
            if not p.active and p.lost_at_s and v.alive(window) and flying:
                p.active = True
                p.rejoined_at_s.append(round(self.clock.now(), 2))
                self.event(f"vehicle {v.sysid} is back: rejoins for the final action")

    async def _heard_flying_guided(self, v: VehicleLink, hold_ned: tuple[float, ...]) -> None:
        """Send ``v`` to ``hold_ned`` (mission frame, m) until its heartbeat says GUIDED and
        armed (ACKs come before the heartbeat that shows them, and :meth:`_judge_links` goes
        by the heartbeat); CommandFailed when that takes POSITION_TIMEOUT_SIM_S. The hold
        keeps one that left LAND just above the ground from settling there and disarming."""
        end = self.clock.now() + POSITION_TIMEOUT_SIM_S
        v.goto(hold_ned, 0.0)
        while not flies_guided(v):
            if self.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: heartbeat not GUIDED and armed within "
                                    f"{POSITION_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await self.clock.sleep(0.2)
            v.goto(hold_ned, 0.0)

    async def _fresh_position(self, v: VehicleLink) -> None:
        """Ask a returning vehicle for the mission's streams again and wait until it reports
        a position (the one held may be from before it went silent); CommandFailed when
        none comes within POSITION_TIMEOUT_SIM_S."""
        held_t = v.state.position_t
        await v.request_streams(streams_for(self.sensor), warn=self.event)
        end = self.clock.now() + POSITION_TIMEOUT_SIM_S
        while v.state.position_t == held_t:
            if self.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: no LOCAL_POSITION_NED within "
                                    f"{POSITION_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await self.clock.sleep(0.2)
