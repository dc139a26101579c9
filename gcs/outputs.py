"""What a mission leaves behind: samples.csv (flushed every iteration), summary.json
(written atomically), and a progress line per iteration on the terminal.

``--out`` is checked before anything starts (:func:`check_out_dir`). A write that fails in
flight (a full disk: ENOSPC, EIO) never ends the mission: :class:`SamplesWriter` reports it
once and writes nothing more; :func:`write_summary` raises :class:`OutputError` for the
caller to report.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from gcs.disk_worker import Disk, InlineDisk
from gcs.link.vehicle_link import GasSample

__all__ = [
    "OutputError",
    "ProgressDisplay",
    "SamplesWriter",
    "check_out_dir",
    "failure_summary",
    "write_summary",
]


class OutputError(Exception):
    """An output directory or file that cannot be written; the message is one line."""


def _reason(exc: OSError) -> str:
    """``disk full`` for ENOSPC, else the system's own words (e.g. "Read-only file system")."""
    return "disk full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))


def check_out_dir(path: Path) -> None:
    """Make ``path`` (and its parents) if needed, write, fsync and remove a probe file in
    it; raises :class:`OutputError` (one line naming the path and why) when that fails,
    e.g. ``path`` is a file, lies below one, or is on a read-only or full file system."""
    probe = path / f".plumefleet-probe-{os.getpid()}"
    if path.exists() and not path.is_dir():
        raise OutputError(f"--out {path}: cannot write there: not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with probe.open("wb") as f:
            f.write(b"probe\n")
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as exc:
        with contextlib.suppress(OSError):
            probe.unlink()
        raise OutputError(f"--out {path}: cannot write there: {_reason(exc)}") from None


class SamplesWriter:
    """``samples.csv``: t, sysid, n, e, d, concentration (sim s, mission NED m, Q's unit).

    Rows wait in memory until :meth:`flush` (once per PSO iteration) hands them to ``disk``
    (gcs/disk_worker.py; default: written at once), which writes and fsyncs them together,
    so a killed ground station loses at most the rows not yet written and the file holds
    only whole rows. The first failed open, write or fsync (a full disk) cuts the file back
    to its last whole flush and is given to ``on_error`` once (on the disk's thread) as
    ``samples.csv: REASON; later samples are not written`` (also kept in :attr:`error`);
    after that the writer only counts. ``append_at`` (a resumed mission, gcs/checkpoint.py):
    keep the file's first ``append_at`` bytes (the header and the rows its checkpoint knows),
    cut what follows and append after them."""

    COLUMNS = ("t", "sysid", "n", "e", "d", "concentration")

    def __init__(
        self,
        path: Path,
        on_error: Callable[[str], None] | None = None,
        append_at: int | None = None,
        disk: Disk | None = None,
    ) -> None:
        self.path = path
        self._disk = disk or InlineDisk()
        self.rows = 0
        self.error: str | None = None
        self._on_error = on_error
        self._pending = io.StringIO(newline="")
        self._writer = csv.writer(self._pending)
        self._size = 0  # bytes on the disk after the last flush that worked (disk's thread)
        self._queued = 0  # bytes the file holds once every flush handed over is written
        self._fd: int | None = None
        try:
            if append_at is None:
                self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            else:
                self._size = self._queued = append_at  # also what a failure cuts back to
                self._fd = os.open(path, os.O_WRONLY)
                os.ftruncate(self._fd, append_at)
                os.lseek(self._fd, append_at, os.SEEK_SET)
        except OSError as exc:
            self._failed(exc)
        if append_at is None:
            self._writer.writerow(self.COLUMNS)
        self.flush()

    @property
    def bytes_written(self) -> int:
        """The file's size once the flushes handed over so far are written (bytes); after a
        failure, its size after the last flush that worked."""
        return self._size if self.error is not None else self._queued

    @property
    def durable_bytes(self) -> int:
        """The file's size after the last flush written and fsynced (bytes; read it on the
        disk's thread, or after :meth:`gcs.disk_worker.DiskWorker.close`)."""
        return self._size

    def write(self, sysid: int, samples: list[GasSample]) -> None:
        """Queue one vehicle's samples for the next :meth:`flush`."""
        self.rows += len(samples)
        if self._fd is None:
            return
        for s in samples:
            n, e, d = s.position_ned
            self._writer.writerow(
                (f"{s.t:.3f}", sysid, f"{n:.4f}", f"{e:.4f}", f"{d:.4f}", f"{s.concentration:.9g}")
            )

    def flush(self) -> None:
        """Hand every queued row to the disk, to be written and fsynced together; on
        failure see the class docstring."""
        data = self._pending.getvalue().encode()
        self._pending.seek(0)
        self._pending.truncate()
        if self._fd is None or not data:
            return
        self._queued += len(data)
        self._disk.submit(lambda: self._write(data))

    def _write(self, data: bytes) -> None:
        if self._fd is None:  # an earlier write failed
            return
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view) :]
            os.fsync(self._fd)
        except OSError as exc:
            self._failed(exc)
            return
        self._size += len(data)

    def close(self) -> None:
        """Close the file once what was handed over is written."""
        self._disk.submit(self._close)

    def _close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    def _failed(self, exc: OSError) -> None:
        self.error = f"{self.path.name}: {_reason(exc)}; later samples are not written"
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._size)  # no half row at the end
            self._close()
        if self._on_error is not None:
            self._on_error(self.error)


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write ``summary.json`` so that a reader never sees half a file (a temporary file,
    fsynced, renamed over it); raises :class:`OutputError` when it cannot be written (the
    old file, if any, is left as it was)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("w", encoding="utf-8") as f:
            f.write(json.dumps(summary, indent=2, sort_keys=False) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"{path.name}: cannot write {path}: {_reason(exc)}") from None


def failure_summary(failure: str, scenario_source: str, sensor: str) -> dict[str, Any]:
    """The summary of a mission that ended before it flew (every result key empty)."""
    return {
        "converged": False,
        "iterations": 0,
        "sim_time_s": 0.0,
        "wall_time_s": 0.0,
        "scenario": scenario_source,
        "sensor": sensor,
        "failure": failure,
        "best_position_ned": None,
        "best_concentration": None,
        "error_m": None,
        "min_separation_m": None,
        "source_estimate": None,
        "vehicles": {},
    }


class ProgressDisplay:
    """One line per PSO iteration: iteration, best concentration, spread, separation."""

    def __init__(self, stream: TextIO = sys.stderr, max_iterations: int = 0) -> None:
        self.stream = stream
        self.max_iterations = max_iterations

    def iteration(self, k: int, best: float, spread_m: float, min_sep_m: float, active: int,
                  t_sim: float) -> None:  # fmt: skip
        self.stream.write(
            f"iteration {k:4d}/{self.max_iterations}  t {t_sim:7.1f} s  best {best:.6e}  "
            f"spread {spread_m:6.2f} m  min separation {min_sep_m:5.2f} m  drones {active}\n"
        )
        self.stream.flush()

    def event(self, text: str) -> None:
        self.stream.write(f"-- {text}\n")
        self.stream.flush()
