"""Which COMMAND_ACK answers which command (issue 11 item 4; gcs/link/command_acks.py): the
GCS's real transport and VehicleLink on 127.0.0.1 against a scripted vehicle on its own UDP
socket, real MAVLink bytes both ways."""

from __future__ import annotations

import asyncio

from mavclient import free_udp_port

from gcs.link.clock import MissionClock
from gcs.link.transport import open_transport
from gcs.link.vehicle_link import VehicleLink
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec

SYSID = 1
INTERVAL = mav.MAV_CMD_SET_MESSAGE_INTERVAL
POSITION = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
SYS_STATUS = mav.MAVLINK_MSG_ID_SYS_STATUS


class ScriptedVehicle(asyncio.DatagramProtocol):
    """Answers each COMMAND_LONG copy through ``script(vehicle, msg)``; keeps every copy."""

    def __init__(self, script) -> None:
        self.script = script
        self.codecs: dict[int, object] = {}
        self.copies: list[tuple[int, int, int]] = []  # (command, param1, confirmation)
        self.udp: asyncio.DatagramTransport | None = None
        self.peer = None
        self.held: list = []

    def connection_made(self, transport) -> None:
        self.udp = transport

    def ack(self, msg, result: int, component: int = 1, target=(255, 190)):
        """An ACK of ``msg`` with ``result`` from ``component``, addressed to ``target``."""
        return component, mav.MAVLink_command_ack_message(msg.command, result, 0, 0, *target)

    def send(self, item) -> None:
        component, msg = item
        codec = self.codecs.setdefault(component, new_codec(SYSID, component))
        self.udp.sendto(msg.pack(codec), self.peer)
        codec.seq = (codec.seq + 1) % 256

    def datagram_received(self, data: bytes, addr) -> None:
        self.peer = addr
        for msg in self.codecs.setdefault(0, new_codec(SYSID, 1)).parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_LONG":
                self.copies.append((msg.command, int(msg.param1), msg.confirmation))
                for item in self.script(self, msg):
                    self.send(item)


async def _commands(script, commands: list[tuple[int, float]]):
    """Send each (command, param1) in turn from a VehicleLink; the results, the link's
    copies per command, its ACK counters and what the vehicle received."""
    loop = asyncio.get_running_loop()
    port = free_udp_port()
    udp, vehicle = await loop.create_datagram_endpoint(
        lambda: ScriptedVehicle(script), local_addr=("127.0.0.1", 0)
    )
    links: list[VehicleLink] = []
    gcs = await open_transport(f"udpin:127.0.0.1:{port}", lambda m, a, t: links[0].handle(m))
    try:
        clock = MissionClock(1.0)
        vehicle_addr = udp.get_extra_info("sockname")
        links.append(VehicleLink(SYSID, gcs, vehicle_addr, new_codec(255, 190), clock, (0, 0, 0)))
        results, attempts = [], []
        for command, param1 in commands:
            results.append(await links[0].command(command, param1, 1e5, timeout_sim_s=10.0))
            attempts.append(links[0].last_attempts)
        await asyncio.sleep(0.2)  # any ACK still on its way is counted
        return results, attempts, links[0].acks.to_json(), vehicle.copies
    finally:
        gcs.close()
        udp.close()


def test_a_late_ack_of_a_retried_command_does_not_answer_the_next_one():
    """The first copy of the position stream request is answered late (only when the next
    request comes), the retry at once: the late ACCEPTED arrives just before the vehicle's
    DENIED for the attitude stream, and must not be taken for it."""

    def script(v: ScriptedVehicle, msg):
        if msg.param1 == POSITION and msg.confirmation == 0:
            v.held.append(v.ack(msg, mav.MAV_RESULT_ACCEPTED))  # answered late
            return []
        if msg.param1 == POSITION:
            return [v.ack(msg, mav.MAV_RESULT_ACCEPTED)]
        late, v.held = v.held, []
        return [*late, v.ack(msg, mav.MAV_RESULT_DENIED)]

    results, attempts, acks, copies = asyncio.run(
        _commands(script, [(INTERVAL, POSITION), (INTERVAL, ATTITUDE)])
    )
    assert results == [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED], (results, acks)
    assert attempts == [2, 1] and acks["stale"] == 1, (attempts, acks)
    assert copies == [(INTERVAL, POSITION, 0), (INTERVAL, POSITION, 1), (INTERVAL, ATTITUDE, 0)]


def test_acks_for_another_ground_station_or_from_another_component_answer_nothing():
    """Before its own DENIED the vehicle's link carries an ACCEPTED for the same command to
    another GCS (component 230, as MAVProxy's) and one from the vehicle's gimbal (component
    154): neither answers this GCS's command (MAVSDK's rule)."""

    def script(v: ScriptedVehicle, msg):
        return [
            v.ack(msg, mav.MAV_RESULT_ACCEPTED, target=(255, 230)),
            v.ack(msg, mav.MAV_RESULT_ACCEPTED, component=154, target=(0, 0)),
            v.ack(msg, mav.MAV_RESULT_DENIED, target=(0, 0)),  # 0: unaddressed, as some send
        ]

    results, attempts, acks, _ = asyncio.run(_commands(script, [(INTERVAL, POSITION)]))
    assert results == [mav.MAV_RESULT_DENIED] and attempts == [1], (results, acks)
    assert acks == {"stale": 0, "foreign": 2, "unmatched": 0}, acks


def test_a_lost_command_costs_one_retry_and_no_genuine_ack_is_discarded():
    """Every first copy is lost on the way (as tests/test_scale.py's late vehicles do): the
    chain that follows a retried one still takes its own answer from its retry, whose ACK
    comes after the window for late answers has passed."""

    def script(v: ScriptedVehicle, msg):
        if msg.confirmation == 0:
            return []
        result = mav.MAV_RESULT_DENIED if msg.param1 == ATTITUDE else mav.MAV_RESULT_ACCEPTED
        return [v.ack(msg, result)]

    commands = [(INTERVAL, POSITION), (INTERVAL, ATTITUDE), (INTERVAL, SYS_STATUS)]
    results, attempts, acks, _ = asyncio.run(_commands(script, commands))
    accepted, denied = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
    assert results == [accepted, denied, accepted], (results, acks)
    assert attempts == [2, 2, 2] and acks["stale"] == 0 and acks["unmatched"] == 0, acks
