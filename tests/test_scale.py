"""The GCS at scale (issue 10 items 5 and 6): the vectorised separation guard against a
direct per-drone derivation, the fast MAVLink decoder against pymavlink's own parser, a
vehicle that cannot start, and twelve vehicles configured at once over links that lose the
first copy of every command."""

import asyncio
import math

import numpy as np
import pytest

from gcs.flight.separation import SeparationGuard
from gcs.launcher import LaunchError, SitlFleet
from gcs.link.clock import MissionClock
from gcs.link.decode_stats import DecodeStats
from gcs.link.fleet import Fleet
from gcs.link.frame_decoder import FrameDecoder
from gcs.link.vehicle_link import streams_for
from gcs.mission import Mission
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from protocol.scenario import load_scenario

PLANE = ((1.0, -100.0, -100.0), (1.0, 100.0, -1.0))  # the thesis' vertical search plane
BOX = ((-50.0, -50.0, -60.0), (50.0, 50.0, -1.0))


def direct_guard(guard, targets, positions, leader=None):
    """The guard's rule spelt out drone by drone in plain Python floats: with a leader, the
    others' targets within ``separation_m`` of its target are first moved out to that
    distance; then for drone i and each neighbour j (index order, ``passes`` times), the
    step's component toward j (free axes only) is cut back to
    ``k_pd / approach_time_s * (gap - own separation)``."""
    lo, hi = guard.min_ned, guard.max_ned
    free = [1.0 if h - lo_ > 1e-6 else 0.0 for lo_, h in zip(lo, hi, strict=True)]
    targets = [list(map(float, t)) for t in targets]
    changed = [False] * len(targets)
    if leader is not None:  # first the others' targets go out to separation_m from the leader's
        goal = targets[leader]
        for i, (p, t) in enumerate(zip(positions, targets, strict=True)):
            away = [(a - g) * f for a, g, f in zip(t, goal, free, strict=True)]
            if i == leader or math.hypot(*away) >= guard.separation_m:
                continue
            if math.hypot(*away) < 1e-9:
                away = [(a - g) * f for a, g, f in zip(p, goal, free, strict=True)]
            if math.hypot(*away) < 1e-9:
                away = [0.0, (1.0 if i > leader else -1.0) * free[1], 0.0]
            scale = guard.separation_m / math.hypot(*away)
            roomed = [g + a * scale for g, a in zip(goal, away, strict=True)]
            targets[i] = [min(max(x, lo_), h) for x, lo_, h in zip(roomed, lo, hi, strict=True)]
            changed[i] = True
    out = [list(t) for t in targets]
    gain = guard.k_pd / guard.approach_time_s
    for i, (p, t) in enumerate(zip(positions, targets, strict=True)):
        gaps = {j: math.dist(p, q) for j, q in enumerate(positions) if j != i}
        near = [j for j, g in gaps.items() if g < guard.range_m]
        if not near:
            continue
        step = [a - b for a, b in zip(t, p, strict=True)]
        own = guard.separation_m * (0.5 if i == leader else 1.0)
        for _ in range(guard.passes):
            for j in near:
                toward = [(b - a) * f for a, b, f in zip(p, positions[j], free, strict=True)]
                length = math.hypot(*toward)
                if length < 1e-9:
                    toward = [0.0, (1.0 if i > j else -1.0) * free[1], 0.0]
                    length = math.hypot(*toward) or 1.0
                u = [x / length for x in toward]
                excess = sum(s * x for s, x in zip(step, u, strict=True)) - gain * (gaps[j] - own)
                if excess > 1e-9:
                    step = [s - excess * x for s, x in zip(step, u, strict=True)]
        safe = [min(max(a + s, lo_), h) for a, s, lo_, h in zip(p, step, lo, hi, strict=True)]
        if not np.allclose(safe, out[i]):
            out[i], changed[i] = safe, True
    return np.array(out), np.array(changed)


@pytest.mark.parametrize("n", [2, 6, 24, 48])
@pytest.mark.parametrize("box", [PLANE, BOX], ids=["plane", "box"])
def test_vectorised_guard_equals_the_direct_derivation(n, box):
    rng = np.random.default_rng(n)
    guard = SeparationGuard(2.0, *box)
    lo, hi = np.array(box[0]), np.array(box[1])
    exercised = 0
    for trial in range(4):
        # crowded (drones within a few separations) and spread; targets across each other
        spread = 3.0 if trial % 2 == 0 else 40.0
        centre = np.array([0.0, 0.0, -30.0])
        pos = np.clip(rng.uniform(-spread, spread, (n, 3)) + centre, lo, hi)
        targets = np.clip(pos + rng.normal(0.0, 4.0, (n, 3)), lo, hi)
        if trial == 3 and n >= 3:
            pos[2] = pos[1]  # two drones on top of each other
        leader = int(rng.integers(n)) if trial >= 2 else None
        want, want_changed = direct_guard(guard, targets, pos, leader)
        got, got_changed = guard.apply(targets, pos, leader)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got_changed, want_changed)
        exercised += int(got_changed.sum())
    assert exercised > 0  # the cases made the guard change targets


