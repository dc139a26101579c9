"""The ``log_time`` timeline of a replay: the log's own clock on every entity.

The live view's entities are on ``sim_time`` (and ``pso_iteration``); a replay adds
``log_time``, seconds from the log's start (a tlog's wall-clock stamps, a ULog's
timestamps), so that a log whose vehicle clocks restart (a reboot) or disagree still plays
in order. Rerun's own ``log_time`` (when the SDK logged a row) is switched off: the name is
the log's here.

What gcs/live/rerun_logger.py logs row by row is at the stream's current time, to which
:meth:`LogTimeStream.at` adds ``log_time``; the vehicle states and readings it sends as
columns carry only its own time columns, so :class:`LogTimeStream` adds a ``log_time``
column to them, looked up by vehicle and sim time in what :meth:`LogTimeStream.note` was
told when each state went in.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

__all__ = ["LOG_TIME", "LogTimeStream"]

LOG_TIME = "log_time"


class LogTimeStream:
    """A recording stream for RerunLogger that puts everything on ``log_time`` too; every
    other attribute is the wrapped stream's."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self._rec = rec
        self._now = 0.0
        self._times: dict[tuple[int, int], float] = {}  # (sysid, sim time us) -> log time
        rec.set_log_time_enabled(False)

    def __getattr__(self, name: str) -> Any:
        """Everything else is the wrapped stream's."""
        return getattr(self._rec, name)

    def at(self, log_time: float) -> None:
        """The log time of what is logged next."""
        self._now = log_time
        self._rec.set_time(LOG_TIME, duration=log_time)

    def note(self, sysid: int, sim_times: list[float]) -> None:
        """Rows of vehicle ``sysid`` at these sim times (s) are at the current log time."""
        for t in sim_times:
            self._times[(sysid, round(t * 1e6))] = self._now

    def forget(self) -> None:
        """Drop what :meth:`note` kept (call once the rows noted have been sent)."""
        self._times.clear()

    def send_columns(self, entity_path: str, indexes: list[Any], columns: Any, **kw: Any) -> None:
        """``send_columns`` with a ``log_time`` column beside ``sim_time`` for an entity of
        one vehicle (its path ends in its sysid)."""
        sysid = entity_path.rsplit("/", 1)[-1]
        sim = next((i for i in indexes if i.timeline_name() == "sim_time"), None)
        if sim is not None and sysid.isdigit():
            ns = sim.as_arrow_array().cast(pa.int64()).to_numpy()
            key = int(sysid)
            log_t = [self._times.get((key, round(v / 1000)), self._now) for v in ns.tolist()]
            indexes = [*indexes, rr.TimeColumn(LOG_TIME, duration=np.array(log_t))]
        self._rec.send_columns(entity_path, indexes=indexes, columns=columns, **kw)
