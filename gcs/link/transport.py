"""Links to vehicles: ``udpin`` (listen; many vehicles may send to one port),
``udpout`` (send to a vehicle that listens), ``tcp`` (connect, as to ArduCopter SITL's
5760) and ``serial:DEVICE:BAUD`` (a flight controller on USB or a telemetry radio, which
may carry many vehicles), on one asyncio loop.

Every transport decodes what arrives with one MAVLink decoder per remote address (so one
peer's garbage never corrupts another's stream; gcs/link/frame_decoder.py, pymavlink's
parser behind a fast path for whole plain frames) and hands each message to ``on_message``
with the address it came from. Binds to 127.0.0.1 unless the URL names another host.
A frame split across reads decodes whole (the decoder keeps the partial frame). What the
decoders drop is counted by cause in ``Transport.stats`` and logged at close; bytes outside
any frame (ArduCopter SITL's boot console text on its TCP port) and messages with ids our
dialect lacks are told apart there, see gcs/link/decode_stats.py for what each cause means.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from gcs.link.decode_stats import DecodeStats
from gcs.link.frame_decoder import FrameDecoder
from protocol.mavlink import LOOPBACK, new_codec, parse_endpoint

if TYPE_CHECKING:
    from gcs.flight_log import FlightLog

__all__ = ["Transport", "TransportError", "open_transport"]

MAX_SERIAL_PENDING_BYTES = 65536  # written when the port takes it; past this frames are dropped
UDP_RECEIVE_BUFFER_BYTES = 4 << 20  # see _widen_receive_buffer
SERIAL_RETRY_S = 0.5  # after a failed read, the port is read again this much later
DATAGRAMS_PER_WAKE = 64  # read at most this many waiting datagrams before the loop runs on
MAX_DATAGRAM_BYTES = 65536

Address = tuple[str, int]
OnMessage = Callable[[Any, Address, "Transport"], None]


class TransportError(ValueError):
    """A vehicle URL that is malformed or cannot be opened."""


class Transport:
    """One socket or serial port and its per-peer decoders; ``send`` writes raw MAVLink
    bytes. ``baud`` is the serial URL's bit rate (None for sockets)."""

    def __init__(self, url: str, kind: str, on_message: OnMessage, signing_key: bytes | None):
        self.url = url
        self.kind = kind
        self.on_message = on_message
        self.signing_key = signing_key
        self.decoders: dict[Address, FrameDecoder] = {}
        self.default_peer: Address | None = None
        self.stats = DecodeStats()  # what the decoders dropped, by cause (gcs/link/decode_stats.py)
        self._udp: asyncio.DatagramTransport | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task | None = None
        self._serial: _SerialPort | None = None
        self.baud: int | None = None
        self.heard = False  # a message has been decoded from this link
        self.sent_to: Counter[Address | None] = Counter()  # messages sent, by address
        self.flight_log: FlightLog | None = None  # every frame in and out (gcs/flight_log.py)

    def feed(self, data: bytes, addr: Address) -> None:
        decoder = self.decoders.get(addr)
        if decoder is None:
            codec = new_codec(255, 190, self.signing_key)
            decoder = self.decoders[addr] = FrameDecoder(codec)
        try:
            messages = decoder.parse(data)
        except Exception:  # pymavlink can raise on malformed input even when robust
            self.stats.decoder_failed()
            decoder.reset()
            return
        accepted = [msg for msg in messages if self.stats.accept(msg, addr)]
        if accepted:
            self.heard = True
            if self.flight_log is not None:
                self.flight_log.received(accepted)
        for msg in accepted:
            self.on_message(msg, addr, self)

    def send(self, data: bytes, addr: Address | None = None) -> None:
        """Send to ``addr`` (the vehicle's address) or the URL's own peer."""
        target = addr or self.default_peer
        self.sent_to[target] += 1
        if self.flight_log is not None:
            self.flight_log.sent(data)
        if self._udp is not None and target is not None:
            self._udp.sendto(data, target)
        elif self._writer is not None:
            self._writer.write(data)
        elif self._serial is not None:
            self._serial.write(data)

    def close(self) -> None:
        if self._udp is not None:
            self._udp.close()
        if self._writer is not None:
            self._writer.close()
        if self._reader_task is not None:
            self._reader_task.cancel()
        if self._serial is not None:
            self._serial.close()


