"""The ground station's Rerun logger, in a process of its own.

The mission's listener only puts ``(kind, payload)`` on a multiprocessing queue (never
blocks: the queue's buffer is unbounded and a feeder thread writes the pipe); the child
turns them into Rerun data (gcs/rerun_logger.py), so the viewer's encoding work never
delays a PSO tick. The child writes ``recording.rrd`` as it goes, flushes it when the
mission ends or the child gets SIGTERM, and dies with its parent.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import signal
from pathlib import Path
from typing import Any

from gcs.child_process import die_with_parent
from gcs.rerun_output import RerunMode

__all__ = ["RerunProcess", "log_until_closed"]

log = logging.getLogger("plumefleet.rerun")

_BATCH = 2000  # events per log_batch at most


def log_until_closed(events: Any, logger: Any) -> None:
    """Feed ``logger.log_batch`` with everything ``events`` (a queue) yields, in batches of
    what is waiting, until a ``None`` arrives; ``logger.flush()`` at the end, however it
    ends."""
    try:
        while True:
            batch = [events.get()]
            if batch[0] is None:
                return
            while len(batch) < _BATCH:
                try:
                    item = events.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    logger.log_batch(batch)
                    return
                batch.append(item)
            logger.log_batch(batch)
    finally:
        logger.flush()


def _stop(*_args: object) -> None:
    raise SystemExit(0)


def _worker(events: Any, mode: RerunMode, rrd_path: Path, recording_id: str) -> None:
    die_with_parent()
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    from gcs.rerun_logger import RerunLogger
    from gcs.rerun_output import open_recording

    rec = open_recording(mode, rrd_path, recording_id)
    try:
        log_until_closed(events, RerunLogger(rec))
    finally:
        rec.flush(timeout_sec=10.0)


class RerunProcess:
    """A child process logging the mission to Rerun; :meth:`listener` is a Mission listener.

    Parameters
    ----------
    mode : a resolved ``--rerun`` mode (gcs.rerun_output.resolve_mode).
    rrd_path : the recording file it always writes.
    recording_id : names the recording in the viewer.
    """

    def __init__(self, mode: RerunMode, rrd_path: Path, recording_id: str) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.events = ctx.Queue()
        self.rrd_path = rrd_path
        self.process = ctx.Process(
            target=_worker,
            name="plumefleet-rerun",
            args=(self.events, mode, rrd_path, recording_id),
        )
        self.process.start()
        self._sent = 0
        self._gone = False

    def listener(self, kind: str, payload: dict[str, Any]) -> None:
        """Queue one mission event for the child (a Mission listener)."""
        if self._gone:
            return
        self._sent += 1
        if self._sent % 512 == 0 and not self.process.is_alive():
            self._gone = True
            log.warning(
                "the Rerun logger exited (code %s); the mission goes on without it",
                self.process.exitcode,
            )
            return
        self.events.put((kind, payload))

    def close(self, timeout_s: float = 60.0) -> None:
        """Let the child log what is queued and flush the file, then reap it."""
        alive = self.process.is_alive()
        if alive:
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
