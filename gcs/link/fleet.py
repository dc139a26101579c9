"""The fleet: every transport on one event loop, vehicles told apart by system id.

A vehicle appears when its first HEARTBEAT arrives on any transport (so a listening
``udpin`` port can serve many vehicles), and the GCS heart-beats to each at GCS_HEARTBEAT_HZ
(2 Hz) of sim time. Once a PX4 vehicle is heard, every vehicle's last target is kept
streaming too (gcs/link/autopilot_dialect.py: PX4 leaves OFFBOARD without a stream).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.link.autopilot_dialect import SETPOINT_PERIOD_S
from gcs.link.clock import MissionClock
from gcs.link.link_budget import GCS_HEARTBEAT_HZ
from gcs.link.transport import Address, Transport, open_transport
from gcs.link.vehicle_link import DEFAULT_GAS_NAME, VehicleLink
from protocol.mavlink import frame, gcs_heartbeat, new_codec
from protocol.mavlink import mavlink as mav

if TYPE_CHECKING:
    from gcs.flight_log import FlightLog

__all__ = ["Fleet"]

GCS_SYSID = 255
WAKE_PERIOD_WALL_S = 0.1  # a peer not heard yet is heart-beaten this often (wall s)
# links to a vehicle that waits to be talked to (a udpout peer, a tcpin server we connected to:
# in lockstep ours says it is linked only once the ground station spoke)
WAKE_KINDS = ("udpout", "tcp")

log = logging.getLogger("plumefleet.gcs")


class Fleet:
    """All vehicles the GCS talks to; ``gas_name`` is the NAMED_VALUE_FLOAT name each
    vehicle's gas readings carry; ``flight_log`` takes every frame of every transport."""

    def __init__(
        self,
        clock: MissionClock,
        mission_origin: tuple[float, float, float],
        signing_key: bytes | None = None,
        on_vehicle: Callable[[VehicleLink], None] | None = None,
        gas_name: str = DEFAULT_GAS_NAME,
        flight_log: FlightLog | None = None,
    ) -> None:
        self.clock = clock
        self.flight_log = flight_log
        self.gas_name = gas_name
        self.mission_origin = mission_origin
        self.signing_key = signing_key
        self.encoder = new_codec(GCS_SYSID, 190, signing_key)
        self.vehicles: dict[int, VehicleLink] = {}
        self.transports: list[Transport] = []
        self.on_vehicle = on_vehicle
        self._arrived = asyncio.Event()
        self._heartbeat_task: asyncio.Task | None = None
        self._wake_task: asyncio.Task | None = None
        self._setpoint_task: asyncio.Task | None = None
        # lockstep (gcs/link/lockstep.py): every message arriving goes here instead, and the
        # barrier hands them to deliver() in a fixed order
        self.inbox: Callable[[Any, Address, Transport], None] | None = None
        # the system ids the mission flies, once it has chosen them: only their clocks time the
        # mission (a stranger's heartbeat makes a VehicleLink, never a say in sim time)
        self.members: set[int] | None = None

    async def open(self, urls: list[str]) -> None:
        """Open every vehicle URL and start heart-beating. If one cannot be opened (or the
        caller is cancelled meanwhile), those already open are closed before the error goes
        on: none is left for the garbage collector after its event loop has closed."""
        try:
            for url in urls:
                transport = await open_transport(url, self._route, self.signing_key)
                transport.flight_log = self.flight_log
                self.transports.append(transport)
        except BaseException:
            self.close()
            raise
        loop = asyncio.get_running_loop()
        self._heartbeat_task = loop.create_task(self._heartbeats())
        self._wake_task = loop.create_task(self._wake_until_heard())

    def _route(self, msg: Any, addr: Address, transport: Transport) -> None:
        if self.inbox is not None:
            self.inbox(msg, addr, transport)
        else:
            self.deliver(msg, addr, transport)

    def deliver(self, msg: Any, addr: Address, transport: Transport) -> None:
        """Hand one message to its vehicle (made when its first HEARTBEAT comes); its
        time_boot_ms, if it has one, goes to the clock."""
        sysid = msg.get_srcSystem()
        if sysid == GCS_SYSID:
            return
        vehicle = self.vehicles.get(sysid)
        if vehicle is None:
            if msg.get_type() != "HEARTBEAT" or msg.type == mav.MAV_TYPE_GCS:
                return
            vehicle = VehicleLink(sysid, transport, addr, self.encoder, self.clock,
                                  self.mission_origin, self.gas_name)  # fmt: skip
            self.vehicles[sysid] = vehicle
            if self.on_vehicle:
                self.on_vehicle(vehicle)
            self._arrived.set()
        vehicle.address = addr  # a vehicle that reconnects from a new port is followed
        vehicle.transport = transport
        if self._setpoint_task is None and vehicle.dialect.streams_setpoints:
            self._setpoint_task = asyncio.get_running_loop().create_task(self._setpoints())
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and (self.members is None or sysid in self.members):
            self.clock.observe(sysid, boot_ms / 1000.0)
        vehicle.handle(msg)

    def wake(self) -> None:
        """A heartbeat over every link of WAKE_KINDS: wakes vehicles that wait to be talked
        to."""
        for transport in self.transports:
            if transport.kind in WAKE_KINDS:
                transport.send(frame(gcs_heartbeat(), self.encoder))

    async def _wake_until_heard(self) -> None:
        """Heart-beat every link of WAKE_KINDS not heard from yet each WAKE_PERIOD_WALL_S of
        wall time: a vehicle still starting drops the first heartbeats (its port is not
        bound yet), and at 1 Hz it would be heard up to a heartbeat period late."""
        while waiting := [t for t in self.transports if t.kind in WAKE_KINDS and not t.heard]:
            for transport in waiting:
                transport.send(frame(gcs_heartbeat(), self.encoder))
            await asyncio.sleep(WAKE_PERIOD_WALL_S)

    async def _heartbeats(self) -> None:
        """GCS_HEARTBEAT_HZ (2) of nominal sim time on the clock's ``wall()`` base (wall time
        free-running, sim time in lockstep): the vehicles' GCS failsafes must not depend on
        how well the mission's time is estimated from their clocks.

        QGroundControl and MAVProxy heart-beat at 1 Hz. Over a radio losing 20 % of
        datagrams (issue 11 item 4) that trips a vehicle's FS_GCS_TIMEOUT of 5 s now and then:
        five heartbeats in a row lost (0.2^5 per window, far more in a burst or when a busy
        machine delays the GCS by a heartbeat), and a flying vehicle lands. At 2 Hz it takes
        ten in a row, for 21 bytes a vehicle and second more. DESIGN.md sets the vehicles'
        heartbeat rate (1 Hz), not the GCS's."""
        while True:
            self.wake()
            for vehicle in self.vehicles.values():
                vehicle.send_heartbeat()
            if self.flight_log is not None:
                self.flight_log.tick()
            await self.clock.pause(1.0 / (GCS_HEARTBEAT_HZ * self.clock.speedup))

    async def _setpoints(self) -> None:
        """Every vehicle's last target again once SETPOINT_PERIOD_S of sim time has passed
        since it went out (VehicleLink.keep_setpoint: only those whose dialect streams)."""
        while True:
            for vehicle in self.vehicles.values():
                vehicle.keep_setpoint()
            await self.clock.pause(SETPOINT_PERIOD_S / (2.0 * self.clock.speedup))

    async def wait_for(self, count: int, timeout_wall_s: float) -> None:
        """Wait until ``count`` vehicles have heart-beaten (or the timeout passes)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_wall_s
        while len(self.vehicles) < count and loop.time() < end:
            self._arrived.clear()
            try:
                await asyncio.wait_for(self._arrived.wait(), max(0.0, end - loop.time()))
            except TimeoutError:
                break

    def positions(self, sysids: list[int]) -> np.ndarray:
        return np.array([self.vehicles[s].position_ned for s in sysids], dtype=float)

    def close(self) -> None:
        for task in (self._heartbeat_task, self._wake_task, self._setpoint_task):
            if task is not None:
                task.cancel()
        for transport in self.transports:
            report = transport.stats.report()
            if report:
                log.warning("%s: %s", transport.url, report)
            transport.close()
