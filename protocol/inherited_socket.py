"""A UDP socket a launcher binds and hands to its child, in the manner of systemd's socket
activation (LISTEN_FDS): the launcher that picks a vehicle's port binds it itself and passes
the open socket down, so no other program can take the port between the choice and the
child's own bind (a race that, on a busy machine with parallel tests, ends a vehicle at start
with "Address already in use"). The command line still names the port; a child started by
hand, without the variable, binds it itself.
"""

from __future__ import annotations

import os
import socket

__all__ = ["INHERITED_SOCKET_ENV", "adopt_inherited_udp", "handing_down"]

INHERITED_SOCKET_ENV = "PLUMEFLEET_MAVLINK_FD"  # the file descriptor number, in the child


def handing_down(sock: socket.socket) -> dict[str, str]:
    """The child's extra environment for ``sock`` (pass ``pass_fds=(sock.fileno(),)`` too)."""
    return {INHERITED_SOCKET_ENV: str(sock.fileno())}


def adopt_inherited_udp(host: str, port: int) -> socket.socket | None:
    """The UDP socket named by INHERITED_SOCKET_ENV (read once), if it is one bound to
    exactly ``host``:``port``; None otherwise, leaving anything else under that number
    alone (a stale variable from some ancestor)."""
    fd = os.environ.pop(INHERITED_SOCKET_ENV, None)
    if fd is None or not fd.isdigit():
        return None
    try:
        sock = socket.socket(fileno=int(fd))
    except OSError:  # not a socket
        return None
    try:
        if sock.type == socket.SOCK_DGRAM and sock.getsockname() == (host, port):
            return sock
    except OSError:
        pass
    sock.detach()  # not ours to close
    return None
