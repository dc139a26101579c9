"""MAVLink 2 message signing as the spec has it (mavlink.io, guide "Message signing").

A signed frame carries link id (1 byte), a 48-bit time stamp (10 us units since
2015-01-01 GMT) and a 48-bit signature: the first 6 bytes of SHA-256 over the 32-byte
secret key and the frame up to the signature. :func:`enable_signing` turns it on for a
pymavlink codec, with two departures from pymavlink, both toward the spec:

- our acceptance test, :func:`check_signature`: pymavlink records a frame's stamp before
  checking its signature, so one forged frame stamped far ahead makes every later genuine
  frame of that stream look old;
- a :class:`SigningState` whose clock is the wall clock (never behind the newest stamp sent
  or accepted): pymavlink's only counts the frames sent, so a vehicle that has talked
  little for minutes stamps its frames minutes old and a newly met peer refuses them.

All codecs of one process that share a key share one table of stream stamps, as ArduPilot
keeps one for all its channels: a frame captured on one link and replayed from another
address is as old there as here.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import tempfile
import time
import types
from pathlib import Path

__all__ = ["NEW_STREAM_WINDOW", "SigningState", "check_signature", "create_signing_key",
           "enable_signing", "signing_now"]  # fmt: skip

SIGNING_EPOCH_UNIX = 1420070400  # 2015-01-01T00:00:00Z
NEW_STREAM_WINDOW = 6_000_000  # a new stream's first stamp may lag our clock by 1 min (10 us)
_STREAMS: dict[bytes, dict[tuple[int, int, int], int]] = {}  # per key: stream -> last stamp


def signing_now() -> int:
    """The signing clock now: 10 us units since 2015-01-01 GMT."""
    return int((time.time() - SIGNING_EPOCH_UNIX) * 100_000)


class SigningState:
    """What pymavlink's codec reads in ``codec.signing`` (same attribute names), with
    ``timestamp`` the larger of the wall clock and the last stamp used or accepted."""

    def __init__(self, key: bytes) -> None:
        self.secret_key = key
        self.sign_outgoing = True
        self.link_id = 0
        self.allow_unsigned_callback = lambda _codec, _msgid: False
        self.stream_timestamps = _STREAMS.setdefault(key, {})
        self._stamp = 0
        self.sig_count = self.badsig_count = self.goodsig_count = 0
        self.unsigned_count = self.reject_count = 0

    @property
    def timestamp(self) -> int:
        return max(self._stamp, signing_now())

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._stamp = value


def enable_signing(codec, key: bytes) -> None:
    """Sign every frame ``codec`` sends (link id 0) and accept only frames that pass
    :func:`check_signature`: unsigned ones are refused and counted
    (``codec.signing.reject_count``), badly signed or replayed ones too (``badsig_count``)."""
    codec.signing = SigningState(key)
    codec.check_signature = types.MethodType(check_signature, codec)


def check_signature(codec, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """Whether one signed frame is accepted (the spec's "Accepting signed packets").

    Accepted when the signature matches and the stamp is newer than the last accepted one
    of its (link id, system, component) stream, or, for a stream not seen yet, at most one
    minute behind our clock (:class:`SigningState`). Only an accepted frame moves its
    stream's stamp and our clock. So a captured frame replayed later is refused: its stream
    has moved on, or it is too old to open one.
    """
    signing = codec.signing
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    stamp = int.from_bytes(msgbuf[-12:-6], "little")
    stream = (msgbuf[-13], src_system, src_component)
    now = signing.timestamp
    last = signing.stream_timestamps.get(stream)
    oldest_refused = last if last is not None else now - NEW_STREAM_WINDOW - 1
    if stamp <= oldest_refused:
        return False
    signing.stream_timestamps[stream] = stamp
    signing.timestamp = max(now, stamp)
    return True


def create_signing_key(path: Path) -> bytes:
    """A new random 32-byte key written to ``path`` with file mode 0600 (atomically,
    replacing any file there); returns the key. Raises OSError if it cannot be written."""
    key = os.urandom(32)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")  # created 0600
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(key)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return key
