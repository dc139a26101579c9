"""Test helpers: pseudo-terminal pairs standing in for serial cables and telemetry radios.

``PtyCable`` joins two pseudo-terminals back to back (what one end writes the other reads), so
a sitl opens one slave and the GCS the other, as over a USB cable. ``Radio`` puts several UDP
vehicles onto ONE pseudo-terminal as a SiK telemetry radio does: both directions share one
air rate (a token bucket, half-duplex), frames that overflow its small buffer are dropped, and
frames from the ground go to the vehicle named by their target_system (or to all), as
mavlink-router routes them. Both run in a thread and count what they carry.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import threading
import time
import tty
from collections import deque

from mavclient import frames_of

from protocol.mavlink import new_codec

__all__ = ["PtyCable", "Radio", "open_pty"]


def open_pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal: (master fd, slave fd, slave path). The slave fd stays open
    here so the master never reads EIO while the real user has not opened it yet."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class PtyCable:
    """Two pseudo-terminals joined back to back; ``paths`` are the two slaves."""

    def __init__(self) -> None:
        self._a = open_pty()
        self._b = open_pty()
        self.paths = (self._a[2], self._b[2])
        self.bytes = [0, 0]  # a->b, b->a
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ends = {self._a[0]: (self._b[0], 0), self._b[0]: (self._a[0], 1)}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(ends), [], [], 0.1)
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    continue
                other, direction = ends[fd]
                self.bytes[direction] += len(data)
                with contextlib.suppress(OSError):  # other side's buffer full: lost, as on a wire
                    os.write(other, data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for fd in (*self._a[:2], *self._b[:2]):
            os.close(fd)


class Radio:
    """UDP vehicles multiplexed onto one pseudo-terminal at ``baud`` (8N1, half-duplex).

    Vehicles send to ``port`` (run them with ``--mavlink udpout:127.0.0.1:PORT``); the
    ground station opens ``path``. ``offered`` and ``carried`` count bytes per wall second
    (index = whole seconds since start), both directions together; ``dropped`` counts frames
    lost to a full buffer (each way), ``dropped_at`` by second. ``burst_bytes`` (at least
    one whole frame, 280 bytes) is what the air may carry at once after a quiet spell."""

    def __init__(self, baud: int, buffer_bytes: int = 2048, burst_bytes: int = 300) -> None:
        self.rate_bytes_per_s = baud / 10.0
        self.buffer_bytes = buffer_bytes
        self.burst_bytes = burst_bytes
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self._pty = open_pty()
        self.path = self._pty[2]
        self.vehicles: dict[int, tuple[str, int]] = {}  # sysid -> UDP address
        self._ground_codec = new_codec(255, 0)
        self._down: deque[tuple[bytes, int]] = deque()  # to the ground station
        self._up: deque[tuple[bytes, int]] = deque()  # to the vehicles, with target_system
        self.queued = [0, 0]
        self.offered: dict[int, int] = {}
        self.carried: dict[int, int] = {}
        self.dropped = [0, 0]  # down, up
        self.dropped_at: dict[int, int] = {}  # frames lost, by second
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def second(self) -> int:
        """Whole wall seconds since the radio started (the index of ``offered``)."""
        return int(time.monotonic() - self._t0)

    def _offer(self, frame: bytes, direction: int, target: int = 0) -> None:
        second = self.second()
        self.offered[second] = self.offered.get(second, 0) + len(frame)
        queue = self._down if direction == 0 else self._up
        if self.queued[direction] + len(frame) > self.buffer_bytes:
            self.dropped[direction] += 1
            self.dropped_at[second] = self.dropped_at.get(second, 0) + 1
            return
        queue.append((frame, target))
        self.queued[direction] += len(frame)

    def _from_vehicles(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if len(data) > 5 and data[0] == 0xFD:  # MAVLink 2: sysid at byte 5
                self.vehicles[data[5]] = addr
            for frame in frames_of(data):  # our sitl packs a batch's frames into a datagram
                self._offer(frame, 0)

    def _from_ground(self) -> None:
        try:
            data = os.read(self._pty[0], 65536)
        except (BlockingIOError, OSError):
            return
        for msg in self._ground_codec.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                self._offer(bytes(msg.get_msgbuf()), 1, getattr(msg, "target_system", 0))

    def _deliver(self, frame: bytes, direction: int, target: int, second: int) -> None:
        """Put ``frame`` on the air; counted in ``second``, the one its tokens were counted in
        (a thread stalled between the two would otherwise move a burst into the next)."""
        self.carried[second] = self.carried.get(second, 0) + len(frame)
        if direction == 0:
            try:
                os.write(self._pty[0], frame)
            except OSError:
                self.dropped[0] += 1
            return
        for sysid, addr in self.vehicles.items():
            if target in (0, sysid):
                self.sock.sendto(frame, addr)

    def _run(self) -> None:
        tokens = 0.0
        last = time.monotonic()
        turn = 0
        while not self._stop.is_set():
            select.select([self.sock, self._pty[0]], [], [], 0.002)
            self._from_vehicles()
            self._from_ground()
            now = time.monotonic()
            tokens = min(self.burst_bytes, tokens + (now - last) * self.rate_bytes_per_s)
            last = now
            while self._down or self._up:  # one air: the two directions take turns
                queue = (self._down, self._up)[turn] or (self._up, self._down)[turn]
                direction = 0 if queue is self._down else 1
                if len(queue[0][0]) > tokens:
                    break
                frame, target = queue.popleft()
                tokens -= len(frame)
                self.queued[direction] -= len(frame)
                self._deliver(frame, direction, target, int(now - self._t0))
                turn = 1 - turn

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()
        os.close(self._pty[0])
        os.close(self._pty[1])
