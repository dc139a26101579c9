"""MAVProxy's telemetry log (tlog): its record layout, a writer and a reader of its records.

A tlog is records back to back, each an 8-byte big-endian unsigned count of microseconds
since the Unix epoch (the wall clock, ``time.time()``, when the frame went out or came in)
followed by one whole raw MAVLink frame, exactly as it was on the wire (a signature
included). MAVProxy writes it so (mavproxy.py: ``struct.pack('>Q', usec) +
m.get_msgbuf()``) and pymavlink's ``mavutil.mavlink_connection("x.tlog")`` reads it
(mavutil.mavlogfile ``pre_message`` reads the ``>Q`` stamp, then parses one frame).

The vehicles' truth logs (DESIGN.md "Truth log", sitl/truth_log.py) add their true state as
frames from component :data:`TRUTH_COMPONENT_ID`, written to the log only and never sent, so
that a reader tells them from what was on the link by the component id alone.

Nothing here imports numpy: the vehicle imports this module and must start fast.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "STAMP",
    "TRUTH_COMPONENT_ID",
    "TRUTH_RATE_HZ",
    "TlogError",
    "TlogWriter",
    "frame_length",
    "read_records",
]

TRUTH_COMPONENT_ID = 200  # the component id of the truth frames (SIM_STATE, ...)
TRUTH_RATE_HZ = 25.0  # truth records per sim second
STAMP = struct.Struct(">Q")  # microseconds since the Unix epoch, big-endian, before each frame
FLUSH_EVERY_WALL_S = 0.5  # a writer hands its records to the kernel this often (wall s)
_V2, _V1 = 0xFD, 0xFE  # MAVLink 2 and MAVLink 1 start markers
_V2_HEADER, _V1_HEADER, _CRC, _SIGNATURE = 10, 6, 2, 13
_SIGNED = 0x01  # MAVLink 2 incompat_flags bit: a 13-byte signature follows the CRC


class TlogError(ValueError):
    """A file that is not a tlog, or one that cannot be opened (one line). Raised by
    :func:`read_records` at damage, it carries the records before it (``starts``,
    ``lengths``) and the damage's byte ``offset``."""

    def __init__(self, message: str, starts: list[int] | None = None,
                 lengths: list[int] | None = None, offset: int | None = None) -> None:  # fmt: skip
        super().__init__(message)
        self.starts = starts or []
        self.lengths = lengths or []
        self.offset = offset


def frame_length(data: bytes | memoryview, start: int) -> int:
    """The length in bytes of the MAVLink frame starting at ``data[start]``, from its header
    alone (marker, payload length, signed flag); 0 when no frame starts there."""
    marker = data[start]
    if marker == _V2:
        n = _V2_HEADER + data[start + 1] + _CRC
        return n + _SIGNATURE if data[start + 2] & _SIGNED else n
    if marker == _V1:
        return _V1_HEADER + data[start + 1] + _CRC
    return 0


def read_records(data: bytes) -> tuple[list[int], list[int]]:
    """The starts and lengths of every frame in the tlog ``data``, in file order.

    A record cut short at the end (a writer killed mid-write) is left out. Raises
    :class:`TlogError` where a record holds no MAVLink frame (not a tlog, or a damaged one),
    naming the byte offset and carrying the records before it."""
    starts: list[int] = []
    lengths: list[int] = []
    size = len(data)
    at = 0
    header_room = STAMP.size + 3  # stamp, marker, length, flags
    while at + header_room <= size:
        start = at + STAMP.size
        n = frame_length(data, start)
        if n == 0:
            raise TlogError(f"no MAVLink frame at byte {start} (not a tlog, or a damaged one)",
                            starts, lengths, start)  # fmt: skip
        if start + n > size:
            break
        starts.append(start)
        lengths.append(n)
        at = start + n
    return starts, lengths


class TlogWriter:
    """A tlog being written: each :meth:`write` appends stamped frames to a buffered file,
    handed to the kernel once FLUSH_EVERY_WALL_S has passed since the last time, by the next
    :meth:`write` or, while nothing is written, :meth:`tick` (call it at least every half
    second), and at :meth:`close`: a process killed with SIGKILL loses at most the last
    second.

    Parameters
    ----------
    path : the file (its directory is made; an existing file is replaced, as MAVProxy does
        without ``--append-log``). Raises :class:`TlogError` when neither can be done.
    append : write on after what the file holds (MAVProxy's ``--append-log``).

    A write that fails later (a full disk) ends the log there: :attr:`failure` says why,
    later writes are dropped, and the caller carries on (a log must not stop a flight).
    """

    def __init__(self, path: Path, append: bool = False) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = path.open("ab" if append else "wb")
        except OSError as exc:
            raise TlogError(f"{path}: cannot write the log: {exc.strerror or exc}") from None
        self.path = path
        self.records = 0
        self.failure: str | None = None
        self._flush_at = time.time() + FLUSH_EVERY_WALL_S

    def write(self, *frames: bytes, wall_s: float | None = None) -> None:
        """Append ``frames`` (each one whole raw MAVLink frame), each stamped ``wall_s`` (Unix
        seconds; None: now)."""
        if self.failure is not None:
            return
        now = time.time() if wall_s is None else wall_s
        stamp = STAMP.pack(int(now * 1e6))
        try:
            self._file.write(stamp + stamp.join(frames))
        except OSError as exc:
            self._fail(exc)
            return
        self.records += len(frames)
        if now >= self._flush_at:
            self.flush(now)

    def tick(self) -> None:
        """Flush if FLUSH_EVERY_WALL_S has passed since the last flush (call it while idle)."""
        now = time.time()
        if now >= self._flush_at:
            self.flush(now)

    def flush(self, now: float | None = None) -> None:
        """Hand everything written so far to the kernel."""
        self._flush_at = (time.time() if now is None else now) + FLUSH_EVERY_WALL_S
        if self.failure is None:
            try:
                self._file.flush()
            except OSError as exc:
                self._fail(exc)

    def close(self) -> None:
        """Flush and close (again: nothing)."""
        if self._file.closed:
            return
        try:
            self._file.close()
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.failure = f"{self.path}: log ended: {exc.strerror or exc}"
