"""Running a sweep's cases on Dask distributed, their rows streamed into the table.

By default a LocalCluster of worker processes on this machine (one thread each: a case is
CPU-bound Python and numpy), its scheduler, its HTTP routes and its workers on 127.0.0.1;
with a
scheduler address (``tcp://HOST:8786``) the cluster a user already runs, whose workers must
have plumefleet installed. Cases are handed out as workers free up and each row is written
as its case ends, in the order they end; a progress line or bar shows the cases done, failed
and left. A case whose worker raised or died is a failed row (Dask's reason), never a crash of
the sweep.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass

from gcs.progress import Progress
from plumefleet.sweep.cases import CaseOutcome, run_case
from plumefleet.sweep.grid import SweepCase, SweepError
from plumefleet.sweep.table import SweepTable

__all__ = ["SweepCounts", "dask_client", "run_sweep"]

CONNECT_TIMEOUT_S = 15  # a scheduler that does not answer this soon is an error


@dataclass
class SweepCounts:
    """How a sweep's cases ended: ``ok``, ``failed``, ``skipped`` (done by an earlier run
    of the table, ``--resume``)."""

    ok: int = 0
    failed: int = 0
    skipped: int = 0


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator:
    """A ``distributed.Client``: of ``scheduler`` (an address), else of a LocalCluster of
    ``workers`` processes on 127.0.0.1; closed (and the local cluster stopped) on exit.
    Raises SweepError when the scheduler cannot be reached."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler {scheduler}: {' '.join(str(exc).split())}") from None
        with client:
            yield client
        return
    with tempfile.TemporaryDirectory(prefix="plumefleet-dask-") as scratch:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            # the scheduler's HTTP routes (health, metrics) on a free loopback port: 8787, its
            # default, may be another sweep's
            dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
            local_directory=scratch,
        )  # fmt: skip
        with cluster, Client(cluster) as client:
            yield client


def run_sweep(cases: list[SweepCase], client, table: SweepTable,
              progress: Progress | None = None) -> SweepCounts:  # fmt: skip
    """Run every case of ``cases`` that ``table`` has not done on ``client``'s workers, a
    row in ``table`` as each ends; the counts. ``progress`` is told after each case."""
    from distributed import as_completed

    todo = [c for c in cases if c.key not in table.done]
    counts = SweepCounts(skipped=len(cases) - len(todo))
    futures = client.map(run_case, todo, pure=False, retries=0,
                         key=[f"plumefleet-case-{i}" for i in range(len(todo))])  # fmt: skip
    by_key = {f.key: case for f, case in zip(futures, todo, strict=True)}
    if progress is not None:
        progress.update(counts.skipped, f"failed 0, left {len(todo)}")
    try:
        for future, result in as_completed(futures, with_results=True, raise_errors=False):
            case = by_key[future.key]
            if isinstance(result, CaseOutcome):
                table.add(case, result.figures, result.reason, result.wall_s)
                failed = result.figures is None
            else:  # the worker raised, or died (Dask's KilledWorker)
                table.add(case, None, f"{type(result).__name__}: {result}", 0.0)
                failed = True
            counts.failed += failed
            counts.ok += not failed
            if progress is not None:
                done = counts.ok + counts.failed
                progress.update(counts.skipped + done,
                                f"failed {counts.failed}, left {len(todo) - done}",
                                force_line=done == len(todo))  # fmt: skip
    finally:
        client.cancel(futures)
    return counts
