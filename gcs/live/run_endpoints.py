"""The zenoh endpoints of one ``plumefleet run``: the fleet bus's and the lockstep clock's.

The bus listens on ``--zenoh`` as given; left at its default (protocol/bus.py
DEFAULT_ENDPOINT), a port that cannot be bound (another run beside this one, or the last
run's connections in TIME_WAIT) is replaced by a free port on the same host, so runs side by
side and back to back all start; a ``--zenoh tcp/HOST:PORT`` given is kept to (a taken port is
an error). The lockstep clock rides the bus when the bus is an endpoint the vehicles can join
(``tcp/HOST:PORT`` or ``connect:...``); with ``--zenoh off`` or a config file of the user's
(whose listening side the vehicles cannot take) it has a zenoh session of its own on a free
loopback port (peer mode, multicast scouting off) that carries nothing but the clock. Every
port the ground station will listen on is held from before the vehicles start
(gcs/live/zenoh_session.py HeldPort) until just before it listens, so no other run takes it
in between and a vehicle that connects early is refused and retries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from gcs.live.zenoh_session import (
    HeldPort,
    bus_config,
    hold_free_port,
    hold_listen_port,
    open_config,
)
from protocol.bus import CONNECT_PREFIX, DEFAULT_ENDPOINT

if TYPE_CHECKING:
    import zenoh

__all__ = ["RunEndpoints", "run_endpoints"]


@dataclass
class RunEndpoints:
    """Where one run's bus and clock are.

    bus : ``--zenoh`` as the ground station opens it (off, an endpoint, ``connect:...`` or a
        config file); the free port's endpoint when the default was taken.
    replaced : the default endpoint that was taken (None: not replaced).
    clock : the endpoint the vehicles reach the lockstep clock at (None: free-running).
    private_clock : whether the clock has a session of its own (:meth:`open_clock`).
    """

    bus: str
    replaced: str | None = None
    clock: str | None = None
    private_clock: bool = False
    _held: list[HeldPort] = field(default_factory=list, repr=False)

    def release(self) -> None:
        """Let the held ports go: call just before the ground station listens on them."""
        for held in self._held:
            held.release()
        self._held.clear()

    def open_clock(self) -> zenoh.Session | None:
        """The clock's own session, listening on :attr:`clock` (None when the clock rides
        the bus); raises gcs.live.zenoh_session.BusError."""
        if not self.private_clock:
            return None
        return open_config(bus_config(self.clock, "listen"), self.clock, wait_wall_s=0.0)


def run_endpoints(zenoh_arg: str | None, lockstep: bool) -> RunEndpoints:
    """The endpoints for ``--zenoh`` ``zenoh_arg`` (None: not given, the default), their
    listening ports held; raises gcs.live.zenoh_session.BusError for a bad spec or config
    file, or a taken port given by the user (before any vehicle is started)."""
    spec = zenoh_arg or DEFAULT_ENDPOINT
    if spec != "off":
        bus_config(spec, "listen")  # only checked here: the bus opens once the vehicles run
    held = hold_listen_port(spec, fallback=zenoh_arg is None)
    ends = RunEndpoints(spec if held is None else held.endpoint)
    if held is not None:
        ends._held.append(held)
        ends.replaced = spec if held.endpoint != spec else None
    if not lockstep:
        return ends
    if held is not None or ends.bus.startswith(CONNECT_PREFIX):
        ends.clock = ends.bus
    else:  # off, a config file of the user's (or an endpoint that holds no port of ours)
        private = hold_free_port()
        ends._held.append(private)
        ends.clock, ends.private_clock = private.endpoint, True
    return ends
