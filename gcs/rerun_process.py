"""The ground station's Rerun logger, in a process of its own.

The mission's listener collects ``(kind, payload)`` events and puts them on a
multiprocessing queue in small batches (never blocks: the queue's buffer is unbounded and a
feeder thread writes the pipe); the child turns them into Rerun data (gcs/rerun_logger.py),
so the viewer's encoding work never delays a PSO tick. The child writes ``recording.rrd`` as
it goes, flushes it when the mission ends or the child gets SIGTERM, compacts it at the end,
and dies with its parent.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from gcs.child_process import die_with_parent
from gcs.rerun_output import RerunMode, viewer_executable

__all__ = ["RerunProcess", "compact_recording", "log_until_closed"]

log = logging.getLogger("plumefleet.rerun")


def log_until_closed(events: Any, logger: Any) -> None:
    """Feed ``logger.log_batch`` with the event lists ``events`` (a queue) yields, joining
    what waits, until a ``None`` arrives; ``logger.flush()`` at the end, however it ends."""
    try:
        while True:
            item = events.get()
            if item is None:
                return
            batch = list(item)
            while True:
                try:
                    item = events.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    logger.log_batch(batch)
                    return
                batch.extend(item)
            logger.log_batch(batch)
    finally:
        logger.flush()


def compact_recording(rrd_path: Path) -> None:
    """Merge the recording's many small chunks (``rerun rrd optimize``), replacing the file
    only when that worked: a live view wants small chunks, a file few large ones."""
    exe = viewer_executable()
    if exe is None or not rrd_path.is_file():
        return
    tmp = rrd_path.with_name(rrd_path.name + ".tmp")
    try:
        done = subprocess.run([exe, "rrd", "optimize", str(rrd_path), "-o", str(tmp)],
                              capture_output=True, timeout=120, check=False)  # fmt: skip
        ok = done.returncode == 0 and tmp.is_file() and tmp.stat().st_size > 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    if ok:
        os.replace(tmp, rrd_path)
    else:
        tmp.unlink(missing_ok=True)
        log.warning("could not compact %s; it is kept as written", rrd_path)


def _stop(*_args: object) -> None:
    raise SystemExit(0)


def _worker(events: Any, mode: RerunMode, rrd_path: Path, recording_id: str) -> None:
    die_with_parent()
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    from gcs.rerun_logger import RerunLogger
    from gcs.rerun_output import open_recording

    rec = open_recording(mode, rrd_path, recording_id)
    live = mode.kind in ("connect", "serve")  # someone watches: small, frequent chunks
    try:
        log_until_closed(events, RerunLogger(rec, flush_s=0.25 if live else 2.0))
    finally:
        rec.flush(timeout_sec=10.0)
        rec.set_sinks()  # closes the file, footer and all, before it is compacted
    compact_recording(rrd_path)


class RerunProcess:
    """A child process logging the mission to Rerun; :meth:`listener` is a Mission listener.

    Parameters
    ----------
    mode : a resolved ``--rerun`` mode (gcs.rerun_output.resolve_mode).
    rrd_path : the recording file it always writes.
    recording_id : names the recording in the viewer.
    """

    BATCH_S = 0.05  # wall seconds of vehicle states collected per queue put

    def __init__(self, mode: RerunMode, rrd_path: Path, recording_id: str) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.events = ctx.Queue()
        self.rrd_path = rrd_path
        self.process = ctx.Process(target=_worker, name="plumefleet-rerun",
                                   args=(self.events, mode, rrd_path, recording_id))  # fmt: skip
        self.process.start()
        self._batch: list[tuple[str, dict[str, Any]]] = []
        self._batch_wall = time.monotonic()
        self._gone = False

    def listener(self, kind: str, payload: dict[str, Any]) -> None:
        """Collect one mission event; hand the child what was collected every ``BATCH_S``
        wall seconds and at every event that is not a vehicle state (one put, one pickling,
        one pipe write per batch)."""
        if self._gone:
            return
        self._batch.append((kind, payload))
        now = time.monotonic()
        if kind == "vehicle" and now - self._batch_wall < self.BATCH_S:
            return
        self._batch_wall = now
        if not self.process.is_alive():
            self._gone = True
            log.warning("the Rerun logger exited (code %s); the mission goes on without it",
                        self.process.exitcode)  # fmt: skip
            return
        self.events.put(self._batch)
        self._batch = []

    def close(self, timeout_s: float = 60.0) -> None:
        """Let the child log what is queued, flush and compact the file, then reap it."""
        alive = self.process.is_alive()
        if alive:
            if self._batch:
                self.events.put(self._batch)
                self._batch = []
            self.events.put(None)
        else:
            self.events.cancel_join_thread()  # nobody reads the pipe any more
        self.events.close()
        if alive:
            self.events.join_thread()
        self.process.join(timeout_s)
        if self.process.is_alive():
            log.warning("the Rerun logger did not finish in %.0f s; stopping it", timeout_s)
            self.process.terminate()
            self.process.join(10.0)
