"""What a link's MAVLink decoder could not use, counted by cause, and what each cause means.

pymavlink's parser (``MAVLink.parse_char``, robust mode) hands back three kinds of thing
besides good messages:

- ``BAD_DATA`` with reason "Bad prefix": bytes outside any frame, up to the next 0xFD/0xFE.
  One run of such bytes between two frames is one count, however long and in however
  many reads it came (pymavlink reports it once per read). Seen when a link starts mid-frame (a
  serial port opened while the autopilot talks) and when something that is not MAVLink
  shares the port. ArduCopter SITL's TCP port 5760 is its SERIAL0, which is also
  ``hal.console`` (AP_HAL_SITL/HAL_SITL_Class.cpp hands the serial0 driver in as the
  console), so ``hal.console->printf`` text goes out on the MAVLink port: what it prints
  while booting (after the first client connects; it waits for one) arrives between the
  first frames, each run of text between two frames counting once. That is our best
  explanation for the "5-6 malformed frames" per TCP link seen against stock ArduCopter
  SITL (not reproduced here: no ArduCopter binary). A frame split over two reads is *not*
  one of these: the decoder keeps the partial frame until the rest arrives
  (tests/test_decode_stats.py splits a stream at every byte).
- ``BAD_DATA`` with another reason: a frame that started well but failed its CRC (noise, a
  0xFD inside junk taken for a start, or a message whose definition the autopilot's
  dialect changed, so its CRC_EXTRA differs from ours), a bad length, bad incompat flags, or
  a bad signature. After a false start the parser skips the frame's claimed length, so one
  junk run can also swallow the next real frame.
- ``UNKNOWN_<id>``: a well-formed frame whose message id our dialect lacks (newer
  ArduPilot messages). Nothing is wrong with the link; such frames are counted apart and
  never called malformed.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Hashable
from typing import Any

__all__ = ["DecodeStats"]

_JUNK = "runs of bytes outside any frame"
_MEANING = {
    _JUNK: "non-MAVLink bytes: boot console text, or a link joined mid-frame",
    "CRC mismatch": "noise, a false frame start, or a message definition that differs "
    "between the autopilot's dialect and ours",
    "bad length": "a truncated or false frame start",
    "bad incompat flags": "a false frame start or an unsupported MAVLink 2 feature",
    "bad signature": "unsigned or wrongly signed frames on a signed link",
    "decoder exception": "the decoder failed on its input; its buffer was reset",
}


def _cause(reason: str) -> str:
    """One of :data:`_MEANING`'s keys (CRC mismatches keep their message id)."""
    if reason == "Bad prefix":
        return _JUNK
    crc = re.match(r"invalid MAVLink CRC in msgID (\d+)", reason)
    if crc:
        return f"CRC mismatch in message {crc.group(1)}"
    if "length" in reason:
        return "bad length"
    if "incompat_flags" in reason:
        return "bad incompat flags"
    if "signature" in reason.lower():
        return "bad signature"
    return reason.split(":")[0][:60]


def _meaning(cause: str) -> str:
    return next((text for key, text in _MEANING.items() if cause.startswith(key)),
                "see gcs/link/decode_stats.py")  # fmt: skip


class DecodeStats:
    """Counts of what one transport's decoders dropped (by cause) and of unknown ids."""

    def __init__(self) -> None:
        self.bad: Counter[str] = Counter()
        self.unknown_ids: Counter[int] = Counter()
        self._in_junk: set[Hashable] = set()  # peers whose last item was a bad prefix

    def accept(self, msg: Any, peer: Hashable = None) -> bool:
        """True for a message from ``peer`` to pass on; counts and returns False for bad
        data and for messages with an id our dialect lacks. Junk that pymavlink reports in
        pieces (one per read it arrived in) counts once per run between two frames."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            cause = _cause(str(msg.reason))
            junk = cause == _JUNK
            if not (junk and peer in self._in_junk):
                self.bad[cause] += 1
            if junk:
                self._in_junk.add(peer)
            return False
        self._in_junk.discard(peer)
        if kind.startswith("UNKNOWN_"):
            self.unknown_ids[int(kind[len("UNKNOWN_") :])] += 1
            return False
        return True

    def decoder_failed(self) -> None:
        self.bad["decoder exception"] += 1

    @property
    def malformed(self) -> int:
        """Pieces of bad data dropped (unknown ids not included)."""
        return sum(self.bad.values())

    def to_json(self) -> dict[str, Any]:
        """The counts for summary.json: ``malformed`` (pieces of bad data), ``bad_data`` (by
        cause) and ``unknown_ids`` (message id: count)."""
        return {
            "malformed": self.malformed,
            "bad_data": dict(self.bad.most_common()),
            "unknown_ids": {str(i): n for i, n in sorted(self.unknown_ids.items())},
        }

    def report(self) -> str | None:
        """One line for the log at close, or None when everything decoded."""
        parts = []
        if self.bad:
            causes = "; ".join(
                f"{n} {cause} ({_meaning(cause)})" for cause, n in self.bad.most_common()
            )
            parts.append(f"{self.malformed} pieces of bad MAVLink data dropped: {causes}")
        if self.unknown_ids:
            ids = ", ".join(f"{i} (x{n})" for i, n in sorted(self.unknown_ids.items()))
            parts.append(f"well-formed messages with ids our dialect lacks, ignored: {ids}")
        return ". ".join(parts) or None
