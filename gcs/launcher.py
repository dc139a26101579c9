"""``plumefleet run``: N sitl processes on free ports, the GCS, the mission, clean-up.

Every process it starts is stopped when the mission ends, fails, or the user presses
Ctrl-C; the children also get SIGTERM from the kernel if the launcher itself dies
(PR_SET_PDEATHSIG), so no orphan keeps flying.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable
from pathlib import Path
from typing import Any, TypeVar

from gcs.child_process import die_with_parent
from gcs.link.lockstep import LockstepSettings
from gcs.runner import fly
from gcs.search.starts import start_positions
from protocol.mavlink import load_signing_key
from protocol.scenario import Scenario

__all__ = ["LaunchError", "SitlFleet", "free_tcp_port", "free_udp_ports", "run_mission"]


T = TypeVar("T")
START_WATCH_WALL_S = 5.0  # a vehicle that exits this soon after start is a launch error
WATCH_PERIOD_WALL_S = 0.1


class LaunchError(RuntimeError):
    """A vehicle process could not be started."""


def free_udp_ports(count: int) -> list[int]:
    """Ports the kernel says are free on 127.0.0.1 (held open together so they differ)."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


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

    def start(self, starts: list[tuple[float, float, float]]) -> list[str]:
        """Start one vehicle below each start position; returns the GCS's URLs."""
        self.ports = free_udp_ports(len(starts))
        logs = self.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        for i, (start, port) in enumerate(zip(starts, self.ports, strict=True)):
            sysid = i + 1
            cmd = [
                sys.executable, "-m", "sitl", "--sysid", str(sysid),
                "--mavlink", f"udpin:127.0.0.1:{port}", "--scenario", self.scenario_arg,
                f"--spawn={start[0]},{start[1]},0",
                *(self.lockstep_args or ("--speedup", str(self.speedup))),
                "--seed", str(self.seed * 1000 + sysid),
                "--params", str(logs / f"params-{sysid}.json"),
                *(("--signing-key", str(self.signing_key_file)) if self.signing_key_file else ()),
            ]  # fmt: skip
            log_file = (logs / f"sitl-{sysid}.log").open("w")
            self.procs.append(subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL,
                                               preexec_fn=die_with_parent))  # fmt: skip
            log_file.close()
        return [f"udpout:127.0.0.1:{p}" for p in self.ports]

    def exited(self) -> str | None:
        """The first child that has exited, with its own last line; None while all run."""
        for i, proc in enumerate(self.procs):
            if proc.poll() is not None:
                log_path = self.out_dir / "logs" / f"sitl-{i + 1}.log"
                lines = log_path.read_text(errors="replace").strip().splitlines()
                return f"vehicle {i + 1} exited at start: {lines[-1] if lines else 'no output'}"
        return None

    async def watch_start(
        self, flight: Awaitable[T], watch_wall_s: float = START_WATCH_WALL_S
    ) -> T:
        """``flight``'s result; but if a child exits within ``watch_wall_s`` of this call
        (a bad argument, a scenario it cannot read), ``flight`` is cancelled and LaunchError
        raised with the child's own error line. The flight starts at once, so the ground
        station connects while the vehicles start (no grace period spent waiting)."""
        task = asyncio.ensure_future(flight)
        end = time.monotonic() + watch_wall_s
        while not task.done() and time.monotonic() < end:
            if (why := self.exited()) is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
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


def run_mission(
    scenario: Scenario,
    scenario_arg: str,
    drones: int,
    out_dir: Path,
    speedup: float,
    seed: int,
    sensor: str,
    listeners: list | None = None,
    gas_name: str = "PLUME",
    lockstep: LockstepSettings | None = None,
    zenoh_spec: str = "off",
    signing_key_file: Path | None = None,
) -> dict[str, Any]:
    """Start the vehicles, fly, stop them; returns the summary (Ctrl-C or SIGTERM during
    the flight end the mission with failure "interrupted (...)", see gcs/runner.py).
    ``lockstep``: the vehicles step on the ground station's clock, joining its bus at
    ``zenoh_spec`` (the ``--zenoh`` it listens on). ``signing_key_file``: the vehicles and
    the ground station sign with this key (protocol/signing.py) and refuse what is not."""
    clock_args = ()
    if lockstep is not None:
        clock_args = ("--lockstep", "--zenoh", zenoh_spec, "--fleet", lockstep.fleet)
    fleet = SitlFleet(scenario_arg, out_dir, speedup, seed, clock_args, signing_key_file)
    key = load_signing_key(str(signing_key_file)) if signing_key_file else None
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        urls = fleet.start(start_positions(scenario, drones, seed))
        flight = fly(scenario, urls, out_dir, speedup, sensor, drones, seed,
                     signing_key=key, listeners=listeners, gas_name=gas_name,
                     lockstep=lockstep)  # fmt: skip
        return asyncio.run(fleet.watch_start(flight))
    finally:
        fleet.stop()
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(*_args: object) -> None:
    raise KeyboardInterrupt
