"""A faster MAVLink decoder for the GCS's many vehicles, with pymavlink as its reference.

pymavlink's parser walks every frame through three Python calls, copies it twice and
reorders its fields in a loop; at 48 vehicles (about 1,500 messages a second) that was the
largest share of the ground station's CPU. It also steps through bytes outside any frame one
at a time in Python, so hostile input (tests/test_fuzz.py) took most of a starved GCS's time.

:class:`FrameDecoder` reports what pymavlink's robust parser reports, item for item
(tests/test_scale.py feeds both the same streams), doing the common cases itself:

- bytes outside any frame, up to the next 0xFD/0xFE: one C-speed search, one "Bad prefix"
  item per run and read, as pymavlink;
- a frame is as long as its first three bytes say (the signature block included when
  flagged); one running past the end of a read is kept and completed by the next read;
- a whole frame with bad incompat flags, an id our dialect lacks or a bad CRC (checked with
  fastcrc, the message's CRC_EXTRA included) becomes pymavlink's bad-data or unknown item
  with pymavlink's reason, without pymavlink;
- a whole unsigned MAVLink 2 frame of a known message without array fields, on a link without
  a signing key, is decoded into the same pymavlink message object (fields, header,
  ``get_msgbuf()``).

Every other whole frame (arrays, MAVLink 1, signed frames or a signing key: signature state)
is cut out and handed alone to the pymavlink codec this wraps, which consumes exactly it.
"""

from __future__ import annotations

import re
import struct
from typing import Any

from fastcrc import crc16

from protocol.mavlink import mavlink as mav

__all__ = ["FrameDecoder"]

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_HEADER_LEN = 10
_CRC_LEN = 2
_V1, _V2 = mav.PROTOCOL_MARKER_V1, mav.PROTOCOL_MARKER_V2
_MAGIC = re.compile(b"[\xfd\xfe]")  # where pymavlink ends a run of bad bytes


def _simple(msgtype: Any) -> bool:
    """True for a message whose every field is one scalar or one string."""
    return sum(msgtype.lengths) == len(msgtype.lengths)


_SIMPLE = {msg_id: t for msg_id, t in mav.mavlink_map.items() if _simple(t)}


class FrameDecoder:
    """Decode one peer's byte stream; ``codec`` is its pymavlink codec (see
    protocol.mavlink.new_codec), which holds the signing state and decodes the frames this
    does not (its own buffer stays empty: a partial frame waits in ``pending``)."""

    def __init__(self, codec: Any) -> None:
        self.codec = codec
        self._fast = codec.signing.secret_key is None  # signed links: pymavlink decodes
        self.pending = b""  # the start of a frame that ran past the end of the last read

    def reset(self) -> None:
        """Forget a partial frame (after the decoder raised)."""
        self.pending = b""
        self.codec.buf, self.codec.buf_index = bytearray(), 0

    def parse(self, data: bytes) -> list[Any]:
        """Every message (and pymavlink's bad-data and unknown items) in ``data``, in order;
        may raise what pymavlink's ``parse_buffer`` raises (the rest of ``data`` is lost)."""
        if self.pending:
            data, self.pending = self.pending + data, b""
        out: list[Any] = []
        i, n = 0, len(data)
        while i < n:
            if data[i] != _V2 and data[i] != _V1:
                start = _MAGIC.search(data, i)
                j = start.start() if start else n
                out.append(mav.MAVLink_bad_data(bytearray(data[i:j]), "Bad prefix"))
                i = j
                continue
            end = i + _frame_length(data, i) if n - i >= 3 else n + 1
            if end > n:
                self.pending = data[i:]
                break
            msg = self._frame(data, i, end)
            if msg is None:
                out.extend(self.codec.parse_buffer(data[i:end]) or [])
            else:
                out.append(msg)
            i = end
        return out

    def _frame(self, data: bytes, i: int, end: int) -> Any | None:
        """What pymavlink would make of the whole frame ``data[i:end]`` when it is bad data,
        an unknown id or a plain simple message (see the module docstring); None: ask it."""
        v2 = data[i] == _V2
        if v2:
            incompat = data[i + 2]
            if incompat & ~mav.MAVLINK_IFLAG_SIGNED:
                return mav.MAVLink_bad_data(
                    bytearray(data[i:end]),
                    f"invalid incompat_flags 0x{incompat:x} 0x{_V2:x} {_HEADER_LEN + _CRC_LEN}",
                )  # pymavlink's words (and its length figure, the header's)
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            crc_at = end - _CRC_LEN - (mav.MAVLINK_SIGNATURE_BLOCK_LEN if incompat else 0)
        else:
            incompat, msg_id, crc_at = 0, data[i + 5], end - _CRC_LEN
        msgtype = mav.mavlink_map.get(msg_id)
        if msgtype is None:
            return mav.MAVLink_unknown(msg_id, bytearray(data[i:end]))
        crc = data[crc_at] | data[crc_at + 1] << 8
        good = crc16.mcrf4xx(data[i + 1 : crc_at] + bytes((msgtype.crc_extra,)))
        if crc != good:
            return mav.MAVLink_bad_data(
                bytearray(data[i:end]),
                f"invalid MAVLink CRC in msgID {msg_id} 0x{crc:04x} should be 0x{good:04x}",
            )
        if v2 and not incompat and self._fast and msg_id in _SIMPLE:
            return _decode_simple(data[i:end], msgtype, crc)
        return None


def _frame_length(data: bytes, i: int) -> int:
    """The length of the frame starting with the magic at ``data[i]``, as pymavlink reckons
    it from its first three bytes (``data`` holds at least three from ``i``)."""
    if data[i] == _V2:
        signature = mav.MAVLINK_SIGNATURE_BLOCK_LEN if data[i + 2] & mav.MAVLINK_IFLAG_SIGNED else 0
        return _HEADER_LEN + data[i + 1] + _CRC_LEN + signature
    return mav.HEADER_LEN_V1 + data[i + 1] + _CRC_LEN


def _decode_simple(frame: bytes, msgtype: Any, crc: int) -> Any | None:
    """The message of an unsigned MAVLink 2 ``frame`` of simple ``msgtype`` whose CRC
    (``crc``) is good; None when pymavlink should say what is wrong with it."""
    _, mlen, incompat, compat, seq, sysid, compid, low, high = _HEADER.unpack_from(frame)
    size = msgtype.unpacker.size
    payload = frame[_HEADER_LEN:-_CRC_LEN]
    if len(payload) < size:  # MAVLink 2 trims trailing zero bytes
        payload += bytes(size - len(payload))
    values = msgtype.unpacker.unpack(payload[:size])
    fields = [values[k] for k in msgtype.orders]
    for k, value in enumerate(fields):
        if isinstance(value, bytes):
            fields[k] = value.rstrip(b"\x00")
    try:
        msg = msgtype(*fields)
    except Exception:  # what pymavlink would call bad data: let it say so
        return None
    msg._msgbuf = bytearray(frame)
    msg._payload = msg._msgbuf[6:-_CRC_LEN]
    msg._crc = crc
    msg._header = mav.MAVLink_header(low | high << 16, incompat, compat, mlen, seq, sysid, compid)
    return msg
