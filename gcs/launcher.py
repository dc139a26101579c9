"""``plumefleet run``: N sitl processes on free ports, the GCS, the mission, clean-up.

Start-up (issue 10 item 7): :func:`started_vehicles` starts every vehicle at once (no
waiting for one before the next) before the ground station's own slow start (its mission
modules, the Rerun and zenoh outputs), which then runs beside the vehicles' own; so this
module imports only what starting them needs. Every process it starts is stopped when the
mission ends, fails, or the user presses Ctrl-C; the children also get SIGTERM from the
kernel if the launcher itself dies (PR_SET_PDEATHSIG, asked for by each child itself:
protocol/parent_death.py), so no orphan keeps flying.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from protocol.cli_args import INTERRUPT_SIGNALS
from protocol.inherited_socket import handing_down
from protocol.parent_death import child_env
from protocol.scenario import Scenario

if TYPE_CHECKING:
    from gcs.link.fleet import Fleet
    from gcs.link.lockstep import LockstepSettings

__all__ = [
    "LaunchError",
    "SitlFleet",
    "free_tcp_port",
    "free_udp_ports",
    "run_mission",
    "started_vehicles",
]


T = TypeVar("T")
# a vehicle that exits this soon after start, before the ground station has heard every
# vehicle, is a launch error
START_WATCH_WALL_S = 5.0
WATCH_PERIOD_WALL_S = 0.1


class LaunchError(RuntimeError):
    """A vehicle process could not be started."""


def bound_udp_sockets(count: int) -> list[socket.socket]:
    """``count`` UDP sockets bound to free ports on 127.0.0.1 (the caller closes them)."""
    socks = []
    try:
        for _ in range(count):
            socks.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            socks[-1].bind(("127.0.0.1", 0))
    except OSError:
        for s in socks:
            s.close()
        raise
    return socks


def free_udp_ports(count: int) -> list[int]:
    """Ports the kernel says are free on 127.0.0.1 (held open together so they differ)."""
    socks = bound_udp_sockets(count)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def free_tcp_port() -> int:
    """A TCP port the kernel says is free on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlFleet:
    """The sitl child processes of one run."""

    def __init__(
        self,
        scenario_arg: str,
        out_dir: Path,
        speedup: float,
        seed: int,
        lockstep_args: tuple[str, ...] = (),
        signing_key_file: Path | None = None,
    ) -> None:
        self.scenario_arg = scenario_arg
        self.signing_key_file = signing_key_file  # each vehicle's --signing-key, or None
        self.out_dir = out_dir
        self.speedup = speedup
        self.seed = seed
        self.lockstep_args = lockstep_args  # sitl's --lockstep options, or none: free-running
        self.procs: list[subprocess.Popen] = []
        self.ports: list[int] = []
        self.links: Fleet | None = None  # the ground station's, once open (see opened)
        self.interrupted: str | None = None  # a signal noted while starting (started_vehicles)
        self.started_wall: float | None = None  # monotonic wall time of :meth:`start`

    def note_interrupt(self, signum: int, _frame: object = None) -> None:
        """Signal handler while the vehicles start: note SIGINT or SIGTERM, acted on at the
        next :meth:`check_interrupt`."""
        self.interrupted = signal.Signals(signum).name

    def check_interrupt(self) -> None:
        """KeyboardInterrupt if a signal was noted. Raised here, at a point of our choosing,
        not from the handler: a KeyboardInterrupt raised inside the imports that run while
        the vehicles boot can land in an ``exec`` of a string (dataclasses build their
        methods so), and CPython 3.11 then remembers it as unhandled and ends the process by
        SIGINT (exit -2) after everything else went right."""
        if self.interrupted is not None:
            raise KeyboardInterrupt(self.interrupted)

    def start(self, starts: list[tuple[float, float, float]]) -> list[str]:
        """Start one vehicle below each start position; returns the GCS's URLs. Nothing
        waits for a vehicle to come up: each Popen returns once its child has exec'd
        (vfork, no preexec_fn), so they all start together."""
        self.started_wall = time.monotonic()
        socks = bound_udp_sockets(len(starts))  # each handed to its vehicle: no port race
        self.ports = [s.getsockname()[1] for s in socks]
        logs = self.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        env = child_env()  # each child dies with this process (protocol/parent_death.py)
        for i, (start, port, sock) in enumerate(zip(starts, self.ports, socks, strict=True)):
            sysid = i + 1
            cmd = [
                sys.executable, "-m", "sitl", "--sysid", str(sysid),
                "--mavlink", f"udpin:127.0.0.1:{port}", "--scenario", self.scenario_arg,
                f"--spawn={start[0]},{start[1]},0",
                *(self.lockstep_args or ("--speedup", str(self.speedup))),
                "--seed", str(self.seed * 1000 + sysid),
                "--params", str(logs / f"params-{sysid}.json"),
                "--tlog", str(logs / f"vehicle-{sysid}.tlog"),  # its truth log (sitl/truth_log.py)
                *(("--signing-key", str(self.signing_key_file)) if self.signing_key_file else ()),
            ]  # fmt: skip
            log_file = (logs / f"sitl-{sysid}.log").open("w")
            with sock:
                self.procs.append(subprocess.Popen(
                    cmd, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                    env={**env, **handing_down(sock)},
                    pass_fds=(sock.fileno(),)))  # fmt: skip
            log_file.close()
        return self.urls()

    def urls(self) -> list[str]:
        """The ground station's URL of each vehicle, in system id order."""
        return [f"udpout:127.0.0.1:{p}" for p in self.ports]

    def exited(self) -> str | None:
        """The first child that has exited, with its own last line; None while all run."""
        for i, proc in enumerate(self.procs):
            if proc.poll() is not None:
                log_path = self.out_dir / "logs" / f"sitl-{i + 1}.log"
                lines = log_path.read_text(errors="replace").strip().splitlines()
                return f"vehicle {i + 1} exited at start: {lines[-1] if lines else 'no output'}"
        return None

    def opened(self, links: Fleet) -> None:
        """The ground station's links are open (gcs/runner.py ``fly(opened=...)``): the start
        watch follows which vehicles it has heard."""
        self.links = links

    def all_heard(self) -> bool:
        """Whether the ground station has heard a HEARTBEAT from every vehicle started."""
        heard = self.links.vehicles if self.links is not None else {}
        return all(sysid in heard for sysid in range(1, len(self.procs) + 1))

    async def watch_start(
        self, flight: Awaitable[T], watch_wall_s: float = START_WATCH_WALL_S
    ) -> T:
        """``flight``'s result; but if a child exits during the start watch (a bad argument,
        a scenario it cannot read), ``flight`` is cancelled and LaunchError raised with the
        child's own error line. The watch ends after ``watch_wall_s`` or as soon as the
        ground station has heard every vehicle (:meth:`all_heard`): a vehicle that dies
        after that is the mission's loss (``lost`` in summary.json), not a start failure.
        The flight starts at once, so the ground station connects while the vehicles start
        (no grace period spent waiting)."""
        task = asyncio.ensure_future(flight)
        end = time.monotonic() + watch_wall_s
        while not task.done() and time.monotonic() < end and not self.all_heard():
            why = self.exited()
            if why is not None or self.interrupted is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
                self.check_interrupt()  # a signal before the flight's own handlers took over
                raise LaunchError(why)
            await asyncio.wait({task}, timeout=WATCH_PERIOD_WALL_S)
        return await task

    def stop(self) -> None:
        """Terminate every child (SIGTERM, then SIGKILL after 10 s) and reap it."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


@contextlib.contextmanager
def started_vehicles(
    scenario: Scenario,
    scenario_arg: str,
    drones: int,
    out_dir: Path,
    speedup: float,
    seed: int,
    lockstep_bus: tuple[str, str] | None = None,
    signing_key_file: Path | None = None,
) -> Iterator[SitlFleet]:
    """``drones`` vehicles started at once below their start positions; inside, SIGINT and
    SIGTERM are noted (:meth:`SitlFleet.note_interrupt`) until the flight's own handlers
    take over (gcs/runner.py) and raise KeyboardInterrupt at the next
    :meth:`SitlFleet.check_interrupt`: once the vehicles are spawned, wherever the caller
    checks, and in the start watch; on the way out every vehicle is stopped.
    ``lockstep_bus``: (``--zenoh`` endpoint, fleet name): the vehicles step on the ground
    station's lockstep clock there (they wait for it to listen). ``signing_key_file``: the
    vehicles sign with this key (protocol/signing.py) and refuse what is not."""
    from gcs.search.starts import start_positions

    clock_args = ()
    if lockstep_bus is not None:
        clock_args = ("--lockstep", "--zenoh", lockstep_bus[0], "--fleet", lockstep_bus[1])
    fleet = SitlFleet(scenario_arg, out_dir, speedup, seed, clock_args, signing_key_file)
    # SIGINT too: a handler of our own keeps asyncio.run from installing its own, which only
    # cancels the main task, and a cancellation can be lost (Python 3.11's asyncio.wait_for
    # returns a result that arrives with it) before the flight's own handlers are in place
    previous = {sig: signal.signal(sig, fleet.note_interrupt) for sig in INTERRUPT_SIGNALS}
    try:
        fleet.start(start_positions(scenario, drones, seed))
        fleet.check_interrupt()
        yield fleet
    finally:
        fleet.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_mission(
    vehicles: SitlFleet,
    scenario: Scenario,
    speedup: float,
    sensor: str,
    listeners: list | None = None,
    gas_name: str = "PLUME",
    lockstep: LockstepSettings | None = None,
) -> dict[str, Any]:
    """Fly ``vehicles`` (from :func:`started_vehicles`), then stop them; returns the summary
    (Ctrl-C or SIGTERM during the flight end the mission with failure "interrupted (...)",
    see gcs/runner.py). ``lockstep``: run the fleet's lockstep clock (the vehicles were
    started with its bus). A vehicle that exits during the start watch raises LaunchError."""
    from gcs.link.event_loop import run
    from gcs.runner import fly
    from protocol.mavlink import load_signing_key

    key_file = vehicles.signing_key_file
    key = load_signing_key(str(key_file)) if key_file else None
    try:
        flight = fly(scenario, vehicles.urls(), vehicles.out_dir, speedup, sensor,
                     len(vehicles.procs), vehicles.seed, signing_key=key, listeners=listeners,
                     gas_name=gas_name, lockstep=lockstep, opened=vehicles.opened)  # fmt: skip
        return run(vehicles.watch_start(flight))
    finally:
        vehicles.stop()
