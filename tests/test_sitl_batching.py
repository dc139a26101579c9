"""The vehicle's telemetry leaves in batches: every frame sent in one physics batch goes out in
one UDP datagram (several whole MAVLink frames, at most sitl.link.MAX_DATAGRAM_BYTES), as
ArduPilot's UDP driver flushes its buffer. Checked on the wire, with a raw socket beside a
pymavlink ground station on the same vehicle (it answers every peer with the same datagrams):
pymavlink yields every frame the datagrams hold, in order; the rates asked for by
SET_MESSAGE_INTERVAL hold in sim time; a datagram holds one batch's frames; a parameter list
is split into datagrams that fit the MTU. MAVProxy and MAVSDK reading such datagrams are
tests/test_mavproxy.py and tests/test_mavsdk.py (they fly this vehicle).
"""

from __future__ import annotations

import contextlib
import select
import socket
import time

from mavclient import Gcs, SitlProcess, frames_of

from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from sitl.link import MAX_DATAGRAM_BYTES
from sitl.vehicle import SERVICE_S

SPEEDUP = 5.0
BATCH_MS = SERVICE_S * 1000.0
RATES_HZ = {"ATTITUDE": 40.0, "GLOBAL_POSITION_INT": 3.0, "SYS_STATUS": 7.0}
WINDOW_S = (8.0, 14.0)  # sim s of the vehicle's clock compared


