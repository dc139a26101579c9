"""Getting the fleet into the air: configure -> GUIDED -> arm -> take off -> go to start.

:class:`TakeOff` is a part of :class:`gcs.mission.Mission` (a mixin over its ``scenario``,
``fleet``, ``clock``, ``sensor``, ``particles`` and ``event``); every step runs on all active
vehicles at once (:meth:`TakeOff._each`), and a vehicle whose step fails leaves the swarm to be
taken back later (gcs/link/take_back.py). The take-back and the landing reuse its steps.
"""

from __future__ import annotations

import asyncio
import logging
import math

import numpy as np

from gcs.link.link_budget import budget_vehicles
from gcs.link.link_loss import HEARTBEAT_PERIOD_SIM_S
from gcs.link.members import MissionFailed, Particle
from gcs.link.vehicle_link import CommandFailed, VehicleLink, streams_for
from protocol.modes import CopterMode

__all__ = ["TakeOff"]

log = logging.getLogger("plumefleet.gcs")

START_TIMEOUT_SIM_S = 240.0
CLIMB_TIMEOUT_SIM_S = 60.0
TAKE_OFF_TRIES = 3  # arm and take off again when a take-off failed because the vehicle disarmed
ARM_TIMEOUT_SIM_S = 120.0  # ArduCopter refuses arming for ~30 sim s after boot (no position yet)


class TakeOff:
    """Configure, GUIDED, arm, take off and fly to the start positions (mixed into
    :class:`gcs.mission.Mission`)."""

    async def _each(self, what: str, action, late_ok: bool = False) -> None:
        """``action(particle)`` for every active particle at once; a particle whose action
        raises leaves the swarm (``late_ok``, a setup step: it is taken back like a lost one
        once it answers, and joins the search late); with fewer than 2 left the mission
        fails, naming why."""
        active = [p for p in self.particles if p.active]
        results = await asyncio.gather(*(action(p) for p in active), return_exceptions=True)
        reasons = []
        for p, result in zip(active, results, strict=True):
            if isinstance(result, BaseException):
                if not isinstance(result, Exception):
                    raise result  # cancelled: the mission is being aborted
                reason = (str(result) if isinstance(result, CommandFailed)
                          else f"vehicle {p.vehicle.sysid}: {what} failed: {result!r}")  # fmt: skip
                reasons.append(reason)
                p.active = False
                if late_ok:
                    p.lost_at_s.append(round(self.clock.now(), 2))
                    reason += "; it joins the search when it is ready"
                self.event(reason)
        if sum(p.active for p in self.particles) < 2:
            raise MissionFailed(f"fewer than 2 vehicles left after {what}: " + "; ".join(reasons))

    async def _configure(self) -> None:
        self.transition("configure")
        streams = streams_for(self.sensor)
        link = self.scenario.link  # link budget (gcs/link/link_budget.py): rates sized to the link
        for line in budget_vehicles([p.vehicle for p in self.particles], streams,
                                    self.scenario.mission.guard_rate_hz, link.baud,
                                    self.clock.speedup, self.fleet.signing_key is not None,
                                    link.headroom):  # fmt: skip
            self.event(line)

        await self._each("configure", self._configure_vehicle, late_ok=True)

    async def _configure_vehicle(self, p: Particle) -> None:
        """Streams, origin and FS_GCS_TIMEOUT of one vehicle, each command retried until its
        deadline (gcs/link/vehicle_link.py); CommandFailed names what did not answer."""
        v = p.vehicle
        await v.request_version()
        await v.request_streams(streams_for(self.sensor), warn=self.event)
        await v.request_origin()
        try:
            timeout = await v.read_param("FS_GCS_TIMEOUT", timeout_wall_s=1.0)
            log.info("vehicle %d: FS_GCS_TIMEOUT %.1f s", v.sysid, timeout)
        except CommandFailed as exc:  # optional: only logged
            self.event(f"{exc}; its GCS failsafe timeout is unknown")
        p.configured = True

    async def _take_off(self) -> None:
        self.transition("guided")
        await self._each("GUIDED", lambda p: p.vehicle.set_mode(CopterMode.GUIDED), late_ok=True)
        self.transition("arm")
        await self._each("arming", lambda p: p.vehicle.arm(ARM_TIMEOUT_SIM_S, log=self.event),
                         late_ok=True)  # fmt: skip
        self.transition("take off")
        await self._each("take-off", lambda p: self._arm_and_climb(p.vehicle, p.start_ned[2]),
                         late_ok=True)  # fmt: skip

    async def _arm_and_climb(self, v: VehicleLink, target_d: float, again: bool = False) -> None:
        """Arm ``v`` (at once when it still is) and :meth:`_climb` towards ``target_d``, up
        to TAKE_OFF_TRIES times while it turns out disarmed after a failure: one armed and
        left waiting on the ground (for the others, or for a take-off that a lossy link
        delays) disarms itself after DISARM_DELAY (10 s). ``again``: events say "re-armed",
        "taken off" (a take-back)."""
        for tries_left in range(TAKE_OFF_TRIES - 1, -1, -1):
            await v.arm(ARM_TIMEOUT_SIM_S, log=self.event)
            if again:
                self.event(f"vehicle {v.sysid} re-armed")
            try:
                await self._climb(v, target_d)
            except CommandFailed as exc:
                await self.clock.sleep(2.0 * HEARTBEAT_PERIOD_SIM_S)  # its heartbeat says
                if tries_left == 0 or v.state.armed:
                    raise
                self.event(f"{exc}; it disarmed on the ground: arming it again")
                continue
            if again:
                self.event(f"vehicle {v.sysid} taken off")
            return

    async def _climb(self, v: VehicleLink, target_d: float) -> None:
        """Take ``v`` off from where it stands towards mission-frame down ``target_d`` (m, at
        least 2 m up) and return once it is half way; CommandFailed if it is refused or
        has not got there within CLIMB_TIMEOUT_SIM_S."""
        home_d = v.position_ned[2]
        altitude = max(2.0, home_d - target_d)
        await v.takeoff(altitude)
        end = self.clock.now() + CLIMB_TIMEOUT_SIM_S
        while v.position_ned[2] > home_d - 0.5 * altitude:
            if self.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: take-off did not climb "
                                    f"within {CLIMB_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await self.clock.sleep(0.2)

    async def _go_to_start(self) -> None:
        self.transition("go to start positions")
        for p in self.particles:
            p.target = np.array(p.start_ned, float)
        tol = self.scenario.mission.start_tolerance_m
        end = self.clock.now() + START_TIMEOUT_SIM_S
        late_s = 0.0
        while True:
            self._judge_links(late_s)  # radio drop-outs and failsafes happen here too
            self._guard_tick(leader=None)
            ready = [
                math.dist(p.vehicle.position_ned, p.start_ned) < tol
                and math.hypot(*p.vehicle.state.velocity_ned) < 0.3
                for p in self.particles if p.active
            ]  # fmt: skip
            if all(ready):
                return
            if self.clock.now() > end:
                self.event(f"{ready.count(False)} drone(s) not at their start; searching anyway")
                return
            late_s = await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
