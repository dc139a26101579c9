"""The fleet: every transport on one event loop, vehicles told apart by system id.

A vehicle appears when its first HEARTBEAT arrives on any transport (so a listening
``udpin`` port can serve many vehicles), and the GCS heart-beats to each at 1 Hz of sim time.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.link.clock import MissionClock
from gcs.link.transport import Address, Transport, open_transport
from gcs.link.vehicle_link import DEFAULT_GAS_NAME, VehicleLink
from protocol.mavlink import gcs_heartbeat, new_codec
from protocol.mavlink import mavlink as mav

__all__ = ["Fleet"]

GCS_SYSID = 255

log = logging.getLogger("plumefleet.gcs")


class Fleet:
    """All vehicles the GCS talks to; ``gas_name`` is the NAMED_VALUE_FLOAT name each
    vehicle's gas readings carry."""

    def __init__(
        self,
        clock: MissionClock,
        mission_origin: tuple[float, float, float],
        signing_key: bytes | None = None,
        on_vehicle: Callable[[VehicleLink], None] | None = None,
        gas_name: str = DEFAULT_GAS_NAME,
    ) -> None:
        self.clock = clock
        self.gas_name = gas_name
        self.mission_origin = mission_origin
        self.signing_key = signing_key
        self.encoder = new_codec(GCS_SYSID, 190, signing_key)
        self.vehicles: dict[int, VehicleLink] = {}
        self.transports: list[Transport] = []
        self.on_vehicle = on_vehicle
        self._arrived = asyncio.Event()
        self._heartbeat_task: asyncio.Task | None = None

    async def open(self, urls: list[str]) -> None:
        """Open every vehicle URL and start heart-beating."""
        for url in urls:
            self.transports.append(await open_transport(url, self._route, self.signing_key))
        self._heartbeat_task = asyncio.get_running_loop().create_task(self._heartbeats())

    def _route(self, msg: Any, addr: Address, transport: Transport) -> None:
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
        vehicle.handle(msg)

    async def _heartbeats(self) -> None:
        while True:
            for transport in self.transports:
                if transport.kind == "udpout":  # wake vehicles that wait to be talked to
                    transport.send(gcs_heartbeat().pack(self.encoder))
            for vehicle in self.vehicles.values():
                vehicle.send_heartbeat()
            await self.clock.sleep(1.0)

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
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
        for transport in self.transports:
            report = transport.stats.report()
            if report:
                log.warning("%s: %s", transport.url, report)
            transport.close()