class RawPeer:
    """A second ground station that reads the vehicle's datagrams as bytes."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.vehicle = ("127.0.0.1", port)
        self.codec = new_codec(254, 190)
        self.decoder = new_codec(254, 190)
        self.datagrams: list[bytes] = []

    def heartbeat(self) -> None:
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 0)
        self.sock.sendto(hb.pack(self.codec), self.vehicle)

    def read(self) -> None:
        while True:
            try:
                self.datagrams.append(self.sock.recv(65536))
            except BlockingIOError:
                return

    def close(self) -> None:
        self.sock.close()


def _key(msg) -> tuple[int, int]:
    return msg.get_msgId(), msg.get_seq()


def _window(messages: list, lo_s: float, hi_s: float) -> tuple[list, float]:
    """Messages from the first ATTITUDE at or after ``lo_s`` to the first at or after ``hi_s``
    (vehicle sim time), so two peers' lists cover the same stretch of the same stream; and
    the sim seconds between those two."""
    marks = [i for i, m in enumerate(messages) if m.get_type() == "ATTITUDE"]
    start = next(i for i in marks if messages[i].time_boot_ms >= lo_s * 1000)
    end = next(i for i in marks if messages[i].time_boot_ms >= hi_s * 1000)
    span_ms = messages[end].time_boot_ms - messages[start].time_boot_ms
    return messages[start:end], span_ms / 1000.0


def _capture(sitl: SitlProcess, gcs: Gcs, raw: RawPeer, until_sim_s: float) -> list:
    """Read both peers until the vehicle's clock passes ``until_sim_s``; pymavlink's list."""
    seen, t_s, next_hb = [], 0.0, 0.0
    end = time.monotonic() + 120.0
    while t_s < until_sim_s and time.monotonic() < end:
        if time.monotonic() >= next_hb:
            gcs.heartbeat()
            raw.heartbeat()
            next_hb = time.monotonic() + 0.2
        select.select([gcs.conn.port, raw.sock], [], [], 0.05)
        raw.read()
        while (msg := gcs.conn.recv_match(blocking=False)) is not None:
            seen.append(msg)
            if msg.get_type() == "ATTITUDE":
                t_s = msg.time_boot_ms / 1000.0
    assert t_s >= until_sim_s, f"the vehicle's clock got to {t_s} s only"
    return seen


@contextlib.contextmanager
def _vehicle_with_two_peers(tmp_path):
    """A sitl, a connected pymavlink GCS and a raw peer on its port; all closed after."""
    sitl = SitlProcess(tmp_path, speedup=SPEEDUP)
    gcs = Gcs(sitl.port)
    raw = RawPeer(sitl.port)
    try:
        gcs.connect()
        yield sitl, gcs, raw
    finally:
        raw.close()
        gcs.close()
        sitl.close()


def test_one_datagram_per_batch_holds_whole_frames_pymavlink_reads_them_all(tmp_path):
    with _vehicle_with_two_peers(tmp_path) as (sitl, gcs, raw):
        for name, hz in RATES_HZ.items():
            msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
            ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            assert ack.result == mav.MAV_RESULT_ACCEPTED
        seen = _capture(sitl, gcs, raw, WINDOW_S[1] + 1.0)
        assert sitl.proc.poll() is None
    decoded, multi, batches = [], 0, []
    for data in raw.datagrams:
        assert len(data) <= MAX_DATAGRAM_BYTES
        frames = frames_of(data)
        multi += len(frames) > 1
        msgs = [m for f in frames for m in raw.decoder.parse_buffer(f) or []]
        assert len(msgs) == len(frames), "not whole frames only (a frame split, garbage)"
        stamps = [m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")]
        if stamps:  # one batch's frames: sim times less than a batch apart
            assert max(stamps) - min(stamps) < BATCH_MS, [m.get_type() for m in msgs]
            batches.append(min(stamps))
        decoded.extend(m for m in msgs if m.get_srcSystem() == 1)
    assert multi > 0, "no datagram held several frames"
    assert len(set(batches)) == len(batches), "a batch's frames came in two datagrams"

    (ours, span_s), (theirs, _) = _window(decoded, *WINDOW_S), _window(seen, *WINDOW_S)
    # pymavlink took every frame of every datagram, in order (none lost, none invented)
    assert [_key(m) for m in theirs] == [_key(m) for m in ours]
    for name, hz in RATES_HZ.items():  # the rates asked for, in sim time (+-1 message)
        count = sum(m.get_type() == name for m in ours)
        assert abs(count - hz * span_s) <= 1.0, (name, count, hz * span_s)
    heartbeats = sum(m.get_type() == "HEARTBEAT" for m in ours)
    assert abs(heartbeats - span_s) <= 1.0  # the default 1 Hz, untouched


def test_a_parameter_list_is_split_into_datagrams_that_fit_the_mtu(tmp_path):
    with _vehicle_with_two_peers(tmp_path) as (_sitl, gcs, raw):
        raw.heartbeat()
        assert gcs.recv("HEARTBEAT", 10) is not None  # the vehicle has heard both peers
        raw.read()
        raw.datagrams.clear()
        gcs.conn.mav.param_request_list_send(1, 1)
        values: dict[int, object] = {}
        end = time.monotonic() + 30.0
        while time.monotonic() < end:
            msg = gcs.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            raw.read()  # as it comes: a socket left unread overflows with telemetry when slow
            if msg is not None:
                values[msg.param_index] = msg
                if len(values) == msg.param_count:
                    break
        time.sleep(0.5)  # the list's last datagrams to the raw peer
        raw.read()
    count = next(iter(values.values())).param_count
    assert sorted(values) == list(range(count)), "every parameter once"
    frames = [frames_of(d) for d in raw.datagrams]
    param_frames = [f for fs in frames for f in fs if f[7] == mav.MAVLINK_MSG_ID_PARAM_VALUE]
    assert len(param_frames) == count  # the raw peer got the same list
    assert max(len(d) for d in raw.datagrams) <= MAX_DATAGRAM_BYTES
    carrying = [d for d, fs in zip(raw.datagrams, frames, strict=True)
                if any(f[7] == mav.MAVLINK_MSG_ID_PARAM_VALUE for f in fs)]  # fmt: skip
    assert max(len(d) for d in carrying) > MAX_DATAGRAM_BYTES - 280  # packed: no room left
    assert len(carrying) < count / 10
