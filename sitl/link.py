"""The vehicle's MAVLink link: UDP, a TCP server, or a serial port; all non-blocking.

URLs (pymavlink's syntax, as ArduCopter SITL and MAVProxy users type them):

- ``udpin:HOST:PORT``: bind there (or adopt the socket a launcher bound there for us,
  protocol/inherited_socket.py); reply to every peer heard in the last 30 s.
- ``udpout:HOST:PORT``: bind 127.0.0.1 (or any address for a remote HOST) on a free port;
  send to HOST:PORT.
- ``tcpin:HOST:PORT``: a TCP server, as ArduCopter SITL's port 5760: accepts any number of
  clients, talks MAVLink to each, survives a client leaving and a new one connecting.
- ``serial:DEVICE:BAUD``: a serial port (pyserial), as a flight controller on USB or behind
  a SiK telemetry radio.

Every link has the same small interface (:class:`Link`): ``filenos()`` for the physics
loop's ``select``, ``readable()`` (a zero-timeout poll: is anything waiting?), ``receive()``
returning ``(bytes, peer, decoder)`` for everything waiting, ``send(frame)`` queuing one
frame for every peer, ``flush()`` writing what is queued, and ``close()``. Each peer has its
own MAVLink decoder, so a frame split across reads decodes and one peer's garbage never
corrupts another's stream.

Frames queued between two ``flush()`` calls leave together: on UDP as few datagrams as hold
them, each at most ``MAX_DATAGRAM_BYTES`` (several whole frames, never a frame split; as
ArduPilot's UDP driver flushes its buffer), on a stream in one write. The vehicle flushes at
the end of every physics batch, so a frame waits at most one batch.
Nothing here ever blocks: a stream peer whose output buffer is full loses whole frames
(counted in ``send_drops``), as a telemetry radio does.
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from protocol.inherited_socket import adopt_inherited_udp
from protocol.mavlink import LOOPBACK, new_codec, parse_endpoint

__all__ = ["Link", "LinkError", "SerialLink", "TcpServerLink", "UdpLink", "open_link"]

PEER_TIMEOUT_S = 30.0  # wall seconds without a datagram before a udpin peer is forgotten
MAX_PEERS = 16
MAX_DATAGRAMS_PER_POLL = 512
MAX_PENDING_BYTES = 16384  # per stream peer: more waiting than this and new frames are dropped
READ_CHUNK = 65536
PORT_RETRY_S = 0.5  # a serial port that failed a read is left out of select this long
MAX_DATAGRAM_BYTES = 1400  # frames per UDP datagram up to this: under a 1500-byte Ethernet
#                            MTU with IP and UDP headers (and a tunnel's), so never fragmented

Received = list[tuple[bytes, object, object]]


class LinkError(ValueError):
    """A bad link URL or a port that cannot be opened."""


class Link(Protocol):
    """What the vehicle's loop needs from a link (see the module docstring)."""

    kind: str

    def filenos(self) -> list[int]: ...

    def readable(self) -> bool: ...

    def receive(self) -> Received: ...

    def send(self, frame: bytes) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


def open_link(url: str, system_id: int, signing_key: bytes | None = None) -> Link:
    """The link a ``--mavlink`` URL names; raises :class:`LinkError` with the reason."""
    try:
        kind, where, number = parse_endpoint(url, ("udpin", "udpout", "tcpin", "serial"))
    except ValueError as exc:
        raise LinkError(str(exc)) from None
    if kind == "serial":
        return SerialLink(url, where, number, system_id, signing_key)
    if kind == "tcpin":
        return TcpServerLink(url, where, number, system_id, signing_key)
    return UdpLink(url, system_id, signing_key)


@dataclass
class _Peer:
    codec: object
    last_seen: float = field(default_factory=time.monotonic)


