"""MAVLink 2 set-up shared by the vehicle and the ground station.

pymavlink speaks MAVLink 1 unless ``MAVLINK20`` is set before it is first imported; this
module sets it, so import MAVLink through here. The dialect is ``ardupilotmega`` (a superset
of ``common``), as ArduCopter speaks it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.signing import enable_signing

__all__ = [
    "LOOPBACK",
    "frame",
    "frames_of",
    "gcs_heartbeat",
    "load_signing_key",
    "mavlink",
    "new_codec",
    "parse_endpoint",
]

LOOPBACK = "127.0.0.1"


def new_codec(system_id: int, component_id: int, signing_key: bytes | None = None):
    """A MAVLink 2 encoder/decoder for one system, robust to garbage in its input.

    With ``signing_key`` (32 bytes), outgoing messages are signed and incoming unsigned,
    wrongly signed or replayed ones are rejected (protocol/signing.py; pymavlink counts
    them in ``codec.signing``).
    """
    codec = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    codec.robust_parsing = True
    if signing_key is not None:
        enable_signing(codec, signing_key)
    return codec


def frame(msg, codec) -> bytes:
    """``msg`` packed by ``codec`` as the next frame of its link: with the codec's sequence
    number, which then advances (pymavlink's ``pack`` alone never advances it; receivers
    count lost frames by it and tell a radio's duplicate by it)."""
    data = msg.pack(codec)
    codec.seq = (codec.seq + 1) % 256
    return data


def load_signing_key(path: str) -> bytes:
    """The 32-byte secret key stored in ``path``; raises ValueError with the reason."""
    try:
        with open(path, "rb") as f:
            key = f.read()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read signing key: {exc.strerror}") from None
    if len(key) != 32:
        raise ValueError(f"{path}: a signing key is exactly 32 bytes, this file has {len(key)}")
    return key


def gcs_heartbeat():
    """The HEARTBEAT a ground station sends (type GCS, no autopilot)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def parse_endpoint(url: str, kinds: tuple[str, ...]) -> tuple[str, str, int]:
    """``KIND:HOST:PORT`` (pymavlink's URL syntax) to (kind, host, port); for
    ``serial:DEVICE:BAUD`` to ("serial", device, baud).

    Raises ValueError naming the URL and what is wrong; ``kinds`` are the ones accepted."""
    kind, _, rest = url.partition(":")
    host, _, port_text = rest.rpartition(":")
    if kind not in kinds or not host or not port_text.isdigit():
        expected = " or ".join(
            "serial:DEVICE:BAUD" if k == "serial" else f"{k}:HOST:PORT" for k in kinds
        )
        raise ValueError(f"bad MAVLink URL {url!r}: expected {expected}")
    number = int(port_text)
    if kind == "serial":
        if not 50 <= number <= 12_000_000:
            raise ValueError(f"bad MAVLink URL {url!r}: baud rate out of range")
    elif not 0 < number < 65536:
        raise ValueError(f"bad MAVLink URL {url!r}: port out of range")
    return kind, host, number


def frames_of(datagram: bytes) -> list[bytes]:
    """The MAVLink 2 frames one datagram holds, split by their headers alone (length byte,
    signed flag), as our vehicle packs a batch's frames into one datagram (sitl.link). Bytes
    that are not a whole MAVLink 2 frame (garbage, a cut frame) come last, as one piece."""
    out, i = [], 0
    while i + 12 <= len(datagram) and datagram[i] == 0xFD:
        n = 12 + datagram[i + 1] + (13 if datagram[i + 2] & 1 else 0)
        if i + n > len(datagram):
            break
        out.append(datagram[i : i + n])
        i += n
    if i < len(datagram):
        out.append(datagram[i:])
    return out
