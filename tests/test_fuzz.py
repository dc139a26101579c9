"""Fuzzing over real UDP on loopback (issue 11 item 8).

A hovering vehicle takes 100,000 hostile datagrams: random bytes, valid frames mutated
(truncated, a bit flipped, a bad CRC, an unknown message id, several frames and junk in one
datagram), every message of the dialect with NaN, infinite, +-1e30 and out-of-range field
values, and every MAV_CMD as COMMAND_LONG and COMMAND_INT with hostile parameters. It must not
crash, must heart-beat on, must hold its position within 0.3 m, and must count every message it
rejected: the expected counts come from decoding the same byte stream here and classifying each
message by what the contract says the vehicle does with it. A flood of 10,000 setpoints a second
(a third of them into the ground, a third out of the fence) is cut to 50 Hz and never followed
out of bounds.

The datagrams are built once with pymavlink (a pool of distinct frames, re-used) and sent with
a plain socket, paced by the vehicle socket's receive queue (/proc/net/udp) so that none is
dropped; the kernel's drop counter for that socket is checked.
"""

from __future__ import annotations

import ast
import itertools
import json
import math
import random
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter

import pytest
from mavclient import (
    ROOT,
    TWO_DRONES,
    Gcs,
    SitlProcess,
    frames_of,
    free_udp_port,
    mav,
    spawn_args,
    stop_process,
)

from gcs.link.decode_stats import DecodeStats
from protocol.mavlink import new_codec
from sitl.autopilot.parameters import PARAMETERS
from sitl.commands import _TARGETED, HANDLERS

