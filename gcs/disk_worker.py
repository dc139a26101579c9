"""The ground station's waits for the disk, on a thread of their own.

samples.csv is written and fsynced every PSO iteration and checkpoint.json written, fsynced
and renamed after it (gcs/outputs.py, gcs/checkpoint.py). On a disk that other programs keep
busy one fsync can take seconds; on the mission's event loop that was seconds with no GCS
heartbeat sent and no datagram read, long enough for a vehicle's FS_GCS_TIMEOUT at 5x (a
loaded CI run: both vehicles unheard for 3.8 wall s, one landed by its GCS failsafe). A
:class:`DiskWorker` runs those writes in the order they were handed over, one at a time, so a
checkpoint still never names a row that samples.csv does not hold yet; the loop only prepares
the bytes. :class:`InlineDisk` runs them at once instead (a writer used on its own).

What a killed ground station loses is what was still queued: normally the last iteration's
rows and checkpoint, as before.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Protocol

__all__ = ["Disk", "DiskWorker", "InlineDisk"]

log = logging.getLogger("plumefleet.gcs")

Job = Callable[[], None]


class Disk(Protocol):
    """Where a writer's blocking writes run (:meth:`submit`), in the order submitted."""

    def submit(self, job: Job) -> None: ...


class InlineDisk:
    """Runs each job at once, on the caller's thread."""

    def submit(self, job: Job) -> None:
        job()


class DiskWorker:
    """One daemon thread (started with the first job) that runs the jobs one after
    another; :meth:`close` waits until all submitted so far are done and ends the thread. A
    job handles its own OSError (the writers report a full disk once); anything else it
    raises is logged and the thread goes on with the next."""

    def __init__(self) -> None:
        self._jobs: queue.SimpleQueue[Job | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def submit(self, job: Job) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="plumefleet-disk", daemon=True)
            self._thread.start()
        self._jobs.put(job)

    def close(self) -> None:
        """Block until every job submitted so far has run, then end the thread (a later
        :meth:`submit` starts a new one)."""
        if self._thread is None:
            return
        self._jobs.put(None)
        self._thread.join()
        self._thread = None

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job()
            except Exception:  # a writer bug must not stop later writes
                log.exception("disk worker: a write failed")
