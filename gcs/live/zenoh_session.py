"""Opening a zenoh session for the fleet bus (DESIGN.md "Zenoh bus").

``--zenoh`` takes ``off``, an endpoint ``tcp/HOST:PORT`` (default ``tcp/127.0.0.1:7447``),
``connect:tcp/HOST:PORT``, or a user's zenoh config file (``.json5``/``.json``) that replaces
ours (TLS, other topologies). Our own configs have multicast scouting off (zenoh's default
would multicast to 224.0.0.224 and listen on every interface). With a plain endpoint the
ground station *listens* on it (peer mode) and a viewer *connects* to it, retrying until the
ground station is there. With ``connect:`` anyone, the ground station too, joins the bus at
that endpoint as a zenoh client (protocol/bus.py joiner_config) and listens on nothing: the
form for a zenoh router (``plumefleet router``, gcs/live/zenoh_router.py) that the ground
station and its vehicles all connect to, e.g. on two hosts. A client cannot open before
something listens there, so :func:`open_session` retries for up to JOIN_WAIT_WALL_S. A
launcher opens its sessions before its vehicles start (gcs/live/run_endpoints.py).
"""

from __future__ import annotations

import json
import re
import socket
import time
from pathlib import Path
from typing import Literal

import zenoh

from protocol.bus import CONNECT_PREFIX, LONG_LEASE, joiner_config

__all__ = ["JOIN_WAIT_WALL_S", "BusError", "PortTakenError", "bus_config", "check_endpoint",
           "endpoint_host", "free_port_endpoint", "open_config", "open_session"]  # fmt: skip

JOIN_WAIT_WALL_S = 15.0  # the most a client waits for something to listen at its endpoint
_JOIN_RETRY_WALL_S = 0.25

_ENDPOINT = re.compile(r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})")


class BusError(RuntimeError):
    """The bus cannot be configured or opened; the message says why in one line."""


class PortTakenError(BusError):
    """The port to listen on is bound already (by another process, or in TIME_WAIT)."""


def _zenoh_reason(exc: Exception) -> str:
    """zenoh's error text without its source-file trailer, on one line."""
    text = re.sub(r" at /\S+:\d+\.?", "", str(exc))
    return " ".join(text.split())


def check_endpoint(endpoint: str, option: str = "--zenoh") -> str:
    """``endpoint`` if it is ``PROTO/HOST:PORT`` (tcp, udp, tls or quic; port 1-65535);
    raises BusError naming ``option`` (``--zenoh connect:`` runs on into the endpoint)."""
    named = f"{option}{'' if option.endswith(':') else ' '}{endpoint}"
    if not _ENDPOINT.fullmatch(endpoint):
        raise BusError(f"{named}: expected tcp/HOST:PORT")
    if not 1 <= int(endpoint.rsplit(":", 1)[1]) <= 65535:
        raise BusError(f"{named}: port must be 1-65535")
    return endpoint


def _drop_fast(conf: zenoh.Config) -> zenoh.Config:
    """A stalled subscriber makes this process drop what it sends at once (50 us) instead
    of waiting the default 1 ms per message; its sessions outlive a long stall of either
    side (protocol/bus.py LONG_LEASE)."""
    conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "50")
    for key, value in LONG_LEASE.items():
        conf.insert_json5(key, value)
    return conf


def bus_config(spec: str, role: Literal["listen", "connect"]) -> zenoh.Config:
    """The zenoh config ``--zenoh SPEC`` names, for a ground station (``listen``) or a viewer
    (``connect``); ``connect:ENDPOINT`` is a client of ENDPOINT for either role. Raises
    BusError for a bad spec or file."""
    if spec.startswith(CONNECT_PREFIX):
        check_endpoint(spec.removeprefix(CONNECT_PREFIX), f"--zenoh {CONNECT_PREFIX}")
        conf = zenoh.Config()
        for key, value in joiner_config(spec).items():
            conf.insert_json5(key, value)
        return _drop_fast(conf)
    if _ENDPOINT.fullmatch(spec):
        check_endpoint(spec)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        endpoints = json.dumps([spec])
        empty = "[]"
        conf.insert_json5("listen/endpoints", endpoints if role == "listen" else empty)
        conf.insert_json5("connect/endpoints", endpoints if role == "connect" else empty)
        if role == "connect":
            conf.insert_json5("connect/exit_on_failure", "false")
            retry = {"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}
            conf.insert_json5("connect/retry", json.dumps(retry))
        return _drop_fast(conf)
    path = Path(spec)
    if path.suffix not in (".json5", ".json"):
        raise BusError(
            f"--zenoh {spec}: expected off, tcp/HOST:PORT, connect:tcp/HOST:PORT "
            "or a zenoh .json5 config"
        )
    if not path.is_file():
        raise BusError(f"--zenoh {spec}: no such config file")
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise BusError(f"{spec}: not a valid zenoh config: {_zenoh_reason(exc)}") from None


def _port_taken(spec: str) -> PortTakenError:
    return PortTakenError(
        f"zenoh cannot listen on {spec}: the port is taken (another ground "
        "station or router?); choose another PORT (or, for a ground station, --zenoh off)"
    )


def endpoint_host(spec: str) -> str | None:
    """HOST of a plain ``tcp/HOST:PORT`` endpoint (one a ground station listens on), as
    written (an IPv6 one in brackets); None for any other spec."""
    match = _ENDPOINT.fullmatch(spec)
    return match[2] if match is not None and match[1] == "tcp" else None


def free_port_endpoint(host: str) -> str:
    """``tcp/HOST:PORT`` with a port of HOST that is free now (the kernel's choice); raises
    BusError when HOST cannot be bound."""
    address = host.strip("[]")
    with socket.socket(socket.AF_INET6 if ":" in address else socket.AF_INET) as sock:
        try:
            sock.bind((address, 0))
        except OSError as exc:
            raise BusError(f"zenoh cannot listen on {host}: {exc.strerror}") from None
        return f"tcp/{host}:{sock.getsockname()[1]}"


def open_config(
    conf: zenoh.Config, spec: str, wait_wall_s: float = JOIN_WAIT_WALL_S
) -> zenoh.Session:
    """Open a session with ``conf`` (made from ``spec``, named in errors). A client that finds
    nothing listening retries every 0.25 s for up to ``wait_wall_s`` wall seconds; raises
    BusError then, or at once for any other failure (e.g. a port that is taken)."""
    end = time.monotonic() + wait_wall_s
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            reason = _zenoh_reason(exc)
        if "Address already in use" in reason:
            raise _port_taken(spec) from None
        if "Unable to connect" not in reason:
            raise BusError(f"zenoh cannot open the bus ({spec}): {reason}") from None
        if time.monotonic() >= end:
            raise BusError(
                f"zenoh: nothing answers at {spec.removeprefix(CONNECT_PREFIX)} after "
                f"{wait_wall_s:g} s (is the router, e.g. plumefleet router, running there?)"
            ) from None
        time.sleep(_JOIN_RETRY_WALL_S)


def open_session(spec: str, role: Literal["listen", "connect"]) -> zenoh.Session:
    """Open the session ``--zenoh SPEC`` names; raises BusError (e.g. port taken, or no
    router answering a client within JOIN_WAIT_WALL_S)."""
    return open_config(bus_config(spec, role), spec)