SPEEDUP = 2.0
VEHICLE = 1
OTHER_SYSTEM = 9
HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30)
INT_EXTREMES = {
    "uint8_t": (255,),
    "int8_t": (127, -128),
    "uint16_t": (65535,),
    "int16_t": (32767, -32768),
    "uint32_t": (2**32 - 1,),
    "int32_t": (2**31 - 1, -(2**31)),
    "uint64_t": (2**64 - 1,),
    "int64_t": (2**63 - 1, -(2**63)),
}
# A LAND or an RTL is obeyed whatever its parameters (as ArduCopter does: on an unsigned link
# anyone may land a vehicle; MAVLink signing is the defence, tests/test_signing*.py).
OBEYED_ANYHOW = {mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH}
ALWAYS_ACCEPTED = {mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES}  # a harmless reply, any params
TARGET_TYPES = {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"}
COUNTERS = re.compile(r"stopping at sim t=([\d.]+) s; counters (\{.*\})")


# -- building the datagrams ------------------------------------------------------------------
def _hostile_number(ftype: str, rng: random.Random):
    if ftype in ("float", "double"):
        return rng.choice(HOSTILE_FLOATS)
    return rng.choice(INT_EXTREMES[ftype])


def hostile_message(cls, rng: random.Random, target: int):
    """A ``cls`` message with every number NaN, infinite, +-1e30 or its type's extreme (an
    out-of-range enum), text random, addressed to system ``target``."""
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # wire order
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if name == "target_system":
            args.append(target)
        elif name == "time_boot_ms":
            args.append(0)  # "no time stamp": never judged stale, always checked
        elif ftype == "char":
            args.append(bytes(rng.randrange(33, 127) for _ in range(max(n, 1))))
        elif n:
            args.append([_hostile_number(ftype, rng) for _ in range(n)])
        else:
            args.append(_hostile_number(ftype, rng))
    return cls(*args)


def hostile_command(cmd: int, rng: random.Random, target: int, as_int: bool):
    """Command ``cmd`` with random hostile parameters (NaN, infinite, huge; never 0 or 1)."""
    p = [
        rng.choice((*HOSTILE_FLOATS, rng.uniform(1e9, 1e30) * rng.choice((-1, 1))))
        for _ in range(7)
    ]
    if as_int:
        x, y = rng.choice(INT_EXTREMES["int32_t"]), rng.choice(INT_EXTREMES["int32_t"])
        return mav.MAVLink_command_int_message(
            target, 1, rng.choice((0, 3, 6, 255)), cmd, 0, 0, *p[:4], x, y, p[6]
        )
    return mav.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def valid_pool(rng: random.Random, sysid: int = 255) -> list[bytes]:
    """Distinct valid frames: every message type of the dialect three times with hostile
    values (twice to us, once to another system), 300 hostile setpoints, SET_MODE with mode
    numbers no vehicle has, every parameter set to a hostile value, and every MAV_CMD (but
    LAND and RTL) as COMMAND_LONG and COMMAND_INT, five times each; all from ``sysid``."""
    codec = new_codec(sysid, 191)
    frames = []
    for cls in mav.mavlink_map.values():
        for target in (VEHICLE, VEHICLE, OTHER_SYSTEM):
            frames.append(bytes(hostile_message(cls, rng, target).pack(codec)))
    assert len(frames) == 3 * len(mav.mavlink_map)
    for i in range(300):  # setpoints with every type_mask, mode numbers no vehicle has, ...
        kind = (
            mav.MAVLink_set_position_target_local_ned_message,
            mav.MAVLink_set_position_target_global_int_message,
        )[i % 2]
        msg = hostile_message(kind, rng, VEHICLE)
        msg.type_mask, msg.coordinate_frame = rng.randrange(65536), rng.choice((1, 5, 6, 7, 255))
        frames.append(bytes(msg.pack(codec)))
    for mode in (*range(30, 60), 255, 1000, 2**31, 2**32 - 1):
        frames.append(bytes(mav.MAVLink_set_mode_message(VEHICLE, 1, mode).pack(codec)))
    for name in PARAMETERS:  # ... and every parameter set to NaN, an infinity or +-1e30
        value = rng.choice(HOSTILE_FLOATS)
        msg = mav.MAVLink_param_set_message(VEHICLE, 1, name.encode(), value, rng.randrange(11))
        frames.append(bytes(msg.pack(codec)))
    commands = [c for c in mav.enums["MAV_CMD"] if c not in OBEYED_ANYHOW and c < 65535]
    for cmd in commands:
        for i in range(10):
            target = OTHER_SYSTEM if i == 9 else rng.choice((VEHICLE, 0))
            frames.append(bytes(hostile_command(cmd, rng, target, i % 2 == 1).pack(codec)))
    return frames


def mutate(frame: bytes, kind: int, rng: random.Random) -> bytes:
    b = bytearray(frame)
    if kind == 0:
        return bytes(b[: rng.randint(1, len(b) - 1)])  # truncated
    if kind == 1:
        pos = rng.randrange(len(b))
        b[pos] ^= 1 << rng.randrange(8)  # one bit flipped
    elif kind == 2:
        b[-1] ^= 0xFF  # bad CRC
    elif kind == 3:
        b[7:10] = rng.randint(20000, 0xFFFFFF).to_bytes(3, "little")  # an id we lack
    else:
        return bytes(b) * rng.randint(2, 3) + rng.randbytes(rng.randint(1, 20))  # copies, junk
    return bytes(b)


def hostile_datagrams(count: int, seed: int = 8, sysid: int = 255) -> list[bytes]:
    """``count`` datagrams: a quarter random bytes, a quarter mutated valid frames, half
    valid frames with hostile values (cycled through :func:`valid_pool`, from ``sysid``)."""
    rng = random.Random(seed)
    pool = valid_pool(rng, sysid)
    out = []
    for i in range(count):
        kind = i % 4
        if kind == 0:
            out.append(rng.randbytes(rng.randint(1, 280)))
        elif kind == 1:
            out.append(mutate(rng.choice(pool), rng.randrange(5), rng))
        else:
            out.append(pool[i % len(pool)])
    return out


def expected_counts(datagrams: list[bytes]) -> Counter:
    """Decode the stream as the vehicle's decoder for one peer does and classify every
    message by the contract (DESIGN.md: hostile targets, modes, parameters and commands are
    refused; unknown or unhandled messages and those for another system are only counted)."""
    decoder = new_codec(VEHICLE, 1)
    out: Counter = Counter()
    for data in datagrams:
        try:
            messages = decoder.parse_buffer(data) or []
        except Exception:  # as the vehicle: the buffer is reset, one piece of bad data
            decoder.buf, decoder.buf_index = bytearray(), 0
            out["bad_data"] += 1
            continue
        for m in messages:
            kind = m.get_type()
            if kind == "BAD_DATA":
                out["bad_data"] += 1
            elif kind not in HANDLERS:
                out["unhandled"] += 1
            elif kind in _TARGETED and getattr(m, "target_system", 0) not in (0, VEHICLE):
                out["other_sysid"] += 1
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                accepted = m.command in ALWAYS_ACCEPTED
                out["commands_accepted" if accepted else "commands_refused"] += 1
            elif kind == "SET_MODE":
                out["modes_refused"] += 1
            elif kind == "PARAM_SET":
                out["params_refused"] += 1
            elif kind in TARGET_TYPES:
                out["targets_rejected"] += 1
    return out


# -- watching the vehicle --------------------------------------------------------------------
def udp_socket_stats(port: int) -> tuple[int, int]:
    """(receive queue bytes, drops) of the UDP socket bound to 127.0.0.1:``port``."""
    local = f"0100007F:{port:04X}"
    with open("/proc/net/udp") as f:
        table = f.read().splitlines()[1:]
    for line in table:
        f = line.split()
        if f[1] == local:
            return int(f[4].split(":")[1], 16), int(f[-1])
    raise AssertionError(f"no UDP socket on 127.0.0.1:{port}")


class Monitor:
    """The hover's ground station once it flies: a thread that heart-beats (system 255) and
    reads the vehicle's datagrams raw, decoding only HEARTBEAT, SYSTEM_TIME and
    LOCAL_POSITION_NED (the replies to the attack are skipped unparsed, so it keeps up).
    ``positions``: (sim s, n, e, d); ``heartbeats``: sim s of each (the last time stamp
    heard before it); ``armed_guided``: every heartbeat said armed and GUIDED."""

    WATCHED = frozenset({0, 2, 32})

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self.sock = gcs.conn.port
        self.sock.setblocking(False)
        self.decoder = new_codec(255, 190)
        self.positions: list[tuple[float, float, float, float]] = []
        self.heartbeats: list[float] = []
        self.armed_guided = True
        self.t_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                self.gcs.heartbeat()
                next_hb = time.monotonic() + 0.2
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            while True:
                try:
                    data = self.sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                for frame in frames_of(data):  # a datagram holds a batch's frames
                    if frame[0] == 0xFD and int.from_bytes(frame[7:10], "little") in self.WATCHED:
                        for m in self.decoder.parse_buffer(frame) or []:
                            self._take(m)

    def _take(self, m) -> None:
        if m.get_srcSystem() != VEHICLE:
            return
        kind = m.get_type()
        if kind in ("SYSTEM_TIME", "LOCAL_POSITION_NED"):
            self.t_s = max(self.t_s, m.time_boot_ms / 1000.0)
        if kind == "LOCAL_POSITION_NED":
            self.positions.append((self.t_s, m.x, m.y, m.z))
        elif kind == "HEARTBEAT":
            self.heartbeats.append(self.t_s)
            armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.armed_guided = self.armed_guided and armed and m.custom_mode == 4

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def counting_acks(gcs: Gcs) -> Counter:
    """Tally every COMMAND_ACK ``gcs`` receives (accepted / refused) from now on."""
    tally: Counter = Counter()
    recv_match = gcs.conn.recv_match

    def counted(*args, **kwargs):
        m = recv_match(*args, **kwargs)
        if m is not None and m.get_type() == "COMMAND_ACK":
            accepted = m.result == mav.MAV_RESULT_ACCEPTED
            tally["commands_accepted" if accepted else "commands_refused"] += 1
        return m

    gcs.conn.recv_match = counted
    return tally


def hover(tmp_path, altitude_m: float):
    """A vehicle flying GUIDED at ``altitude_m``, its ground station, the ACKs that ground
    station got (the vehicle's counters before any attack) and the position it holds."""
    sitl = SitlProcess(tmp_path, speedup=SPEEDUP)
    gcs = Gcs(sitl.port)
    try:
        acks = counting_acks(gcs)
        gcs.connect()
        gcs.takeoff(altitude_m)
        hold = gcs.recv("LOCAL_POSITION_NED", 30, lambda m: math.hypot(m.vx, m.vy, m.vz) < 0.02)
        assert hold is not None
    except BaseException:
        gcs.close()
        sitl.close()
        raise
    return sitl, gcs, acks, (hold.x, hold.y, hold.z)


def exit_counters(sitl: SitlProcess) -> tuple[float, Counter]:
    """Stop the vehicle; its sim time at exit and the counters its exit log line holds."""
    assert sitl.proc.poll() is None, "the vehicle died"
    assert sitl.close() == 0
    found = COUNTERS.search(sitl.log.read_text())
    assert found, sitl.log.read_text()[-2000:]
    return float(found.group(1)), Counter(ast.literal_eval(found.group(2)))


def send_paced(datagrams: list[bytes], port: int, chunk: int = 64, high_water: int = 32768) -> int:
    """Send every datagram to 127.0.0.1:``port`` from one socket, ``chunk`` at a time, each
    chunk once the receiver's queue holds at most ``high_water`` bytes (so the kernel drops
    none); returns the socket's drop count added meanwhile."""
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    _, drops0 = udp_socket_stats(port)
    try:
        for i in range(0, len(datagrams), chunk):
            end = time.monotonic() + 30.0
            while udp_socket_stats(port)[0] > high_water and time.monotonic() < end:
                time.sleep(0.002)
            for data in datagrams[i : i + chunk]:
                attacker.sendto(data, ("127.0.0.1", port))
    finally:
        attacker.close()
    return udp_socket_stats(port)[1] - drops0


# -- the tests -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def attack():
    datagrams = hostile_datagrams(100_000)
    return datagrams, expected_counts(datagrams)


def test_a_hundred_thousand_hostile_datagrams_leave_a_hover_alone(tmp_path, attack):
    datagrams, expected = attack
    assert expected["targets_rejected"] > 1000 and expected["commands_refused"] > 10_000
    sitl, gcs, before, hold = hover(tmp_path, 5.0)
    monitor = Monitor(gcs)
    try:
        time.sleep(0.5)  # the monitor has heard the vehicle's clock
        t0 = monitor.t_s
        drops = send_paced(datagrams, sitl.port)
        t_sent = monitor.t_s
        time.sleep(3.0 / SPEEDUP + 1.0)  # the last datagrams handled, a few heartbeats more
    finally:
        monitor.close()
        gcs.close()
        if sitl.proc.poll() is not None:
            sitl.close()
    t_exit, got = exit_counters(sitl)
    assert drops == 0, "the kernel dropped datagrams: the counts below cannot be exact"
    # no crash, nothing raised in a handler
    assert got["handler_errors"] == 0, sitl.log.read_text()[-3000:]
    # heart-beating on, armed in GUIDED, 1 Hz of sim time, at its place within 0.3 m
    beats = [t for t in monitor.heartbeats if t >= t0]
    gaps = [b - a for a, b in itertools.pairwise(beats)]
    assert t_sent - t0 > 2.0 and max(gaps) <= 1.5, (t_sent - t0, max(gaps))
    assert monitor.armed_guided
    held = [p for p in monitor.positions if p[0] >= t0]
    worst = max(math.dist(p[1:], hold) for p in held)
    assert len(held) > 10 and worst < 0.3, worst
    # every rejected message counted, exactly as the same byte stream decodes here
    assert got["datagrams"] >= len(datagrams)
    assert got["bad_data"] == expected["bad_data"]
    for key in ("unhandled", "other_sysid", "modes_refused", "params_refused"):
        assert got[key] == expected[key], (key, got[key], expected[key])
    for key in ("commands_refused", "commands_accepted"):
        assert got[key] - before[key] == expected[key], (key, got[key], before[key], expected)
    rejected = got["targets_refused"] + got["targets_rate_limited"] + got["targets_stale"]
    assert rejected == expected["targets_rejected"] and got["targets_applied"] == 0
    print(
        f"fuzz: {len(datagrams)} datagrams over {t_exit - t0:.1f} sim s; worst drift "
        f"{worst * 100:.1f} cm; counted {dict(sorted(got.items()))}"
    )


def flood(hold: tuple[float, float, float], count: int, rng: random.Random) -> list[bytes]:
    """Setpoints from a second sender: a third within 0.5 m of ``hold`` on each axis, a third
    5 m below the ground, a third 400 m out (past FENCE_RADIUS 300 m)."""
    codec = new_codec(255, 191)
    mask = 0b100111111000  # position and yaw
    out = []
    for i in range(count):
        n, e, d = (h + rng.uniform(-0.5, 0.5) for h in hold)
        if i % 3 == 1:
            d = 5.0
        elif i % 3 == 2:
            n = 400.0
        msg = mav.MAVLink_set_position_target_local_ned_message(
            0, VEHICLE, 1, mav.MAV_FRAME_LOCAL_NED, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0
        )
        out.append(bytes(msg.pack(codec)))
    return out


def test_a_setpoint_flood_is_cut_to_50_hz_and_never_followed_out_of_bounds(tmp_path):
    sitl, gcs, _, hold = hover(tmp_path, 10.0)
    monitor = Monitor(gcs)
    datagrams = flood(hold, 30_000, random.Random(4))
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    try:
        time.sleep(0.5)  # the monitor has heard the vehicle's clock
        _, drops0 = udp_socket_stats(sitl.port)
        t0 = monitor.t_s
        start = time.monotonic()
        for i in range(0, len(datagrams), 100):  # 10,000 a wall second, in bursts of 100
            for data in datagrams[i : i + 100]:
                attacker.sendto(data, ("127.0.0.1", sitl.port))
            time.sleep(max(0.0, start + (i + 100) / 10_000 - time.monotonic()))
        wall_s = time.monotonic() - start
        time.sleep(2.0 / SPEEDUP)
        drops = udp_socket_stats(sitl.port)[1] - drops0
    finally:
        attacker.close()
        monitor.close()
        gcs.close()
    t_exit, got = exit_counters(sitl)
    rejected = got["targets_refused"] + got["targets_rate_limited"] + got["targets_stale"]
    # every setpoint the kernel delivered is counted (its drops may include the monitor's)
    counted = got["targets_applied"] + rejected
    assert len(datagrams) - drops <= counted <= len(datagrams), (got, drops)
    assert 0 < got["targets_applied"] <= 50.0 * (t_exit - t0) + 5, (got, t_exit - t0)
    held = [p for p in monitor.positions if p[0] >= t0]
    lowest = max(p[3] for p in held)  # NED: the largest d is the lowest point
    farthest = max(math.hypot(p[1] - hold[0], p[2] - hold[1]) for p in held)
    assert lowest < hold[2] + 1.0 and farthest < 1.0, (lowest, farthest)
    assert monitor.armed_guided  # no fence breach, no failsafe
    print(
        f"flood: {len(datagrams)} setpoints in {wall_s:.1f} wall s, {drops} dropped by the "
        f"kernel; applied {got['targets_applied']} in {t_exit - t0:.1f} sim s, "
        f"rate-limited {got['targets_rate_limited']}, refused {got['targets_refused']}; "
        f"lowest {-lowest:.2f} m up (hold {-hold[2]:.2f}), farthest {farthest:.2f} m"
    )


STRANGER = 77  # the attacker's system id at the ground station: no vehicle of the mission
GCS_DATAGRAMS = 100_000  # at load 30 the GCS takes 4,000-16,000 a wall second (was 1,000-3,000)
# the GCS widens its receive buffer to 4 MiB (gcs/link/transport.py): keep it busy, not full
GCS_CHUNK, GCS_HIGH_WATER = 256, 1 << 20
ENDLESS_SEARCH = TWO_DRONES.replace("max_iterations = 150", "max_iterations = 5000") + (
    "[convergence]\nmin_iterations = 5000\n"
)


def expected_gcs_counts(datagrams: list[bytes]) -> DecodeStats:
    """What the ground station's decoder for one peer must count in this stream: pymavlink's
    own parser (the reference for the GCS's fast path) and the counting rules of
    gcs/link/decode_stats.py."""
    decoder, stats = new_codec(255, 190), DecodeStats()
    for data in datagrams:
        try:
            messages = decoder.parse_buffer(data) or []
        except Exception:
            decoder.buf, decoder.buf_index = bytearray(), 0
            stats.decoder_failed()
            continue
        for m in messages:
            stats.accept(m, "attacker")
    return stats


def test_the_ground_station_counts_every_hostile_datagram_and_flies_on(tmp_path):
    """The same kinds of datagram (100,000, from system 77) at a listening GCS's port during
    a two-drone search that does not end by itself: the search goes on, the GCS heart-beats
    on (no GCS failsafe) with every vehicle in the swarm, nothing raises; stopped with
    SIGINT, summary.json's link_decode holds exactly what the attack's bad data decodes to
    and names system 77 a stranger."""
    datagrams = hostile_datagrams(GCS_DATAGRAMS, seed=9, sysid=STRANGER)
    expected = expected_gcs_counts(datagrams).to_json()
    scenario = tmp_path / "two.toml"
    scenario.write_text(ENDLESS_SEARCH)
    port = free_udp_port()
    for i in range(2):  # a GCS starved for a wall second on a busy machine is not "lost"
        (tmp_path / f"params-{i + 1}.json").write_text(json.dumps({"FS_GCS_TIMEOUT": 15.0}))
    sitls = [
        SitlProcess(
            tmp_path,
            sysid=i + 1,
            extra=["--mavlink", f"udpout:127.0.0.1:{port}", "--scenario", str(scenario), spawn],
        )
        for i, spawn in enumerate(spawn_args(scenario, 2))
    ]
    out = tmp_path / "out"
    url = f"udpin:127.0.0.1:{port}"
    gcs = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs.cli",
            "gcs",
            "--vehicle",
            url,
            "--vehicles",
            "2",
            "--scenario",
            str(scenario),
            "--speedup",
            "5",
            "--sensor",
            "model",
            "--rerun",
            "off",
            "--zenoh",
            "off",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(gcs.stderr), daemon=True)
    reader.start()

    def iterations() -> list[int]:
        return [int(m.group(1)) for x in list(lines) if (m := re.match(r"iteration +(\d+)/", x))]

    try:
        end = time.monotonic() + 120
        while not iterations() and time.monotonic() < end:
            assert gcs.poll() is None, "".join(lines)
            time.sleep(0.1)
        assert iterations(), "".join(lines[-30:])
        first = iterations()[-1]
        try:
            sent_wall = time.monotonic()
            drops = send_paced(datagrams, port, GCS_CHUNK, GCS_HIGH_WATER)
            sent_wall = time.monotonic() - sent_wall
        except AssertionError as exc:  # the GCS's socket went away: it ended
            raise AssertionError(f"{exc}; the GCS said:\n" + "".join(lines[-40:])) from None
        time.sleep(1.0)
        during = iterations()[-1] - first
        # what the vehicles logged while the GCS flew them (once it is stopped they run their
        # failsafe FS_GCS_TIMEOUT later, and a busy machine can take that long to stop them)
        flown_logs = [s.log.read_text() for s in sitls]
        gcs.send_signal(signal.SIGINT)
        gcs.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        stop_process(gcs)
        for s in sitls:
            s.close()
    text = "".join(lines)
    assert drops == 0, "the kernel dropped datagrams: the counts below cannot be exact"
    assert "Traceback" not in text and "Exception" not in text, text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] == "interrupted (SIGINT)", summary["failure"]
    assert during >= 3, during  # the search went on under the attack
    # the GCS heart-beat on (no vehicle ran its GCS failsafe) and kept every vehicle; one
    # starved out for 1.5 wall s by a machine at load 40 is dropped and taken back at once
    for flown in flown_logs:
        assert "GCS failsafe" not in flown, flown[-2000:]
    assert all(v["in_swarm"] for v in summary["vehicles"].values()), summary["vehicles"]
    lost = {k: v["lost"] for k, v in summary["vehicles"].items()}
    assert summary["link_decode"][url] == expected, (summary["link_decode"], expected)
    assert summary["strangers"] == [STRANGER]
    print(
        f"gcs fuzz: {len(datagrams)} datagrams in {sent_wall:.1f} wall s over {during} "
        f"iterations, lost {lost}; counted "
        f"{expected['malformed']} pieces of bad data, "
        f"{sum(expected['unknown_ids'].values())} unknown ids; tick lateness "
        f"{summary['gcs_tick_late_ms']}, loop stall max {summary['gcs_loop_stall_max_ms']} ms"
    )
