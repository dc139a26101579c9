"""The GCS transport's decoder on real MAVLink bytes: split frames, junk, unknown ids."""

import struct

from pymavlink.generator.mavcrc import x25crc

from gcs.link.transport import Transport
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec

PEER = ("127.0.0.1", 5760)


def _stream() -> bytes:
    """A few frames as an ArduCopter would send them (sysid 1)."""
    enc = new_codec(1, 1)
    msgs = [
        mav.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3),
        mav.MAVLink_statustext_message(6, b"ArduCopter V4.7.0-dev"),
        mav.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        mav.MAVLink_command_ack_message(511, 4, 0, 0, 255, 190),
        mav.MAVLink_param_value_message(b"FS_GCS_TIMEOUT", 5.0, mav.MAV_PARAM_TYPE_REAL32, 900, 3),
    ]
    return b"".join(m.pack(enc) for m in msgs)


def _transport() -> tuple[Transport, list]:
    got: list = []
    return Transport("tcp:127.0.0.1:5760", "tcp", lambda m, a, t: got.append(m), None), got


def test_a_stream_split_at_every_byte_decodes_whole():
    data = _stream()
    for cut in range(1, len(data)):
        t, got = _transport()
        t.feed(data[:cut], PEER)
        t.feed(data[cut:], PEER)
        assert [m.get_type() for m in got] == [
            "HEARTBEAT", "STATUSTEXT", "LOCAL_POSITION_NED", "COMMAND_ACK", "PARAM_VALUE"
        ], cut  # fmt: skip
        assert t.stats.malformed == 0 and t.stats.report() is None


def test_one_byte_at_a_time_decodes_whole():
    t, got = _transport()
    for b in _stream():
        t.feed(bytes([b]), PEER)
    assert len(got) == 5 and t.stats.malformed == 0


def test_console_text_before_and_between_frames_counts_as_bytes_outside_frames():
    data = _stream()
    t, got = _transport()
    t.feed(b"Init ArduCopter V4.7.0-dev\r\n\r\nFree RAM: 131072\r\n" + data[:20], PEER)
    t.feed(data[20:] + b"Ready to FLY\r\n" + data, PEER)
    assert len(got) == 10
    assert t.stats.bad == {"runs of bytes outside any frame": 2}
    report = t.stats.report()
    assert "2 runs of bytes outside any frame" in report and "boot console text" in report


def test_text_arriving_in_many_reads_is_one_run():
    t, got = _transport()
    for b in b"Init ArduCopter V4.7.0-dev\r\n":
        t.feed(bytes([b]), PEER)
    t.feed(_stream(), PEER)
    for b in b"Ready to FLY\r\n":
        t.feed(bytes([b]), PEER)
    assert len(got) == 5 and t.stats.bad == {"runs of bytes outside any frame": 2}


def test_a_frame_with_a_wrong_crc_is_bad_data_and_the_next_frame_survives():
    enc = new_codec(1, 1)
    frame = bytearray(mav.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(enc))
    frame[-1] ^= 0xFF
    t, got = _transport()
    t.feed(bytes(frame) + _stream(), PEER)
    assert len(got) == 5
    assert t.stats.bad == {f"CRC mismatch in message {mav.MAVLINK_MSG_ID_ATTITUDE}": 1}


def test_a_valid_frame_with_an_unknown_id_is_counted_apart_not_as_malformed():
    payload = b"\x01\x02\x03"
    msg_id = 0xABCDE  # no dialect has it
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, 1, 1,
                         msg_id & 0xFFFF, msg_id >> 16)  # fmt: skip
    crc = x25crc(header[1:] + payload)  # no CRC_EXTRA is known for it; any CRC passes
    frame = header + payload + struct.pack("<H", crc.crc)
    t, got = _transport()
    t.feed(frame + _stream() + frame, PEER)
    assert len(got) == 5
    assert t.stats.malformed == 0
    assert t.stats.unknown_ids == {msg_id: 2}
    assert f"ids our dialect lacks, ignored: {msg_id} (x2)" in t.stats.report()


def test_a_tcp_link_with_boot_text_counts_it_by_cause_on_a_real_socket():
    """A TCP server that talks as ArduCopter SITL's 5760 would: console text, then frames,
    written in small pieces; the GCS transport decodes every frame and names the text."""
    import asyncio

    from gcs.link.transport import open_transport

    data = b"Init ArduCopter V4.7.0-dev\n\nFree RAM: 131072\n" + _stream() + b"Ready\n" + _stream()

    async def scenario():
        async def serve(reader, writer):
            for i in range(0, len(data), 7):
                writer.write(data[i : i + 7])
                await writer.drain()
                await asyncio.sleep(0)
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        got = []
        transport = await open_transport(f"tcp:127.0.0.1:{port}", lambda m, a, t: got.append(m))
        for _ in range(100):
            if len(got) == 10:
                break
            await asyncio.sleep(0.02)
        transport.close()
        server.close()
        await server.wait_closed()
        return got, transport.stats

    got, stats = asyncio.run(scenario())
    assert len(got) == 10
    assert stats.bad == {"runs of bytes outside any frame": 2} and not stats.unknown_ids
