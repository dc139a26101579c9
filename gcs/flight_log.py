"""The ground station's own flight log, ``OUT/flight.tlog`` (DESIGN.md "Outputs").

MAVProxy's tlog layout (protocol/tlog.py): every MAVLink frame the ground station received
(each decoded message, as it was on the wire) and sent, on every link, stamped with the wall
clock when it came in or went out, written as the run goes and handed to the kernel at least
every half second (a kill -9 loses at most the last second). pymavlink's mavutil and
mavlogdump read it; ``plumefleet replay`` turns it into the live run's Rerun view.

Beside the link's frames the ground station logs what only it knows, as frames of its own
(system 255, component 190) that it never sends, so that a replay can draw the search:

- at each PSO iteration, NAMED_VALUE_FLOAT ``pf_iter`` (the iteration), ``pf_spread`` (m),
  ``pf_gbest`` (the best reading) and ``pf_minsep`` (the closest pair, m; absent while
  unknown), and DEBUG_VECT ``pf_gbest`` (the global best's NED position, m);
- each line of the mission's event log as STATUSTEXT (chunked past 50 bytes, as
  protocol/statustext.py sends long texts), severity WARNING for failures and losses.

Their ``time_boot_ms`` (DEBUG_VECT: ``time_usec``) is the mission's sim time. They come from
an encoder of their own, so the sequence numbers the vehicles see have no gaps.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

from protocol.mavlink import frame, frames_of, new_codec
from protocol.mavlink import mavlink as mav
from protocol.statustext import statustext_chunks
from protocol.tlog import TlogError, TlogWriter

__all__ = ["FLIGHT_LOG_NAME", "FlightLog", "TlogError"]

FLIGHT_LOG_NAME = "flight.tlog"
GCS_SYSID, GCS_COMPONENT = 255, 190
_WARNING_WORDS = ("fail", "lost", "no conv", "refus", "abort")
log = logging.getLogger("plumefleet.gcs")


class FlightLog:
    """``OUT/flight.tlog`` being written. Transports call :meth:`received` and :meth:`sent`;
    it is one of the mission's listeners (called with the kinds in :attr:`kinds` only).

    ``append``: keep what the file holds and write on after it (a resumed mission: its log
    before the crash stays). Raises :class:`TlogError` when the file cannot be written."""

    kinds = frozenset({"iteration", "event"})

    def __init__(self, path: Path, append: bool = False) -> None:
        self.writer = TlogWriter(path, append=append)
        self.path = path
        self._own = new_codec(GCS_SYSID, GCS_COMPONENT, None)
        self._text_id = 0
        self._warned = False

    def received(self, messages: list[Any]) -> None:
        """Frames of decoded messages, as they were on the wire."""
        self.writer.write(*[bytes(m.get_msgbuf()) for m in messages])
        self._check()

    def sent(self, data: bytes) -> None:
        """What one send wrote (one or several whole MAVLink 2 frames back to back)."""
        self.writer.write(*frames_of(data))
        self._check()

    def __call__(self, kind: str, payload: dict[str, Any]) -> None:
        """A mission event: an iteration's figures or an event-log line, as frames."""
        t_ms = int(max(0.0, float(payload["t"])) * 1000.0)
        if kind == "iteration":
            frames = self._iteration_frames(t_ms, payload)
        else:
            frames = self._text_frames(str(payload["text"]))
        self.writer.write(*frames)
        self._check()

    def _iteration_frames(self, t_ms: int, state: dict[str, Any]) -> list[bytes]:
        values = {
            "pf_iter": state["iteration"],
            "pf_spread": state.get("spread_m"),
            "pf_gbest": state.get("gbest_concentration"),
            "pf_minsep": state.get("min_separation_m"),
        }
        frames = [
            frame(mav.MAVLink_named_value_float_message(t_ms, name.encode(), float(v)), self._own)
            for name, v in values.items()
            if v is not None and math.isfinite(float(v))
        ]
        gbest = state.get("gbest_position_ned")
        if gbest is not None and all(v is not None and math.isfinite(v) for v in gbest):
            x, y, z = (float(v) for v in gbest)
            vect = mav.MAVLink_debug_vect_message(b"pf_gbest", t_ms * 1000, x, y, z)
            frames.append(frame(vect, self._own))
        return frames

    def _text_frames(self, text: str) -> list[bytes]:
        lowered = text.lower()
        severity = (
            mav.MAV_SEVERITY_WARNING
            if any(w in lowered for w in _WARNING_WORDS)
            else mav.MAV_SEVERITY_INFO
        )
        self._text_id = self._text_id % 65535 + 1
        return [
            frame(mav.MAVLink_statustext_message(severity, chunk, text_id, seq), self._own)
            for chunk, text_id, seq in statustext_chunks(text, self._text_id)
        ]

    def tick(self) -> None:
        """Hand what waits to the kernel if half a second has passed (call while idle)."""
        self.writer.tick()

    def close(self) -> None:
        """Flush and close; a failure on the way is in the ground station's log."""
        self.writer.close()
        self._check()

    def _check(self) -> None:
        if self.writer.failure is not None and not self._warned:
            self._warned = True
            log.warning("%s (the flight goes on without it)", self.writer.failure)