def test_guard_leaves_lonely_drones_and_far_neighbours_alone():
    guard = SeparationGuard(2.0, *PLANE)
    pos = np.array([[1.0, 0.0, -20.0], [1.0, 40.0, -20.0], [1.0, 1.0, -60.0]])
    targets = np.array([[1.0, 30.0, -20.0], [1.0, 10.0, -20.0], [1.0, 1.0, -61.0]])
    safe, changed = guard.apply(targets, pos)
    np.testing.assert_array_equal(safe, targets)  # every pair farther than range_m (30 m)
    assert not changed.any()


def _stream(rng):
    """MAVLink bytes as a link may carry them: plain MAVLink 2 frames of many kinds, MAVLink
    1 frames, signed frames, a message with arrays, an id our dialect lacks, junk, a bad
    CRC, frames cut short; returned as the list of reads they arrive in."""
    sender = new_codec(7, 1)
    signer = new_codec(8, 1, bytes(range(32)))
    plain = [
        mav.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3),
        mav.MAVLink_local_position_ned_message(1234, 1.5, -2.0, -20.25, 0.1, 0.0, -0.3),
        mav.MAVLink_attitude_message(99, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0),
        mav.MAVLink_named_value_float_message(5, b"PLUME", 1.25e-3),
        mav.MAVLink_statustext_message(6, b"PreArm: Need Position Estimate"),
        mav.MAVLink_param_value_message(b"FS_GCS_TIMEOUT", 5.0, 9, 300, 12),
        mav.MAVLink_command_ack_message(511, 0),
        mav.MAVLink_sys_status_message(1, 1, 1, 500, 12600, -1, 87, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_servo_output_raw_message(10, 0, 1500, 1500, 1500, 1500, 0, 0, 0, 0),
    ]
    arrays = mav.MAVLink_autopilot_version_message(0xFFFF, 1, 2, 3, 4, [1] * 8, [2] * 8,
                                                   [3] * 8, 5, 6, 7)  # fmt: skip
    unknown = bytearray(plain[1].pack(sender))
    unknown[7:10] = (60000).to_bytes(3, "little")  # an id no dialect has (CRC now wrong too)
    frames = []
    for k in range(300):
        roll = rng.random()
        msg = plain[k % len(plain)]
        if roll < 0.70:
            frames.append(bytes(msg.pack(sender)))
        elif roll < 0.75:
            frames.append(bytes(msg.pack(sender, force_mavlink1=True)))
        elif roll < 0.80:
            frames.append(bytes(msg.pack(signer)))
        elif roll < 0.84:
            frames.append(bytes(arrays.pack(sender)))
        elif roll < 0.87:
            frames.append(bytes(unknown))
        elif roll < 0.91:
            frames.append(rng.bytes(int(rng.integers(1, 20))))  # junk
        elif roll < 0.95:
            bad = bytearray(msg.pack(sender))
            bad[-1] ^= 0xFF  # a bad CRC
            frames.append(bytes(bad))
        else:
            frames.append(bytes(msg.pack(sender))[: int(rng.integers(1, 12))])  # cut short
    reads = []
    for frame in frames:  # a datagram per frame mostly; some merged, some split anywhere
        roll = rng.random()
        if roll < 0.1 and reads:
            reads[-1] += frame
        elif roll < 0.2 and len(frame) > 1:
            cut = int(rng.integers(1, len(frame)))
            reads += [frame[:cut], frame[cut:]]
        else:
            reads.append(frame)
    return reads


def _seen(msg):
    """What a consumer can see of a decoded item."""
    if msg.get_type() == "BAD_DATA":
        return ("BAD_DATA", str(msg.reason), bytes(msg.data))
    header = msg.get_header()
    return (msg.to_dict(), msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(),
            header.incompat_flags, bytes(msg.get_msgbuf()))  # fmt: skip


@pytest.mark.parametrize("seed", range(4))
def test_frame_decoder_reports_what_pymavlink_reports(seed):
    reads = _stream(np.random.default_rng(seed))
    fast, reference = FrameDecoder(new_codec(255, 190)), new_codec(255, 190)
    fast_stats, reference_stats = DecodeStats(), DecodeStats()
    got, want = [], []
    for data in reads:
        for msg in fast.parse(data):
            if fast_stats.accept(msg, "peer"):
                got.append(_seen(msg))
        for msg in reference.parse_buffer(data) or []:
            if reference_stats.accept(msg, "peer"):
                want.append(_seen(msg))
    assert got == want
    assert len(want) > 150  # most frames came through
    assert fast_stats.bad == reference_stats.bad and fast_stats.bad  # and bad data was seen
    assert fast_stats.unknown_ids == reference_stats.unknown_ids


def test_frame_decoder_on_a_signed_link_rejects_what_pymavlink_rejects():
    key = bytes(range(32))
    signed = bytes(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(new_codec(3, 1, key)))
    unsigned = bytes(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(new_codec(3, 1)))
    decoder = FrameDecoder(new_codec(255, 190, key))
    kinds = [m.get_type() for m in decoder.parse(signed + unsigned)]
    assert kinds == ["ATTITUDE", "BAD_DATA"]