class UdpLink:
    """One UDP socket and the peers it talks to.

    Parameters
    ----------
    url : ``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` (see the module docstring).
    system_id : our system id (decoders are created for it).
    signing_key : MAVLink 2 signing secret, or None.
    """

    def __init__(self, url: str, system_id: int, signing_key: bytes | None = None) -> None:
        try:
            self.kind, host, port = parse_endpoint(url, ("udpin", "udpout"))
        except ValueError as exc:
            raise LinkError(str(exc)) from None
        self.system_id = system_id
        self.signing_key = signing_key
        inherited = adopt_inherited_udp(host, port) if self.kind == "udpin" else None
        self.sock = inherited or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            if self.kind == "udpin" and inherited is None:
                self.sock.bind((host, port))
            elif self.kind == "udpout":
                self.sock.bind((LOOPBACK if host == LOOPBACK else "", 0))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"cannot bind {url}: {exc.strerror}") from None
        self.peers: dict[tuple[str, int], _Peer] = {}
        if self.kind == "udpout":
            self.peers[(host, port)] = _Peer(self._new_decoder())
        self.bytes_in = 0
        self.datagrams_in = 0
        self.datagrams_out = 0  # datagrams sent (to each peer counted once)
        self.send_errors = 0
        self._queued: list[bytes] = []  # frames for the next datagram
        self._queued_bytes = 0
        self._poll = select.poll()
        self._poll.register(self.sock.fileno(), select.POLLIN)

    def _new_decoder(self):
        return new_codec(self.system_id, 1, self.signing_key)

    def filenos(self) -> list[int]:
        return [self.sock.fileno()]

    def readable(self) -> bool:
        """Whether a datagram is waiting (poll, no wait: far cheaper than a failed read)."""
        return bool(self._poll.poll(0))

    def receive(self) -> Received:
        """Every datagram waiting, as (bytes, peer address, that peer's decoder)."""
        out = []
        now = time.monotonic()
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from a vanished peer
                continue
            self.bytes_in += len(data)
            self.datagrams_in += 1
            peer = self.peers.get(addr)
            if peer is None:
                if len(self.peers) >= MAX_PEERS:
                    oldest = min(self.peers, key=lambda a: self.peers[a].last_seen)
                    del self.peers[oldest]
                peer = self.peers[addr] = _Peer(self._new_decoder())
            peer.last_seen = now
            out.append((data, addr, peer.codec))
        return out

    def send(self, frame: bytes) -> None:
        """Queue one frame for the next datagram (sent at once when it would not fit)."""
        if self._queued_bytes + len(frame) > MAX_DATAGRAM_BYTES:
            self.flush()
        self._queued.append(frame)
        self._queued_bytes += len(frame)

    def flush(self) -> None:
        """The queued frames as one datagram to every current peer."""
        if not self._queued:
            return
        data = b"".join(self._queued)
        self._queued.clear()
        self._queued_bytes = 0
        self.datagrams_out += 1
        now = time.monotonic()
        for addr in list(self.peers):
            if self.kind == "udpin" and now - self.peers[addr].last_seen > PEER_TIMEOUT_S:
                del self.peers[addr]
                continue
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self.send_errors += 1

    def close(self) -> None:
        self.sock.close()


class _StreamPeer:
    """One byte stream (a TCP client or a serial port): its decoder and its output buffer.

    ``write`` is a non-blocking ``os.write``-like call returning how many bytes it took."""

    def __init__(self, codec: object, write: Callable[[bytes], int]) -> None:
        self.codec = codec
        self._write = write
        self.pending = bytearray()
        self.drops = 0

    def queue(self, frame: bytes) -> None:
        """Queue one whole frame (dropped if the buffer is full); :meth:`flush` writes it."""
        if len(self.pending) + len(frame) > MAX_PENDING_BYTES:
            self.drops += 1
        else:
            self.pending += frame

    def flush(self) -> None:
        """Write as much of the buffer as the stream takes now; OSError if it broke."""
        while self.pending:
            try:
                n = self._write(bytes(self.pending))
            except (BlockingIOError, InterruptedError):
                return
            if n <= 0:
                return
            del self.pending[:n]


