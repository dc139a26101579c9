"""Faults a test puts beside a run (issue 20 item 8): a process stopped for a wall duration,
CPUs kept busy, a disk kept busy with fsyncs. Each is a context manager (or a call) that
undoes itself whatever happens: a stopped process is always continued, every helper process
is always ended, and a helper process also ends by itself when the test process is gone
(its parent changed) or after ``MAX_LIFE_WALL_S``, so that none outlives a killed test on a
machine others share.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mavclient import stop_process

__all__ = [
    "MAX_LIFE_WALL_S",
    "StopWindow",
    "cpu_burners",
    "fsync_writer",
    "process_state",
    "stop_for",
    "stopped",
]

MAX_LIFE_WALL_S = 900.0  # the most a helper process lives, whatever the test does
STOP_SEEN_WALL_S = 5.0  # the most we wait for the kernel to show a process stopped

# Each helper runs "while its parent is the test process and it is young": the parent's pid
# and the deadline come as arguments.
_WATCHED = (
    "import os, sys, time\nparent, end = int(sys.argv[1]), time.monotonic() + float(sys.argv[2])\n"
)
_BURN = _WATCHED + (
    "while os.getppid() == parent and time.monotonic() < end:\n"
    "    for _ in range(200_000):\n"
    "        pass\n"
)
# writes CHUNK bytes and fsyncs, again and again, starting the file over every LIMIT bytes
_FSYNC = _WATCHED + (
    "path, chunk, limit = sys.argv[3], os.urandom(1 << 20), 64 << 20\n"
    "fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)\n"
    "written = 0\n"
    "while os.getppid() == parent and time.monotonic() < end:\n"
    "    if written >= limit:\n"
    "        os.ftruncate(fd, 0)\n"
    "        os.lseek(fd, 0, os.SEEK_SET)\n"
    "        written = 0\n"
    "    written += os.write(fd, chunk)\n"
    "    os.fsync(fd)\n"
)


@dataclass
class StopWindow:
    """When a process was stopped and continued: Unix wall seconds (``time.time()``, the
    tlogs' time base) and monotonic ones; ``end_*`` None while it is still stopped."""

    start_unix_s: float
    start_monotonic_s: float
    end_unix_s: float | None = None
    end_monotonic_s: float | None = None

    @property
    def wall_s(self) -> float:
        """How long it was stopped (wall s; until now while it still is)."""
        end = time.monotonic() if self.end_monotonic_s is None else self.end_monotonic_s
        return end - self.start_monotonic_s


def process_state(pid: int) -> str:
    """The kernel's one-letter state of ``pid`` (R, S, D, T stopped, t traced, Z ...)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2]  # the name, in parentheses, may hold spaces


@contextlib.contextmanager
def stopped(pid: int) -> Iterator[StopWindow]:
    """``pid`` stopped (SIGSTOP, and seen stopped by the kernel) inside; continued (SIGCONT)
    on the way out, whatever happened. Only that one process: its children run on."""
    os.kill(pid, signal.SIGSTOP)
    try:
        seen_by = time.monotonic() + STOP_SEEN_WALL_S
        while process_state(pid) not in "Tt" and time.monotonic() < seen_by:
            time.sleep(0.001)
        window = StopWindow(time.time(), time.monotonic())
        yield window
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    window.end_unix_s, window.end_monotonic_s = time.time(), time.monotonic()


def stop_for(pid: int, wall_s: float) -> StopWindow:
    """Stop ``pid`` for ``wall_s`` wall seconds, then continue it; returns when it was."""
    with stopped(pid) as window:
        time.sleep(max(0.0, wall_s - window.wall_s))
    return window


@contextlib.contextmanager
def _helpers(code: str, count: int, *args: str) -> Iterator[list[subprocess.Popen]]:
    """``count`` Python processes running ``code`` (see _WATCHED); ended on the way out."""
    procs: list[subprocess.Popen] = []
    try:
        for _ in range(count):
            procs.append(subprocess.Popen(
                [sys.executable, "-c", code, str(os.getpid()), str(MAX_LIFE_WALL_S), *args],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL))  # fmt: skip
        yield procs
    finally:
        for proc in procs:
            stop_process(proc)


@contextlib.contextmanager
def cpu_burners(count: int) -> Iterator[list[subprocess.Popen]]:
    """``count`` processes each spinning one CPU flat out, at normal priority."""
    with _helpers(_BURN, count) as procs:
        yield procs


@contextlib.contextmanager
def fsync_writer(path: Path) -> Iterator[subprocess.Popen]:
    """A process writing ``path`` 1 MiB at a time with an fsync after each (started over
    every 64 MiB), as a busy disk beside the run; the file is removed afterwards."""
    try:
        with _helpers(_FSYNC, 1, str(path)) as procs:
            yield procs[0]
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
