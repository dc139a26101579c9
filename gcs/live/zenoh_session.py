"""Opening a zenoh session for the fleet bus (DESIGN.md "Zenoh bus").

``--zenoh`` takes ``off``, an endpoint ``tcp/HOST:PORT`` (default ``tcp/127.0.0.1:7447``) or
a user's zenoh config file (``.json5``/``.json``) that replaces ours (routers, other hosts).
Our own config is peer mode with multicast scouting off (zenoh's default would multicast to
224.0.0.224 and listen on every interface); the ground station *listens* on the endpoint and
a viewer *connects* to it, retrying until the ground station is there.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Literal

import zenoh

__all__ = ["BusError", "bus_config", "open_session"]

_ENDPOINT = re.compile(r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})")


class BusError(RuntimeError):
    """The bus cannot be configured or opened; the message says why in one line."""


def _zenoh_reason(exc: Exception) -> str:
    """zenoh's error text without its source-file trailer, on one line."""
    text = re.sub(r" at /\S+:\d+\.?", "", str(exc))
    return " ".join(text.split())


def bus_config(spec: str, role: Literal["listen", "connect"]) -> zenoh.Config:
    """The zenoh config ``--zenoh SPEC`` names, for a ground station (``listen``) or a viewer
    (``connect``); raises BusError for a bad spec or file."""
    if _ENDPOINT.fullmatch(spec):
        if int(spec.rsplit(":", 1)[1]) > 65535:
            raise BusError(f"--zenoh {spec}: port must be 1-65535")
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
        # a stalled subscriber makes the publisher drop at once instead of waiting 1 ms
        conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "50")
        return conf
    path = Path(spec)
    if path.suffix not in (".json5", ".json"):
        raise BusError(f"--zenoh {spec}: expected off, tcp/HOST:PORT or a zenoh .json5 config")
    if not path.is_file():
        raise BusError(f"--zenoh {spec}: no such config file")
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise BusError(f"{spec}: not a valid zenoh config: {_zenoh_reason(exc)}") from None


def open_session(spec: str, role: Literal["listen", "connect"]) -> zenoh.Session:
    """Open the session ``--zenoh SPEC`` names; raises BusError (e.g. port taken)."""
    conf = bus_config(spec, role)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        reason = _zenoh_reason(exc)
        if "Address already in use" in reason:
            raise BusError(
                f"zenoh cannot listen on {spec}: the port is taken (another ground "
                "station?); pass --zenoh tcp/127.0.0.1:PORT or --zenoh off"
            ) from None
        raise BusError(f"zenoh cannot open the bus ({spec}): {reason}") from None
