"""The GCS's decoder (gcs/link/frame_decoder.py) on tests/test_fuzz.py's hostile stream gives
pymavlink's items exactly: every message, every bad-data piece with pymavlink's reason and
bytes, every unknown id, in order, as datagrams and as a stream cut at random places (frames
split across reads), on a plain link and on a signed one."""

from __future__ import annotations

import random

import pytest
from test_fuzz import hostile_datagrams

from gcs.link.frame_decoder import FrameDecoder
from protocol.mavlink import new_codec

KEY = bytes(range(32))


def _item(msg) -> tuple:
    kind = msg.get_type()
    if kind == "BAD_DATA":
        return kind, str(msg.reason), bytes(msg.data)
    fields = "" if kind.startswith("UNKNOWN_") else repr(msg.to_dict())  # repr: NaN == NaN
    return kind, bytes(msg.get_msgbuf()), fields


def _decode(parse, reset, reads: list[bytes]) -> list[tuple]:
    out: list[tuple] = []
    for data in reads:
        try:
            out.extend(_item(m) for m in parse(data))
        except Exception as exc:  # as the transport: one failure, the buffer reset
            out.append(("raised", type(exc).__name__))
            reset()
    return out


def _reset(codec) -> None:
    codec.buf, codec.buf_index = bytearray(), 0


@pytest.mark.parametrize("key", [None, KEY], ids=["plain", "signed"])
@pytest.mark.parametrize("cut", [False, True], ids=["datagrams", "stream"])
def test_the_decoder_reports_what_pymavlink_reports_on_hostile_input(key, cut):
    reads = hostile_datagrams(4000, seed=3, sysid=77)
    if cut:
        stream, rng, reads, i = b"".join(reads), random.Random(5), [], 0
        while i < len(stream):
            n = rng.randint(1, 300)
            reads.append(stream[i : i + n])
            i += n
    ours = FrameDecoder(new_codec(255, 190, key))
    reference = new_codec(255, 190, key)
    got = _decode(ours.parse, ours.reset, reads)
    want = _decode(lambda d: reference.parse_buffer(d) or [], lambda: _reset(reference), reads)
    assert got == want
    kinds = {item[0] for item in want}
    unknown = {k for k in kinds if k.startswith("UNKNOWN_")}
    assert "BAD_DATA" in kinds and unknown  # the stream has all sorts
    if key is None:
        assert "COMMAND_LONG" in kinds and len(kinds) > 100, kinds
    else:  # nothing unsigned gets through a signed link (ids it lacks are only counted)
        assert kinds - unknown <= {"BAD_DATA", "raised"}, kinds
