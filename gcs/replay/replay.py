"""``plumefleet replay``: a flight log drawn as the live run's Rerun view, in an .rrd file.

The log's source (gcs/replay/log_source.py) turns it into mission events, which go, event
by event at the log's time (gcs/replay/log_time.py), to the live view's own
:class:`~gcs.live.rerun_logger.RerunLogger`: the recording has the entities, layout and
timelines of a live run's, plus ``log_time``. Vehicle states wait in the logger's columns
and go out every FLUSH_EVERY_S seconds of the log's time (the map's track grows by as much)
or FLUSH_EVERY events, whichever comes first: few, large chunks.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import rerun as rr

from gcs.live.rerun_blueprint import default_blueprint
from gcs.live.rerun_logger import RerunLogger
from gcs.progress import Progress
from gcs.replay.log_source import LogSource, ReplayError
from gcs.replay.log_time import LogTimeStream
from gcs.replay.open_log import open_log

__all__ = ["FLUSH_EVERY", "FLUSH_EVERY_S", "ReplayReport", "default_output", "replay"]

FLUSH_EVERY = 5000  # events at most between two flushes of the logger's columns
FLUSH_EVERY_S = 5.0  # seconds of the log's time at most between two flushes
_TOP_SKIPPED = 6  # kinds of skipped messages the report names


@dataclass
class ReplayReport:
    """What a replay drew: ``events`` per kind, the vehicles' sysids, what the source
    skipped (label: count) and the payloads the logger refused."""

    what: str
    output: Path
    events: Counter[str] = field(default_factory=Counter)
    vehicles: set[int] = field(default_factory=set)
    skipped: Counter[str] = field(default_factory=Counter)
    rejected: int = 0

    def lines(self) -> list[str]:
        """The report, for stderr: what was drawn, then what was skipped."""
        ev = self.events
        vehicles = ", ".join(str(s) for s in sorted(self.vehicles)) or "none"
        out = [
            f"-- replay: {self.what}: vehicles {vehicles}; {ev['vehicle']} states, "
            f"{ev['samples']} readings, {ev['iteration']} PSO iterations, {ev['event']} "
            f"event lines -> {self.output}"
        ]
        if self.skipped:
            top = self.skipped.most_common(_TOP_SKIPPED)
            named = ", ".join(f"{n} {label}" for label, n in top)
            rest = self.skipped.total() - sum(n for _, n in top)
            more = len(self.skipped) - len(top)
            tail = f", and {rest} of {more} other kinds" if more else ""
            out.append(f"-- replay: skipped {self.skipped.total()} messages: {named}{tail}")
        if self.rejected:
            out.append(f"-- replay: {self.rejected} events the view could not draw (see above)")
        return out


def default_output(log: Path) -> Path:
    """Where a replay of ``log`` goes unless told: beside it, suffix ``.rrd``."""
    return log.with_suffix(".rrd")


def _open_recording(source: LogSource, output: Path, log: Path) -> rr.RecordingStream:
    """A recording stream writing ``output``, with the live view's layout sent."""
    if output.resolve() == log.resolve():
        raise ReplayError(f"{output}: the recording would replace the log; name another --to")
    rec = rr.RecordingStream("plumefleet", recording_id=f"replay {log.name}")
    try:
        rec.set_sinks(rr.FileSink(str(output)))
    except RuntimeError as exc:
        raise ReplayError(f"{output}: cannot write the recording: {exc}") from None
    if source.start_wall_s is not None:
        rec.send_recording_start_time_nanos(int(source.start_wall_s * 1e9))
    rec.send_blueprint(default_blueprint())
    return rec


def replay(log: Path, output: Path, gas_name: str, stream: TextIO = sys.stderr) -> ReplayReport:
    """Replay ``log`` (a tlog or a PX4 ULog) into the recording ``output``, with progress
    on ``stream``; ``gas_name`` names a tlog's gas readings. Raises :class:`ReplayError`
    (one line) for a log that cannot be replayed or an output that cannot be written."""
    source = open_log(log, gas_name)
    rec = _open_recording(source, output, log)
    report = ReplayReport(source.what, output)
    timed = LogTimeStream(rec)
    logger = RerunLogger(timed, flush_s=math.inf)  # flushed here (module docstring)
    progress = Progress(source.what, source.total, source.unit, stream)
    waiting, flushed_at = 0, 0.0
    try:
        for done, log_time, kind, payload in source.steps():
            timed.at(log_time)
            if kind == "vehicle":
                timed.note(payload["sysid"], [payload["t"]])
                report.vehicles.add(payload["sysid"])
            elif kind == "samples":
                timed.note(payload["sysid"], payload["t"])
            logger.log_batch([(kind, payload)])
            report.events[kind] += 1
            waiting += 1
            if waiting >= FLUSH_EVERY or abs(log_time - flushed_at) >= FLUSH_EVERY_S:
                logger.flush()
                timed.forget()
                progress.update(done)
                waiting, flushed_at = 0, log_time
        logger.flush()
        progress.update(source.total)
    finally:
        progress.close()
        rec.flush(timeout_sec=30.0)
        rec.set_sinks()  # closes the file, footer and all
    report.skipped = source.skipped
    report.rejected = logger.rejected
    return report
