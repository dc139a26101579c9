"""A zenoh router for the fleet bus (``plumefleet router``): the meeting point of a ground
station and vehicles on different hosts (docs/design.md "Two hosts").

zenoh's own router, zenohd, is not on PyPI; eclipse-zenoh opens a session in router mode
that does its job here: it listens on the endpoints given and forwards between its clients,
the ground station (``--zenoh connect:ENDPOINT``), the vehicles' lockstep clocks (``sitl
--lockstep --zenoh ENDPOINT``) and viewers (``plumefleet view --zenoh ENDPOINT``); it
publishes and stores nothing. Multicast scouting is off and it connects to nobody, so it is
reached only at the addresses it was told to listen on.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from collections.abc import Sequence

import zenoh

from gcs.live.zenoh_session import check_endpoint, open_config

__all__ = ["router_config", "serve"]


def router_config(endpoints: Sequence[str]) -> zenoh.Config:
    """Router mode listening on ``endpoints`` (each ``tcp/HOST:PORT``), multicast scouting
    off, no outgoing connections; raises gcs.live.zenoh_session.BusError for a bad one."""
    for endpoint in endpoints:
        check_endpoint(endpoint, "--listen")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(endpoints)))
    conf.insert_json5("connect/endpoints", "[]")
    return conf


def serve(endpoints: Sequence[str], stop: threading.Event | None = None) -> None:
    """Route on ``endpoints`` until SIGINT or SIGTERM (or ``stop`` is set, for callers off
    the main thread); says so on stderr in one line once it listens. Raises BusError when it
    cannot listen (a port that is taken, an address this host does not have)."""
    session = open_config(router_config(endpoints), " ".join(endpoints), wait_wall_s=0.0)
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: stop.set())
    try:
        joins = " or ".join(f"connect:{e}" for e in endpoints)
        print(f"-- router: listening on {', '.join(endpoints)} (zenoh router mode, no "
              f"multicast scouting); ground stations join with --zenoh {joins}",
              file=sys.stderr, flush=True)  # fmt: skip
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
