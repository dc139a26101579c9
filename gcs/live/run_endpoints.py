"""The zenoh sessions of one ``plumefleet run``: the fleet bus's and the lockstep clock's.

Both are opened before any vehicle starts, so that nothing else can take their ports between
a check and a listen (another run starting beside this one). The bus listens on ``--zenoh`` as
given; left at its default (protocol/bus.py DEFAULT_ENDPOINT), a port that cannot be bound
(another run beside this one, or the last run's connections in TIME_WAIT) is replaced by a
free port on the same host, so runs side by side and back to back all start; a ``--zenoh
tcp/HOST:PORT`` given is kept to (a taken port is an error). The lockstep clock rides the bus
when the bus is an endpoint the vehicles can join (``tcp/HOST:PORT`` or ``connect:...``); with
``--zenoh off`` or a config file of the user's (whose listening side the vehicles cannot
take) it has a zenoh session of its own on a free loopback port (peer mode, multicast
scouting off) that carries nothing but the clock.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

from gcs.live.zenoh_session import (
    BusError,
    PortTakenError,
    endpoint_host,
    free_port_endpoint,
    open_session,
)
from protocol.bus import CONNECT_PREFIX, DEFAULT_ENDPOINT

if TYPE_CHECKING:
    import zenoh

__all__ = ["RunEndpoints", "run_endpoints"]

FREE_PORT_TRIES = 5  # a free port found and then taken by somebody else before zenoh binds it


@dataclass
class RunEndpoints:
    """Where one run's bus and clock are, and their open sessions.

    bus : ``--zenoh`` as the ground station opened it (off, an endpoint, ``connect:...`` or a
        config file); the free port's endpoint when the default was taken.
    replaced : the default endpoint that was taken (None: not replaced).
    clock : the endpoint the vehicles reach the lockstep clock at (None: free-running).
    bus_session : the bus's open session (None: off, or handed on by :meth:`take_bus`).
    clock_session : the clock's own session (None when it rides the bus).
    """

    bus: str
    replaced: str | None = None
    clock: str | None = None
    bus_session: zenoh.Session | None = None
    clock_session: zenoh.Session | None = None

    @property
    def private_clock(self) -> bool:
        """Whether the clock has a session of its own."""
        return self.clock_session is not None

    def take_bus(self) -> zenoh.Session | None:
        """The bus's session, now the caller's to close."""
        session, self.bus_session = self.bus_session, None
        return session

    def close(self) -> None:
        """Close the sessions not handed on."""
        for session in (self.take_bus(), self.clock_session):
            if session is not None:
                session.close()
        self.clock_session = None


def _open_on_free_port(host: str) -> tuple[str, zenoh.Session]:
    """A listening session on a free port of ``host``: its endpoint and the session. The
    kernel's free port is free again once probed; another process may bind it before zenoh
    does, so a taken one is tried again (FREE_PORT_TRIES)."""
    for _ in range(FREE_PORT_TRIES - 1):
        endpoint = free_port_endpoint(host)
        with contextlib.suppress(PortTakenError):
            return endpoint, open_session(endpoint, "listen")
    endpoint = free_port_endpoint(host)  # the last try: its error is the caller's
    return endpoint, open_session(endpoint, "listen")


def run_endpoints(zenoh_arg: str | None, lockstep: bool) -> RunEndpoints:
    """The endpoints for ``--zenoh`` ``zenoh_arg`` (None: not given, the default), their
    sessions open; raises gcs.live.zenoh_session.BusError for a bad spec or config file, or
    a taken port given by the user (before any vehicle is started)."""
    spec = zenoh_arg or DEFAULT_ENDPOINT
    ends = RunEndpoints(spec)
    if spec != "off":
        try:
            ends.bus_session = open_session(spec, "listen")
        except PortTakenError:
            if zenoh_arg is not None:
                raise
            ends.bus, ends.bus_session = _open_on_free_port(endpoint_host(spec) or "127.0.0.1")
            ends.replaced = spec
    if not lockstep:
        return ends
    if endpoint_host(ends.bus) is not None or ends.bus.startswith(CONNECT_PREFIX):
        ends.clock = ends.bus
        return ends
    try:  # off, or a config file of the user's
        ends.clock, ends.clock_session = _open_on_free_port("127.0.0.1")
    except BusError:
        ends.close()
        raise
    return ends
