"""What a flight log becomes for ``plumefleet replay``: a stream of mission events.

A log source (gcs/replay/tlog_source.py, gcs/replay/ulog_source.py) reads one file and
yields :data:`Step` tuples ``(done, log_time, kind, payload)``: how far through the file it
is (in the source's ``unit``, out of its ``total``), the log's own time of the event (s from
the log's start), and one event of the kinds gcs/live/rerun_logger.py draws, with the
payloads of protocol/bus.py (and ``origin``: the mission frame's geodetic origin). What it
cannot use it counts in ``skipped`` (label: count), for the report at the end.

gcs/replay/open_log.py recognises the format by the file's content, not its name.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

__all__ = [
    "LogSource",
    "ReplayError",
    "Step",
    "vehicle_state",
]

Step = tuple[int, float, str, dict[str, Any]]


class ReplayError(ValueError):
    """A log that cannot be replayed (missing, neither tlog nor ULog, cut short): one line."""


class LogSource(Protocol):
    """One log being read: ``what`` names it, ``unit`` and ``total`` say how far
    :meth:`steps` will go, ``skipped`` counts what it left out (filled as it goes),
    ``start_wall_s`` is the log's first wall-clock stamp (Unix s) when it has one."""

    what: str
    unit: str
    total: int
    skipped: Counter[str]
    start_wall_s: float | None

    def steps(self) -> Iterator[Step]:
        """The log's events in file order."""
        ...


def vehicle_state(
    t: float,
    sysid: int,
    position: Sequence[float],
    velocity: Sequence[float],
    attitude: Sequence[float],
    armed: bool,
    mode: int,
    concentration: float | None,
) -> dict[str, Any]:
    """A ``vehicle`` event's payload (protocol/bus.py): ``t`` the vehicle's own clock (s),
    NED position (m) and velocity (m/s) in the mission frame, roll, pitch, yaw (rad), the
    autopilot's mode number, the latest gas reading; a log carries no battery percentage
    this replay reads."""
    return {
        "t": t,
        "sysid": sysid,
        "position_ned": [float(v) for v in position],
        "velocity_ned": [float(v) for v in velocity],
        "attitude_rpy": [float(v) for v in attitude],
        "armed": armed,
        "mode": mode,
        "concentration": concentration,
        "battery": None,
    }
