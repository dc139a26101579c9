"""A seeded lossy UDP proxy on loopback, standing for a telemetry radio between the GCS and one
vehicle (issue 11 items 4 and 5).

The GCS sends to ``port``; the proxy forwards to the vehicle's ``target_port`` and the answers
back to whoever spoke last. Each datagram, each way, is dropped with probability ``loss``,
otherwise delivered after ``delay_s`` +- ``jitter_s`` (uniform), which reorders datagrams
sent closer together than the jitter; a share ``reorder`` is held back by ``hold_s`` more
(overtaken by the ones after it), a share ``duplicate`` is delivered twice (the copy with a
delay of its own). ``dark = True`` drops everything both ways (a radio drop-out). Every
decision comes from ``random.Random(seed)``; ``stats`` counts what was done, per direction
("up": GCS to vehicle, "down": vehicle to GCS).

:class:`ProxyProcess` runs one in a process of its own (``python tests/lossy_proxy.py
TARGET_PORT SEED``, driven through its stdin), as each radio is a device of its own: a test
process starved of CPU on a busy machine then stalls no link, let alone all of them at once.
"""

from __future__ import annotations

import heapq
import json
import random
import select
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from mavclient import frames_of

__all__ = ["LossyProxy", "ProxyProcess"]


class LossyProxy:
    """One vehicle's lossy link; runs in a daemon thread until :meth:`close`."""

    def __init__(
        self,
        target_port: int,
        seed: int,
        loss: float = 0.2,
        delay_s: float = 0.05,
        jitter_s: float = 0.03,
        duplicate: float = 0.05,
        reorder: float = 0.05,
        hold_s: float = 0.1,
    ) -> None:
        if not (0.0 <= loss < 1.0 and 0.0 <= duplicate <= 1.0 and 0.0 <= reorder <= 1.0):
            raise ValueError("loss, duplicate and reorder are probabilities (loss below 1)")
        if jitter_s > delay_s:
            raise ValueError("jitter_s must not exceed delay_s (no negative delays)")
        self.loss, self.delay_s, self.jitter_s = loss, delay_s, jitter_s
        self.duplicate, self.reorder, self.hold_s = duplicate, reorder, hold_s
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.target = ("127.0.0.1", target_port)
        self.dark = False
        self.stats: Counter[str] = Counter()
        self._peer: tuple[str, int] | None = None
        self._queue: list[tuple[float, int, bytes, tuple[str, int]]] = []  # (due, n, data, to)
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _schedule(self, data: bytes, to: tuple[str, int], way: str) -> None:
        """Decide one datagram's fate: dropped, or queued (maybe held back, maybe twice)."""
        self.stats[f"{way}_in"] += 1
        if self.dark:
            self.stats[f"{way}_dark"] += 1
            return
        if self.rng.random() < self.loss:
            self.stats[f"{way}_dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.duplicate else 1
        self.stats[f"{way}_duplicated"] += copies - 1
        if copies > 1:  # the MAVLink frames copied (our sitl packs a batch into a datagram)
            self.stats[f"{way}_duplicated_frames"] += len(frames_of(data))
        now = time.monotonic()
        for _ in range(copies):
            delay = self.rng.uniform(self.delay_s - self.jitter_s, self.delay_s + self.jitter_s)
            if self.rng.random() < self.reorder:
                delay += self.hold_s
                self.stats[f"{way}_held"] += 1
            self._n += 1
            heapq.heappush(self._queue, (now + delay, self._n, data, to))

    def _deliver_due(self) -> None:
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _, _, data, to = heapq.heappop(self._queue)
            way = "up" if to == self.target else "down"
            if self.dark:  # the radio went dark while it was in the air
                self.stats[f"{way}_dark"] += 1
                continue
            try:
                self.sock.sendto(data, to)
                self.stats[f"{way}_delivered"] += 1
            except OSError:
                self.stats[f"{way}_send_errors"] += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            wait = 0.2 if not self._queue else max(0.0, self._queue[0][0] - time.monotonic())
            try:
                readable, _, _ = select.select([self.sock], [], [], wait)
            except (OSError, ValueError):
                return  # closed
            if readable:
                try:
                    data, addr = self.sock.recvfrom(65536)
                except OSError:
                    return
                if addr == self.target:
                    if self._peer is not None:
                        self._schedule(data, self._peer, "down")
                else:
                    self._peer = addr
                    self._schedule(data, self.target, "up")
            self._deliver_due()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


class ProxyProcess:
    """A :class:`LossyProxy` (default settings) in a child process; ``dark`` switches it,
    ``stats`` are its counters (the last ones read once it is closed)."""

    def __init__(self, target_port: int, seed: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), str(target_port), str(seed)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
        )  # fmt: skip
        line = self.proc.stdout.readline()
        if not line.startswith("port "):
            self.close()
            raise RuntimeError(f"lossy proxy did not start: {line!r}")
        self.port = int(line.split()[1])
        self._dark = False
        self._stats: Counter[str] = Counter()
        self._lock = threading.Lock()  # dark is switched from a thread of the test

    @property
    def dark(self) -> bool:
        return self._dark

    @dark.setter
    def dark(self, value: bool) -> None:
        with self._lock:
            if self.proc.poll() is None:
                self.proc.stdin.write("dark\n" if value else "bright\n")
            self._dark = value

    @property
    def stats(self) -> Counter[str]:
        with self._lock:
            if self.proc.poll() is None:
                self.proc.stdin.write("stats\n")
                self._stats = Counter(json.loads(self.proc.stdout.readline()))
            return self._stats

    def close(self) -> None:
        """Read its last counters, then stop it (killed if it does not stop)."""
        if self.proc.poll() is not None:
            return
        try:
            _ = self.stats
            self.proc.stdin.write("quit\n")
            self.proc.wait(timeout=10)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(timeout=10)


def main() -> None:
    """``TARGET_PORT SEED``: print ``port N``, then obey ``dark``, ``bright``, ``stats``
    (one JSON line back) and ``quit`` on stdin."""
    proxy = LossyProxy(int(sys.argv[1]), seed=int(sys.argv[2]))
    print(f"port {proxy.port}", flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command in ("dark", "bright"):
            proxy.dark = command == "dark"
        elif command == "stats":
            print(json.dumps(dict(proxy.stats)), flush=True)
        elif command == "quit":
            break
    proxy.close()


if __name__ == "__main__":
    main()
