"""PARAM_VALUE decoded from real MAVLink bytes, cast to float (ArduPilot) or bytewise (PX4),
and the GCS's vehicle link choosing the encoding from AUTOPILOT_VERSION or the heartbeat."""

import asyncio
import math
import struct

import pytest
from pymavlink.generator.mavcrc import x25crc

from gcs.link.clock import MissionClock
from gcs.link.param_codec import encodes_bytewise, param_value_as_float
from gcs.link.vehicle_link import CommandFailed, VehicleLink
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec


def _wire(name: str, value_bytes: bytes, param_type: int) -> bytes:
    """A PARAM_VALUE frame (sysid 1) whose value field holds exactly ``value_bytes``."""
    msg = mav.MAVLink_param_value_message(name.encode(), 0.0, param_type, 100, 7)
    frame = bytearray(msg.pack(new_codec(1, 1)))
    body = bytearray(frame[10:-2])  # payload, maybe trimmed of trailing zeros
    body[0:4] = value_bytes
    frame = frame[:10] + body
    frame[1] = len(body)
    crc = x25crc(bytes(frame[1:]) + bytes([mav.MAVLink_param_value_message.crc_extra]))
    return bytes(frame) + struct.pack("<H", crc.crc)


def _decode(frame: bytes):
    msgs = new_codec(255, 190).parse_buffer(frame)
    assert len(msgs) == 1 and msgs[0].get_type() == "PARAM_VALUE", msgs
    return msgs[0]


@pytest.mark.parametrize(
    ("param_type", "fmt", "value"),
    [
        (mav.MAV_PARAM_TYPE_UINT8, "<B", 200),
        (mav.MAV_PARAM_TYPE_INT8, "<b", -3),
        (mav.MAV_PARAM_TYPE_UINT16, "<H", 65000),
        (mav.MAV_PARAM_TYPE_INT16, "<h", -1234),
        (mav.MAV_PARAM_TYPE_UINT32, "<I", 4_000_000_000),
        (mav.MAV_PARAM_TYPE_INT32, "<i", 5),
        (mav.MAV_PARAM_TYPE_INT32, "<i", 0x7FC00001),  # its bits are a float NaN
        (mav.MAV_PARAM_TYPE_INT32, "<i", -100_000),
        (mav.MAV_PARAM_TYPE_REAL32, "<f", 2.5),
    ],
)
def test_bytewise_values_of_every_type_come_back_exact(param_type, fmt, value):
    raw = struct.pack(fmt, value).ljust(4, b"\x00")
    msg = _decode(_wire("SYS_AUTOSTART", raw, param_type))
    assert param_value_as_float(msg, bytewise=True) == value


@pytest.mark.parametrize(
    ("param_type", "value"),
    [(mav.MAV_PARAM_TYPE_INT8, -3.0), (mav.MAV_PARAM_TYPE_INT16, 255.0),
     (mav.MAV_PARAM_TYPE_INT32, 5000.0), (mav.MAV_PARAM_TYPE_REAL32, 0.125)],
)  # fmt: skip
def test_c_cast_values_are_the_float_itself(param_type, value):
    msg = _decode(_wire("FS_GCS_TIMEOUT", struct.pack("<f", value), param_type))
    assert param_value_as_float(msg, bytewise=False) == value
    if param_type != mav.MAV_PARAM_TYPE_REAL32:  # the same bytes read bytewise are nonsense
        assert param_value_as_float(msg, bytewise=True) != value


def test_a_bytewise_64_bit_type_is_refused():
    msg = _decode(_wire("X", b"\x01\x00\x00\x00", mav.MAV_PARAM_TYPE_INT64))
    with pytest.raises(ValueError, match="cannot be sent bytewise"):
        param_value_as_float(msg, bytewise=True)


def test_the_encoding_follows_capabilities_then_the_autopilot_type():
    c_cast = mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    bytewise = mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    mavlink2 = mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not encodes_bytewise(c_cast | mavlink2, mav.MAV_AUTOPILOT_PX4)
    assert encodes_bytewise(bytewise, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert encodes_bytewise(None, mav.MAV_AUTOPILOT_PX4)
    assert encodes_bytewise(0, mav.MAV_AUTOPILOT_PX4)
    assert not encodes_bytewise(None, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert not encodes_bytewise(None, None)


class _Wire:
    """A transport stand-in that answers every PARAM_REQUEST_READ with ``reply`` bytes."""

    def __init__(self) -> None:
        self.link: VehicleLink | None = None
        self.reply: bytes | None = None
        self.decoder = new_codec(255, 190)

    def send(self, data: bytes, addr=None) -> None:
        sent = new_codec(1, 1).parse_buffer(data) or []
        if self.reply and any(m.get_type() == "PARAM_REQUEST_READ" for m in sent):
            for msg in self.decoder.parse_buffer(self.reply):
                asyncio.get_running_loop().call_soon(self.link.handle, msg)


def _heartbeat(autopilot: int):
    frame = mav.MAVLink_heartbeat_message(2, autopilot, 0, 0, 3, 3).pack(new_codec(1, 1))
    return new_codec(255, 190).parse_buffer(frame)[0]


@pytest.mark.parametrize(
    ("autopilot", "raw", "expected"),
    [(mav.MAV_AUTOPILOT_PX4, struct.pack("<i", 12), 12.0),
     (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, struct.pack("<f", 12.0), 12.0)],
)  # fmt: skip
def test_read_param_decodes_as_the_vehicle_encodes(autopilot, raw, expected):
    async def scenario() -> float:
        wire = _Wire()
        link = VehicleLink(1, wire, ("127.0.0.1", 1), new_codec(255, 190), MissionClock(),
                           (0.0, 0.0, 0.0))  # fmt: skip
        wire.link = link
        link.handle(_heartbeat(autopilot))
        wire.reply = _wire("SYSID_THISMAV", raw, mav.MAV_PARAM_TYPE_INT32)
        return await link.read_param("SYSID_THISMAV", timeout_wall_s=0.5)

    assert asyncio.run(scenario()) == expected


def test_read_param_not_answered_is_a_clear_error():
    async def scenario() -> None:
        link = VehicleLink(3, _Wire(), ("127.0.0.1", 1), new_codec(255, 190), MissionClock(),
                           (0.0, 0.0, 0.0))  # fmt: skip
        await link.read_param("NO_SUCH_PARAM", timeout_wall_s=0.05)

    with pytest.raises(CommandFailed, match="vehicle 3: parameter NO_SUCH_PARAM not answered"):
        asyncio.run(scenario())


def test_nan_bits_survive_the_wire():
    raw = struct.pack("<i", 0x7FC00001)
    assert math.isnan(struct.unpack("<f", raw)[0])
    assert _decode(_wire("X", raw, mav.MAV_PARAM_TYPE_INT32)).get_msgbuf()[10:14] == raw