class TcpServerLink:
    """A listening TCP socket and its connected clients (``tcpin:HOST:PORT``).

    Parameters
    ----------
    url : the URL, for messages.
    host, port : where to listen (127.0.0.1 unless told otherwise).
    system_id, signing_key : as for :class:`UdpLink`.
    """

    kind = "tcpin"

    def __init__(
        self, url: str, host: str, port: int, system_id: int, signing_key: bytes | None = None
    ) -> None:
        self.system_id = system_id
        self.signing_key = signing_key
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.setblocking(False)
        try:
            self.listener.bind((host, port))
            self.listener.listen(MAX_PEERS)
        except OSError as exc:
            self.listener.close()
            raise LinkError(f"cannot listen on {url}: {exc.strerror}") from None
        self.clients: dict[socket.socket, _StreamPeer] = {}
        self.connections = 0  # clients accepted so far
        self.send_drops = 0

    def filenos(self) -> list[int]:
        return [self.listener.fileno(), *(c.fileno() for c in self.clients)]

    def readable(self) -> bool:
        """Whether a client connects, sends or leaves (select, no wait)."""
        return bool(select.select(self.filenos(), [], [], 0.0)[0])

    def _accept(self) -> None:
        while len(self.clients) < MAX_PEERS:
            try:
                sock, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            codec = new_codec(self.system_id, 1, self.signing_key)
            self.clients[sock] = _StreamPeer(codec, sock.send)
            self.connections += 1

    def _drop(self, sock: socket.socket) -> None:
        peer = self.clients.pop(sock)
        self.send_drops += peer.drops
        sock.close()

    def receive(self) -> Received:
        """New clients are accepted; what each client sent, with its own decoder."""
        self._accept()
        out: Received = []
        for sock in list(self.clients):
            peer = self.clients[sock]
            try:
                data = sock.recv(READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                self._drop(sock)
                continue
            if not data:  # the client closed its end
                self._drop(sock)
                continue
            out.append((data, sock.getpeername(), peer.codec))
        return out

    def send(self, frame: bytes) -> None:
        """Queue one frame for every connected client."""
        for peer in self.clients.values():
            peer.queue(frame)

    def flush(self) -> None:
        """Write what each client's buffer holds; a client whose socket broke is dropped."""
        for sock in list(self.clients):
            try:
                self.clients[sock].flush()
            except OSError:
                self._drop(sock)

    def close(self) -> None:
        for sock in list(self.clients):
            self._drop(sock)
        self.listener.close()


class SerialLink:
    """A serial port (``serial:DEVICE:BAUD``), opened non-blocking with pyserial, 8N1.

    Parameters
    ----------
    url : the URL, for messages.
    device : e.g. /dev/ttyUSB0, /dev/ttyACM0 or a pseudo-terminal /dev/pts/N.
    baud : bits per second.
    system_id, signing_key : as for :class:`UdpLink`.
    """

    kind = "serial"

    def __init__(
        self, url: str, device: str, baud: int, system_id: int, signing_key: bytes | None = None
    ) -> None:
        import serial  # pyserial

        try:
            self.port = serial.Serial(device, baud, timeout=0, write_timeout=0)
        except (serial.SerialException, ValueError) as exc:
            raise LinkError(f"cannot open {url}: {exc}") from None
        self.device = device
        self.baud = baud
        self._fd = self.port.fileno()
        os.set_blocking(self._fd, False)
        self.peer = _StreamPeer(new_codec(system_id, 1, signing_key), self._write)
        self.read_errors = 0
        self._retry_at = 0.0  # after a failed read: not selected on until then

    def _write(self, data: bytes) -> int:
        return os.write(self._fd, data)

    @property
    def send_drops(self) -> int:
        return self.peer.drops

    def filenos(self) -> list[int]:
        """The port, unless a read just failed (select would report it ready at once)."""
        return [self._fd] if time.monotonic() >= self._retry_at else []

    def readable(self) -> bool:
        """Whether the port has bytes (or a hang-up) waiting (select, no wait)."""
        fds = self.filenos()
        return bool(fds and select.select(fds, [], [], 0.0)[0])

    def receive(self) -> Received:
        """What the port has, with the port's one decoder (many sysids may share it)."""
        try:
            data = os.read(self._fd, READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:  # EIO: a USB adapter unplugged, a pseudo-terminal's other end closed
            self.read_errors += 1
            self._retry_at = time.monotonic() + PORT_RETRY_S
            return []
        return [(data, (self.device, self.baud), self.peer.codec)] if data else []

    def send(self, frame: bytes) -> None:
        """Queue one frame for the port; frames that do not fit the buffer are dropped."""
        self.peer.queue(frame)

    def flush(self) -> None:
        """Write what the buffer holds (what the port does not take now waits)."""
        try:
            self.peer.flush()
        except OSError:  # the device went away or its other end is closed
            self.peer.pending.clear()
            self.peer.drops += 1

    def close(self) -> None:
        self.port.close()
