"""Which vehicles are in the swarm: a silent one, or one heard out of GUIDED, is lost.

:class:`LinkLoss` is a part of :class:`gcs.mission.Mission` (a mixin over its ``scenario``,
``clock``, ``particles`` and ``event``): it judges every vehicle's heartbeat at the guard rate,
drops the lost ones from the swarm, starts taking back (gcs/link/take_back.py) every lost one
heard again, and fails the mission when fewer than 2 stay in the swarm for too long.
"""

from __future__ import annotations

import asyncio

from gcs.link.members import MissionFailed, Particle, flies_guided, mode_name

__all__ = ["HEARTBEAT_PERIOD_SIM_S", "LOST_AFTER_HEARTBEATS", "LinkLoss"]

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


class LinkLoss:
    """Loss of vehicles and the wait for 2 in the swarm (mixed into
    :class:`gcs.mission.Mission`); ``_awake_since_wall``: when the search loop last woke on
    time (wall s), ``_taking_back``: sysid -> its running take-back task."""

    def _active(self) -> list[Particle]:
        return [p for p in self.particles if p.active]

    async def _check_links(self, late_s: float = 0.0) -> None:
        """:meth:`_judge_links`; while fewer than 2 vehicles are in the swarm the search
        waits for them (their take-backs go on), MissionFailed when that lasts
        FAIL_AFTER_MIN_WALL_S (at least the loss window) with none of them heard, or
        REGROUP_TIMEOUT_SIM_S while some are heard but not yet back (a busy machine or a
        GCS stall can run every vehicle's failsafe at once; landed, they need a minute)."""
        silent = self._judge_links(late_s)
        window = self._loss_window_wall_s()
        end = self.clock.wall() + max(FAIL_AFTER_MIN_WALL_S, window)
        regroup_end = self.clock.now() + REGROUP_TIMEOUT_SIM_S
        while len(self._active()) < 2:
            heard = [p.vehicle.sysid for p in self.particles
                     if not p.active and p.vehicle.alive(window)]  # fmt: skip
            if self.clock.wall() > end and (not heard or self.clock.now() > regroup_end):
                left = len(self._active())
                why = (f"no heartbeat for {LOST_AFTER_HEARTBEATS:g} heartbeat periods from "
                       f"vehicle(s) {', '.join(str(s) for s in silent)}" if not heard
                       else f"vehicle(s) {', '.join(str(s) for s in heard)} heard but not "
                       f"taken back within {REGROUP_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
                raise MissionFailed(f"all vehicles lost: {why}" if left == 0
                                    else f"fewer than 2 vehicles remain: {why}")  # fmt: skip
            late_s = await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
            silent = self._judge_links(late_s)

    def _loss_window_wall_s(self) -> float:
        """Wall seconds of silence after which a vehicle is lost: LOST_AFTER_HEARTBEATS
        heartbeat periods of sim time, at least LOST_AFTER_MIN_WALL_S."""
        heartbeats_s = LOST_AFTER_HEARTBEATS * HEARTBEAT_PERIOD_SIM_S / self.clock.speedup
        return max(heartbeats_s, LOST_AFTER_MIN_WALL_S)

    def _judge_links(self, late_s: float) -> list[int]:
        """Drop every active vehicle silent for LOST_AFTER_HEARTBEATS heartbeat periods (sim
        time) from the swarm, and every one heard out of GUIDED or disarmed (its GCS
        failsafe ran in a radio drop-out shorter than the loss window: it ignores GUIDED
        targets now); start taking back (:meth:`_take_back`) every lost one heard
        again. ``late_s``: how late (wall s) the search loop woke for this check; a GCS that
        slept through part of the window has not read its sockets, so vehicles are judged
        only once it has been awake on time for a whole window. Returns the silent ones'
        system ids."""
        window = self._loss_window_wall_s()
        now = self.clock.wall()
        if late_s > 0.5 * window:
            self._awake_since_wall = now
        judged = now - self._awake_since_wall >= window
        lost = []
        for p in self.particles:
            v = p.vehicle
            alive = v.alive(window)
            if not alive:
                lost.append(v.sysid)
            if p.active and not alive and judged:
                p.active = False
                p.lost_at_s.append(round(self.clock.now(), 2))
                silent_s = (now - v.state.heartbeat_wall) * self.clock.speedup
                self.event(f"vehicle {v.sysid} lost: no heartbeat for {silent_s:.1f} sim s; "
                           "dropped from the swarm")  # fmt: skip
            elif p.active and alive and not flies_guided(v):
                p.active = False
                p.lost_at_s.append(round(self.clock.now(), 2))
                armed = "armed" if v.state.armed else "disarmed"
                self.event(f"vehicle {v.sysid} lost: heard in {mode_name(v.state.mode)}, "
                           f"{armed}; dropped from the swarm")  # fmt: skip
            elif (not p.active and p.lost_at_s and alive and v.sysid not in self._taking_back
                  and self.clock.now() >= p.take_back_after_s):  # fmt: skip
                self._taking_back[v.sysid] = asyncio.create_task(self._take_back(p))
        return lost