class _Datagrams(asyncio.DatagramProtocol):
    """Feeds each datagram to the transport, then up to DATAGRAMS_PER_WAKE - 1 more that
    already wait on ``sock`` (the endpoint's own non-blocking socket, read on the loop's
    thread between two of asyncio's reads): asyncio reads one datagram per pass of its loop,
    which under a flood (tests/test_fuzz.py) cost as much as decoding it."""

    def __init__(self, transport: Transport, sock: socket.socket) -> None:
        self.t = transport
        self.sock = sock

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.t.feed(data, addr)
        for _ in range(DATAGRAMS_PER_WAKE - 1):
            if self.t._udp is None or self.t._udp.is_closing():
                return
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP unreachable reported on the socket: asyncio's read says so
                return
            self.t.feed(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable: vehicle not up yet
        pass


async def open_transport(
    url: str, on_message: OnMessage, signing_key: bytes | None = None
) -> Transport:
    """Open the socket a vehicle URL names (see the module docstring)."""
    try:
        kind, host, port = parse_endpoint(url, ("udpin", "udpout", "tcp", "serial"))
    except ValueError as exc:
        raise TransportError(str(exc)) from None
    transport = Transport(url, kind, on_message, signing_key)
    loop = asyncio.get_running_loop()
    if kind == "serial":
        transport._serial = _SerialPort(url, host, port, transport, loop)
        transport.baud = port
        return transport
    try:
        if kind in ("udpin", "udpout"):
            if kind == "udpin":
                local = (host, port)
            else:
                near = host in (LOOPBACK, "localhost")
                local = (LOOPBACK, 0) if near else _local_toward(host, port)
                transport.default_peer = (host, port)
            sock = _bound_udp_socket(*local)
            udp, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(transport, sock), sock=sock
            )
        else:
            reader, writer = await asyncio.open_connection(host, port)
            transport._writer = writer
            transport._reader_task = loop.create_task(_read_stream(transport, reader, (host, port)))
            return transport
    except OSError as exc:
        raise TransportError(f"cannot open {url}: {exc.strerror or exc}") from None
    transport._udp = udp  # type: ignore[assignment]
    _widen_receive_buffer(udp.get_extra_info("socket"))
    return transport


def _bound_udp_socket(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to ``host``:``port``; raises OSError."""
    family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        sock.bind(address)
    except OSError:
        sock.close()
        raise
    return sock


def _widen_receive_buffer(sock: Any) -> None:
    """Ask for UDP_RECEIVE_BUFFER_BYTES of receive buffer (the kernel caps it at
    net.core.rmem_max; Linux's default is 208 KiB, about 200 small datagrams): a busy machine
    can starve the event loop for a second, and a fleet's telemetry (or an attack's
    datagrams, tests/test_fuzz.py) must wait in the kernel, not be dropped there."""
    with contextlib.suppress(OSError):  # else the default buffer stays
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)


def _local_toward(host: str, port: int) -> Address:
    """The address of this machine's interface that routes to ``host`` (port 0: any), so a
    ``udpout`` to another host listens on that one interface only (the vehicle answers
    there), not on every one. Raises OSError when ``host`` is unknown or unreachable."""
    family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    with socket.socket(family, socket.SOCK_DGRAM) as probe:
        probe.connect(address)  # no packet is sent: this only asks the routing table
        return probe.getsockname()[0], 0


async def _read_stream(transport: Transport, reader: asyncio.StreamReader, addr: Address):
    while data := await reader.read(65536):
        transport.feed(data, addr)


class _SerialPort:
    """A serial port opened non-blocking with pyserial (8N1 at ``baud``): the loop reads it
    with ``add_reader``; writes go out as the port takes them (``add_writer``), never
    blocking the loop. Raises TransportError when the port cannot be opened."""

    def __init__(self, url: str, device: str, baud: int, transport: Transport, loop) -> None:
        import serial  # pyserial

        try:
            self.port = serial.Serial(device, baud, timeout=0, write_timeout=0)
        except (serial.SerialException, ValueError) as exc:
            raise TransportError(f"cannot open {url}: {exc}") from None
        self.fd = self.port.fileno()
        os.set_blocking(self.fd, False)
        self.address: Address = (device, baud)
        self.transport = transport
        self.loop = loop
        self.pending = bytearray()
        self.drops = 0
        self.read_errors = 0
        self._writing = False
        self._retry: asyncio.TimerHandle | None = None
        loop.add_reader(self.fd, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: a USB adapter unplugged, a pseudo-terminal's other end closed
            self.read_errors += 1  # keep the port; read again a little later, not at once
            self.loop.remove_reader(self.fd)
            self._retry = self.loop.call_later(SERIAL_RETRY_S, self.loop.add_reader, self.fd,
                                               self._readable)  # fmt: skip
            return
        if data:
            self.transport.feed(data, self.address)

    def write(self, data: bytes) -> None:
        """Queue one whole frame (dropped, and counted, if the queue is full) and write."""
        if len(self.pending) + len(data) > MAX_SERIAL_PENDING_BYTES:
            self.drops += 1
            return
        self.pending += data
        self._flush()

    def _flush(self) -> None:
        while self.pending:
            try:
                n = os.write(self.fd, bytes(self.pending))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # the device went away: what is queued is lost
                self.drops += 1
                self.pending.clear()
                break
            del self.pending[:n]
        if self.pending and not self._writing:
            self.loop.add_writer(self.fd, self._flush)
            self._writing = True
        elif not self.pending and self._writing:
            self.loop.remove_writer(self.fd)
            self._writing = False

    def close(self) -> None:
        if self._retry is not None:
            self._retry.cancel()
        self.loop.remove_reader(self.fd)
        if self._writing:
            self.loop.remove_writer(self.fd)
        self.port.close()
