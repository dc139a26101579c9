"""Which reader a flight log needs, told by its content (a ULog's magic bytes), not its name."""

from __future__ import annotations

from pathlib import Path

from gcs.replay.log_source import LogSource, ReplayError
from gcs.replay.tlog_source import TlogSource
from gcs.replay.ulog_source import UlogSource

__all__ = ["ULOG_MAGIC", "open_log"]

ULOG_MAGIC = b"ULog\x01\x12\x35"  # a ULog file's first 7 bytes (the 8th is its version)


def open_log(path: Path, gas_name: str) -> LogSource:
    """The source that reads ``path``: a PX4 ULog (its magic bytes) or else a tlog (records
    as protocol/tlog.py reads them); ``gas_name`` is the NAMED_VALUE_FLOAT name of a tlog's
    gas readings. Raises :class:`ReplayError` saying why the file cannot be replayed."""
    try:
        with path.open("rb") as f:
            head = f.read(len(ULOG_MAGIC))
    except OSError as exc:
        raise ReplayError(f"{path}: {exc.strerror or exc}") from None
    if not head:
        raise ReplayError(f"{path}: empty file, not a flight log")
    if head == ULOG_MAGIC:
        return UlogSource(path)
    return TlogSource(path, gas_name)
