"""A faster MAVLink 2 decoder for the GCS's many vehicles, with pymavlink as its reference.

pymavlink's parser walks every frame through three Python calls, copies it twice and
reorders its fields in a loop; at 48 vehicles (about 1,500 messages a second) that was the
largest share of the ground station's CPU. :class:`FrameDecoder` decodes the common case
itself: whole, unsigned MAVLink 2 frames of a known message without array fields, at the
start of a read, on a link with no partial frame pending. It checks the same CRC (with the
message's CRC_EXTRA) and builds the same pymavlink message object (fields, header,
``get_msgbuf()``). Everything else (MAVLink 1, signed frames or a signing key, arrays, ids
our dialect lacks, bad CRCs, junk, a frame split across reads) goes from that byte on to the
pymavlink codec it wraps, so what pymavlink reports as bad data is reported alike
(tests/test_scale.py feeds both the same streams).
"""

from __future__ import annotations

import struct
from typing import Any

from protocol.mavlink import mavlink as mav

__all__ = ["FrameDecoder"]

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_HEADER_LEN = 10
_CRC_LEN = 2


def _simple(msgtype: Any) -> bool:
    """True for a message whose every field is one scalar or one string."""
    return sum(msgtype.lengths) == len(msgtype.lengths)


_SIMPLE = {msg_id: t for msg_id, t in mav.mavlink_map.items() if _simple(t)}
_CRC = mav.x25crc


class FrameDecoder:
    """Decode one peer's byte stream; ``codec`` is its pymavlink codec (see
    protocol.mavlink.new_codec), which keeps any partial frame and signing state."""

    def __init__(self, codec: Any) -> None:
        self.codec = codec
        self._fast = codec.signing.secret_key is None  # signed links: pymavlink only

    def parse(self, data: bytes) -> list[Any]:
        """Every message (and pymavlink's bad-data items) in ``data``, in order; may raise
        what pymavlink's ``parse_buffer`` raises."""
        codec = self.codec
        if not self._fast or codec.buf_len() > 0:
            return codec.parse_buffer(data) or []
        out = []
        i, n = 0, len(data)
        while i < n:
            msg = _decode_frame(data, i, n)
            if msg is None:
                out.extend(codec.parse_buffer(data[i:] if i else data) or [])
                break
            out.append(msg)
            i += _HEADER_LEN + msg._header.mlen + _CRC_LEN
        return out


def _decode_frame(data: bytes, i: int, n: int) -> Any | None:
    """The message of the frame starting at ``data[i]``, or None if it is not a whole,
    unsigned MAVLink 2 frame of a simple known message with a good CRC."""
    if n - i < _HEADER_LEN + _CRC_LEN or data[i] != mav.PROTOCOL_MARKER_V2:
        return None
    _, mlen, incompat, compat, seq, sysid, compid, low, high = _HEADER.unpack_from(data, i)
    end = i + _HEADER_LEN + mlen + _CRC_LEN
    msg_id = low | high << 16
    msgtype = _SIMPLE.get(msg_id)
    if incompat != 0 or end > n or msgtype is None:
        return None
    frame = data[i:end]
    crc = frame[-2] | frame[-1] << 8
    if _CRC(frame[1:-2] + bytes((msgtype.crc_extra,))).crc != crc:
        return None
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
    msg._header = mav.MAVLink_header(msg_id, incompat, compat, mlen, seq, sysid, compid)
    return msg
