"""The GCS heart-beats each vehicle at 2 Hz of sim time (gcs/link/fleet.py GCS_HEARTBEAT_HZ:
at 1 Hz a link losing 20 % trips a 5 s FS_GCS_TIMEOUT now and then), on real UDP sockets."""

from __future__ import annotations

import asyncio
import itertools
import statistics
import time

from mavclient import free_udp_port

from gcs.link.clock import MissionClock
from gcs.link.fleet import Fleet
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec

SPEEDUP = 4.0


class Vehicle(asyncio.DatagramProtocol):
    """Heart-beats to the GCS's port as a vehicle would; notes the wall time of each GCS
    heartbeat it gets."""

    def __init__(self) -> None:
        self.codec = new_codec(1, 1)
        self.heard: list[float] = []

    def datagram_received(self, data: bytes, addr) -> None:
        for msg in self.codec.parse_buffer(data) or []:
            if msg.get_type() == "HEARTBEAT" and msg.type == mav.MAV_TYPE_GCS:
                self.heard.append(time.monotonic())


async def _gcs_heartbeats(wall_s: float) -> list[float]:
    port = free_udp_port()
    fleet = Fleet(MissionClock(SPEEDUP), (0.0, 0.0, 0.0))
    await fleet.open([f"udpin:127.0.0.1:{port}"])
    udp, vehicle = await asyncio.get_running_loop().create_datagram_endpoint(
        Vehicle, local_addr=("127.0.0.1", 0)
    )
    try:
        quad, ardupilot = mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        beat = mav.MAVLink_heartbeat_message(quad, ardupilot, 0, 0, mav.MAV_STATE_STANDBY, 3)
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            udp.sendto(beat.pack(vehicle.codec), ("127.0.0.1", port))
            await asyncio.sleep(0.05)
    finally:
        fleet.close()
        udp.close()
    return vehicle.heard


def test_the_gcs_heart_beats_each_vehicle_twice_a_sim_second():
    heard = asyncio.run(_gcs_heartbeats(3.0))
    gaps_sim_s = [(b - a) * SPEEDUP for a, b in itertools.pairwise(heard)]
    assert len(gaps_sim_s) >= 5, heard
    # a busy machine only delays beats: the typical gap is the period, 0.5 sim s (1 Hz: 1.0)
    assert 0.4 < statistics.median(gaps_sim_s) < 0.75, gaps_sim_s
