"""``plumefleet run``: N sitl processes on free ports, the GCS, the mission, clean-up.

Every process it starts is stopped when the mission ends, fails, or the user presses
Ctrl-C; the children also get SIGTERM from the kernel if the launcher itself dies
(PR_SET_PDEATHSIG), so no orphan keeps flying.
"""

from __future__ import annotations

import asyncio
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from gcs.child_process import die_with_parent
from gcs.runner import fly
from gcs.search.starts import start_positions
from protocol.scenario import Scenario

__all__ = ["LaunchError", "SitlFleet", "free_tcp_port", "free_udp_ports", "run_mission"]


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

    def __init__(self, scenario_arg: str, out_dir: Path, speedup: float, seed: int) -> None:
        self.scenario_arg = scenario_arg
        self.out_dir = out_dir
        self.speedup = speedup
        self.seed = seed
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
                f"--spawn={start[0]},{start[1]},0", "--speedup", str(self.speedup),
                "--seed", str(self.seed * 1000 + sysid),
                "--params", str(logs / f"params-{sysid}.json"),
            ]  # fmt: skip
            log_file = (logs / f"sitl-{sysid}.log").open("w")
            self.procs.append(subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL,
                                               preexec_fn=die_with_parent))  # fmt: skip
            log_file.close()
        return [f"udpout:127.0.0.1:{p}" for p in self.ports]

    def check_started(self, grace_s: float = 1.0) -> None:
        """Raise LaunchError with a child's own error line if one exited at once."""
        time.sleep(grace_s)
        for i, proc in enumerate(self.procs):
            if proc.poll() is not None:
                log_path = self.out_dir / "logs" / f"sitl-{i + 1}.log"
                lines = log_path.read_text(errors="replace").strip().splitlines()
                raise LaunchError(f"vehicle {i + 1} exited at start: "
                                  f"{lines[-1] if lines else 'no output'}")  # fmt: skip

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
) -> dict[str, Any]:
    """Start the vehicles, fly, stop them; returns the summary (Ctrl-C or SIGTERM during
    the flight end the mission with failure "interrupted (...)", see gcs/runner.py)."""
    fleet = SitlFleet(scenario_arg, out_dir, speedup, seed)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        urls = fleet.start(start_positions(scenario, drones, seed))
        fleet.check_started()
        return asyncio.run(fly(scenario, urls, out_dir, speedup, sensor, drones, seed,
                               listeners=listeners, gas_name=gas_name))  # fmt: skip
    finally:
        fleet.stop()
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(*_args: object) -> None:
    raise KeyboardInterrupt