def test_a_vehicle_that_cannot_start_stops_the_launch_with_its_own_reason(tmp_path):
    fleet = SitlFleet(str(tmp_path / "missing.toml"), tmp_path, 1.0, 0)
    try:
        fleet.start([(0.0, 0.0, 0.0), (0.0, 5.0, 0.0)])
        with pytest.raises(LaunchError, match=r"vehicle \d exited at start: .*missing\.toml"):
            asyncio.run(fleet.watch_start(asyncio.sleep(120), watch_wall_s=60))
    finally:
        fleet.stop()


class LateVehicle(asyncio.DatagramProtocol):
    """A vehicle that drops the first copy of every command (as a link losing the ACK, or an
    autopilot too busy to answer within the GCS's ACK timeout, would): it answers only a
    repeat (``confirmation`` > 0). Heart-beats once talked to; sends its EKF origin when asked
    and its GCS failsafe parameters and WPNAV_SPEED as ArduCopter types them (PARAM_SET is
    answered at once: only commands are late)."""

    def __init__(self, sysid: int) -> None:
        self.codec = new_codec(sysid, 1)
        self.udp: asyncio.DatagramTransport | None = None
        self.peer = None
        self.copies: list[tuple[int, int]] = []  # (command, confirmation) of every copy
        real32, int8 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8
        self.params = {"FS_GCS_TIMEOUT": (5.0, real32), "FS_GCS_ENABLE": (0.0, int8),
                       "WPNAV_SPEED": (500.0, real32),
                       "FS_OPTIONS": (16.0, mav.MAV_PARAM_TYPE_INT32)}  # fmt: skip

    def connection_made(self, transport) -> None:
        self.udp = transport

    def send(self, msg) -> None:
        self.udp.sendto(msg.pack(self.codec), self.peer)
        self.codec.seq = (self.codec.seq + 1) % 256  # as MAVLink.send counts

    def datagram_received(self, data: bytes, addr) -> None:
        self.peer = addr
        for msg in self.codec.parse_buffer(data) or []:
            if msg.get_type() == "PARAM_SET":  # stored as sent, echoed as ArduCopter does
                self.params[msg.param_id] = (msg.param_value, msg.param_type)
            if (
                msg.get_type() in ("PARAM_SET", "PARAM_REQUEST_READ")
                and msg.param_id in self.params
            ):
                value, kind = self.params[msg.param_id]
                self.send(mav.MAVLink_param_value_message(msg.param_id.encode(), value, kind, 1, 0))
            if msg.get_type() != "COMMAND_LONG":
                continue
            self.copies.append((msg.command, msg.confirmation))
            if msg.confirmation == 0:
                continue  # the first copy: lost
            self.send(mav.MAVLink_command_ack_message(msg.command, mav.MAV_RESULT_ACCEPTED))
            if (msg.command == mav.MAV_CMD_REQUEST_MESSAGE
                    and int(msg.param1) == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN):  # fmt: skip
                self.send(mav.MAVLink_gps_global_origin_message(-353632610, 1491652300, 584000, 0))

    async def heartbeats(self) -> None:
        while True:
            if self.peer is not None:
                self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR,
                                                        mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                        0, mav.MAV_STATE_STANDBY, 3))  # fmt: skip
            await asyncio.sleep(0.5)


def test_twelve_vehicles_configure_though_every_first_command_goes_unanswered(tmp_path):
    """Configure at scale: 12 vehicles at once, each answering only the second copy of each
    command; every one ends configured, in the swarm, each command sent exactly twice."""

    async def configure() -> tuple[Mission, list[LateVehicle]]:
        loop = asyncio.get_running_loop()
        fakes, tasks, urls = [], [], []
        for sysid in range(1, 13):
            udp, fake = await loop.create_datagram_endpoint(
                lambda s=sysid: LateVehicle(s), local_addr=("127.0.0.1", 0)
            )
            fakes.append(fake)
            tasks.append(loop.create_task(fake.heartbeats()))
            urls.append(f"udpout:127.0.0.1:{udp.get_extra_info('sockname')[1]}")
        scenario = load_scenario("paper")
        clock = MissionClock(1.0)
        fleet = Fleet(clock, (scenario.origin.lat, scenario.origin.lon, scenario.origin.alt))
        mission = Mission(scenario, fleet, clock, tmp_path, sensor="model", expected=12)
        await fleet.open(urls)
        try:
            await mission._connect()
            await mission.takeoff.configure()
        finally:
            fleet.close()
            for task in tasks:
                task.cancel()
            for fake in fakes:
                fake.udp.close()
        return mission, fakes

    mission, fakes = asyncio.run(configure())
    assert len(mission.particles) == 12
    assert all(p.active and p.configured for p in mission.particles)
    for fake in fakes:
        stream_requests = [c for c in fake.copies if c[0] == mav.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert len(stream_requests) == 2 * len(streams_for("model"))  # each: lost, then answered
        assert sorted({conf for _, conf in stream_requests}) == [0, 1]
