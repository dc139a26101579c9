"""Run a mission against a set of vehicle URLs on one event loop (``plumefleet gcs``).

SIGINT (Ctrl-C) and SIGTERM during the flight abort the mission the same way as any other
failure: summary.json is written with ``failure`` "interrupted (SIGINT)" (or SIGTERM), and
the summary is returned; the previous signal handlers are back in place afterwards.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from gcs.checkpoint import Checkpoint
from gcs.flight_log import FLIGHT_LOG_NAME, FlightLog, TlogError
from gcs.link.clock import LockstepClock, MissionClock
from gcs.link.fleet import Fleet
from gcs.link.lockstep import LockstepAuthority, LockstepSettings
from gcs.link.vehicle_link import DEFAULT_GAS_NAME
from gcs.mission import Mission
from protocol.cli_args import INTERRUPT_SIGNALS
from protocol.scenario import Scenario

__all__ = ["fly"]

log = logging.getLogger("plumefleet.gcs")


async def fly(
    scenario: Scenario,
    urls: list[str],
    out_dir: Path,
    speedup: float = 1.0,
    sensor: str = "vehicle",
    expected: int | None = None,
    seed: int = 0,
    signing_key: bytes | None = None,
    listeners: list | None = None,
    gas_name: str = DEFAULT_GAS_NAME,
    resume: Checkpoint | None = None,
    lockstep: LockstepSettings | None = None,
    opened: Callable[[Fleet], None] | None = None,
) -> dict[str, Any]:
    """Open the vehicles, fly the scenario, close everything; returns the summary.
    ``resume``: go on from this checkpoint (gcs/checkpoint.py; its clock continues).
    ``lockstep``: run the fleet's lockstep clock (gcs/link/lockstep.py) instead of reading
    sim time from free-running vehicles. ``opened``: called with the Fleet once its links
    are open (``plumefleet run``'s start watch follows which vehicles it has heard).
    Run it with gcs.link.event_loop.run: the lockstep clock counts what that loop runs.

    Raises TransportError (before anything flies) for a URL that cannot be opened."""
    if resume is not None:
        clock = resume.clock()
    else:
        clock = LockstepClock() if lockstep is not None else MissionClock(speedup)
    origin = (scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
    flight_log = _open_flight_log(out_dir, append=resume is not None)
    fleet = Fleet(clock, origin, signing_key, gas_name=gas_name, flight_log=flight_log)
    if flight_log is not None:
        listeners = [*(listeners or []), flight_log]
    mission = Mission(scenario, fleet, clock, out_dir, sensor, expected, seed,
                      listeners=listeners, resume=resume)  # fmt: skip
    authority = None
    with _interrupts_abort(mission):
        await fleet.open(urls)
        if opened is not None:
            opened(fleet)
        if lockstep is not None and isinstance(clock, LockstepClock):
            authority = LockstepAuthority(lockstep, clock, fleet, mission.expected, mission.event)
            authority.start()
        try:
            return await mission.run()
        finally:
            if authority is not None:
                authority.close()
            fleet.close()
            if flight_log is not None:
                flight_log.close()
            await asyncio.sleep(0)


def _open_flight_log(out_dir: Path, append: bool) -> FlightLog | None:
    """``OUT/flight.tlog`` (gcs/flight_log.py; ``append`` for a resumed mission), or None
    with a warning when it cannot be written: a log must not keep a fleet on the ground."""
    try:
        return FlightLog(out_dir / FLIGHT_LOG_NAME, append=append)
    except TlogError as exc:
        log.warning("%s: flying without the ground station's flight log", exc)
        return None


@contextlib.contextmanager
def _interrupts_abort(mission: Mission) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM call ``mission.abort("interrupted (SIG...)")`` on
    the running loop. (``signal.signal``, not ``loop.add_signal_handler``: the handlers
    that were there, e.g. ``plumefleet run``'s, are restored on the way out.)"""
    loop = asyncio.get_running_loop()

    def on_signal(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        loop.call_soon_threadsafe(mission.abort, f"interrupted ({name})")

    previous = {sig: signal.signal(sig, on_signal) for sig in INTERRUPT_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
