"""Long STATUSTEXTs in MAVLink 2 chunks: what a vehicle sends and what a receiver joins, on
real frames encoded and decoded by pymavlink."""

from mavclient import frames_of  # noqa: F401  (sets MAVLINK20 before pymavlink loads)

from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from protocol.statustext import TEXT_BYTES, StatusTextAssembler, statustext_chunks


def _over_the_wire(text: str, text_id: int) -> list:
    """``text`` as the vehicle sends it, packed and decoded again."""
    sender, receiver = new_codec(1, 1), new_codec(255, 190)
    msgs = []
    for chunk, cid, seq in statustext_chunks(text, text_id):
        frame = mav.MAVLink_statustext_message(4, chunk, cid, seq).pack(sender)
        msgs.extend(receiver.parse_buffer(frame) or [])
    return msgs


def test_a_short_text_is_one_message_with_id_zero():
    msgs = _over_the_wire("Mode GUIDED", 7)
    assert [(m.text, m.id, m.chunk_seq) for m in msgs] == [("Mode GUIDED", 0, 0)]
    assert StatusTextAssembler().add(msgs[0].text, msgs[0].id, msgs[0].chunk_seq) == ["Mode GUIDED"]


def test_a_long_text_goes_in_chunks_and_comes_back_whole():
    text = "Param refused: SIM_RATE_HZ: 700 is not a whole multiple of 500 (" + "x" * 60 + ")"
    msgs = _over_the_wire(text, 12)
    assert len(msgs) == 3 and {m.id for m in msgs} == {12}
    assert [m.chunk_seq for m in msgs] == [0, 1, 2]
    assert all(len(m.text) == TEXT_BYTES for m in msgs[:-1]) and len(msgs[-1].text) < TEXT_BYTES
    joined = StatusTextAssembler()
    out = [t for m in msgs for t in joined.add(m.text, m.id, m.chunk_seq)]
    assert out == [text]


def test_a_text_filling_its_last_chunk_ends_with_an_empty_one():
    text = "y" * (2 * TEXT_BYTES)
    msgs = _over_the_wire(text, 3)
    assert [len(m.text) for m in msgs] == [TEXT_BYTES, TEXT_BYTES, 0]
    joined = StatusTextAssembler()
    assert [t for m in msgs for t in joined.add(m.text, m.id, m.chunk_seq)] == [text]


def test_a_text_with_a_lost_chunk_is_given_as_far_as_it_came_when_the_next_begins():
    first = _over_the_wire("a" * 120, 1)
    second = _over_the_wire("b" * 60, 2)
    joined = StatusTextAssembler()
    got = [t for m in (first[0], first[2], *second) for t in joined.add(m.text, m.id, m.chunk_seq)]
    assert got == ["a" * 50 + "..." + "a" * 20, "b" * 60]


def test_a_text_whose_last_chunk_was_lost_is_given_when_a_short_text_follows():
    first = _over_the_wire("c" * 120, 4)
    short = _over_the_wire("Mode LAND", 0)
    joined = StatusTextAssembler()
    got = [t for m in (*first[:2], *short) for t in joined.add(m.text, m.id, m.chunk_seq)]
    assert got == ["c" * 100 + "...", "Mode LAND"]
