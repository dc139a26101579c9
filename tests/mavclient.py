"""Test helpers: start a real ``sitl`` process on a free loopback port and talk to it with
pymavlink, exactly as a ground station would."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from gcs.child_process import die_with_parent as die_with_parent_process
from gcs.launcher import bound_udp_sockets, free_udp_ports
from protocol.inherited_socket import handing_down
from protocol.mavlink import frames_of  # noqa: F401  (re-exported for the tests)
from protocol.mavlink import mavlink as mav
from protocol.statustext import StatusTextAssembler

ROOT = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    return free_udp_ports(1)[0]


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM a process this test started, SIGKILL it if it lingers, and reap it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)


def pids_with_args(*needles: str) -> list[int]:
    """PIDs of live processes whose command line holds every one of ``needles``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if all(n in cmd for n in needles):
            pids.append(int(entry.name))
    return pids


def run_plumefleet(*args: str, timeout: float = 120, cwd: Path | None = ROOT):
    """``plumefleet ARGS`` in a child process; returns the CompletedProcess (text)."""
    return subprocess.run([sys.executable, "-m", "plumefleet", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)  # fmt: skip


def fly_model_sensor_gcs(urls: list[str], out: Path, bus: str, timeout: float = 600):
    """``plumefleet gcs URLS --sensor model --lockstep --speedup max`` (the clock on the bus
    ``bus``, tcp/HOST:PORT, which the vehicles were started to join with ``--lockstep
    --zenoh BUS``; no view) until it ends; returns the CompletedProcess (text). ``urls``:
    ``--vehicle URL`` pairs. In lockstep a busy machine slows the flight but cannot starve
    the ground station's guard of time."""
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", "gcs", *urls, "--sensor", "model", "--lockstep",
         "--speedup", "max", "--rerun", "off", "--zenoh", bus, "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


class SitlProcess:
    """A ``python -m sitl`` child process; always terminated by ``close``."""

    def __init__(
        self, tmp: Path, sysid: int = 1, speedup: float = 5.0, extra=(), port=None,
        die_with_parent: bool = False, cwd: Path = ROOT,
    ):  # fmt: skip
        """``die_with_parent``: the child gets SIGTERM if the test process dies without
        cleaning up (e.g. a native library aborts it); create it from the main thread then.
        ``cwd``: the tree whose ``sitl`` runs (a benchmark's baseline checkout)."""
        # a port of our choosing is bound here and handed down, so that no other test takes
        # it first (not to another tree's sitl, which may not adopt it)
        sock = None if port else bound_udp_sockets(1)[0]
        self.port = port or sock.getsockname()[1]
        if sock is not None and cwd != ROOT:  # another tree binds the port itself, once free
            sock.close()
            sock = None
        self.params = tmp / f"params-{sysid}.json"
        self.log = tmp / f"sitl-{sysid}.log"
        self.sysid = sysid
        cmd = [
            sys.executable,
            "-m",
            "sitl",
            "--sysid",
            str(sysid),
            "--mavlink",
            f"udpin:127.0.0.1:{self.port}",
            "--speedup",
            str(speedup),
            "--params",
            str(self.params),
            *extra,
        ]
        self._log_file = self.log.open("w")
        handed = () if sock is None else (sock.fileno(),)
        self.proc = subprocess.Popen(
            cmd, cwd=cwd, stdout=self._log_file, stderr=subprocess.STDOUT,
            preexec_fn=die_with_parent_process if die_with_parent else None,
            pass_fds=handed, env={**os.environ, **(handing_down(sock) if sock else {})},
        )  # fmt: skip
        if sock is not None:
            sock.close()

    def close(self) -> int | None:
        stop_process(self.proc)
        self._log_file.close()
        return self.proc.returncode


class Gcs:
    """A minimal pymavlink ground station on a loopback socket."""

    def __init__(self, port: int, sysid: int = 255, signing_key: bytes | None = None):
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190
        )
        self.conn.port.bind(("127.0.0.1", 0))
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.target = 1
        self.statustexts: list[str] = []  # whole texts, chunks joined
        self._texts = StatusTextAssembler()
        self.silent = False  # True: stop sending heartbeats (to trip the GCS failsafe)

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, kind: str | list[str], timeout: float = 10.0, condition=None):
        """The next message of that type (heart-beating meanwhile), or None."""
        kinds = [kind] if isinstance(kind, str) else kind
        end = time.monotonic() + timeout
        next_hb = 0.0
        while time.monotonic() < end:
            if not self.silent and time.monotonic() >= next_hb:
                self.heartbeat()
                next_hb = time.monotonic() + 0.2
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":  # long ones in chunks: whole texts kept
                self.statustexts.extend(self._texts.add(msg.text, msg.id, msg.chunk_seq))
            if msg.get_type() in kinds and (condition is None or condition(msg)):
                return msg
        return None

    def connect(self, timeout: float = 20.0):
        hb = self.recv("HEARTBEAT", timeout, lambda m: m.get_srcSystem() != 255)
        assert hb is not None, "no heartbeat from the vehicle"
        self.target = hb.get_srcSystem()
        return hb

    def command(self, cmd: int, *params: float, timeout: float = 5.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.target, 1, cmd, 0, *p)
        return self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def set_mode(self, mode: int):
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm(self, timeout: float = 30.0):
        """Arm, retrying while the vehicle answers 'temporarily rejected' (pre-arm)."""
        end = time.monotonic() + timeout
        while True:
            ack = self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack is not None and ack.result != mav.MAV_RESULT_TEMPORARILY_REJECTED:
                return ack
            if time.monotonic() > end:
                return ack
            self.recv("HEARTBEAT", 0.5)

    def goto(
        self, n: float, e: float, d: float, yaw: float = 0.0, frame: int = mav.MAV_FRAME_LOCAL_NED
    ):
        mask = 0b100111111000  # position and yaw
        self.conn.mav.set_position_target_local_ned_send(
            0, self.target, 1, frame, mask, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0
        )

    def velocity(self, vn: float, ve: float, vd: float):
        mask = 0b110111000111  # velocity only, yaw held
        self.conn.mav.set_position_target_local_ned_send(
            0, self.target, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
        )

    def takeoff(self, altitude: float):
        """GUIDED, arm, take off; returns the last position once within 0.2 m."""
        assert self.set_mode(4).result == mav.MAV_RESULT_ACCEPTED
        assert self.arm().result == mav.MAV_RESULT_ACCEPTED
        ack = self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        return self.wait_position_z(-altitude, 0.2, 30.0)

    def wait_position_z(self, d: float, tol: float, timeout: float):
        return self.recv("LOCAL_POSITION_NED", timeout, lambda m: abs(m.z - d) <= tol)

    def param(self, name: str, timeout: float = 5.0):
        self.conn.mav.param_request_read_send(self.target, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name)

    def set_param(self, name: str, value: float, timeout: float = 5.0):
        self.conn.mav.param_set_send(
            self.target, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32
        )
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name)

    def statustext(self, needle: str, timeout: float = 5.0):
        """Wait for a STATUSTEXT containing ``needle`` (also one already received)."""
        end = time.monotonic() + timeout
        while True:
            if any(needle in t for t in self.statustexts):
                return next(t for t in self.statustexts if needle in t)
            if time.monotonic() >= end or self.recv("STATUSTEXT", end - time.monotonic()) is None:
                return None

    def position(self, timeout: float = 5.0):
        return self.recv("LOCAL_POSITION_NED", timeout)

    def close(self) -> None:
        self.conn.close()


@contextlib.contextmanager
def sitl_and_gcs(tmp: Path, **kwargs) -> Iterator[tuple[SitlProcess, Gcs]]:
    key = kwargs.pop("gcs_signing_key", None)
    sitl = SitlProcess(tmp, **kwargs)
    gcs = Gcs(sitl.port, signing_key=key)
    try:
        yield sitl, gcs
    finally:
        gcs.close()
        sitl.close()


TWO_DRONES = """
[fleet]
start_ned = [[1.0, 20.0, -25.0], [1.0, -15.0, -12.0]]
[search]
min_ned = [1.0, -40.0, -50.0]
max_ned = [1.0, 40.0, -5.0]
[pso]
max_iterations = 150
"""
"""A small two-drone scenario (a 80 m x 45 m search plane) for end-to-end tests."""


def spawn_args(scenario: Path, n: int) -> list[str]:
    """``--spawn`` options putting ``n`` vehicles on the ground below the scenario's starts."""
    from gcs.search.starts import start_positions
    from protocol.scenario import load_scenario

    starts = start_positions(load_scenario(str(scenario)), n, 0)
    return [f"--spawn={s[0]},{s[1]},0" for s in starts]


class MavproxyConsole:
    """MAVProxy 1.8.75 (installed by the README's test command) on one vehicle, driven
    through its console as a person types: ``say`` a command, ``expect`` a line."""

    def __init__(self, port: int, state_dir: Path, modules: str) -> None:
        mavproxy = shutil.which("mavproxy.py")
        assert mavproxy, "MAVProxy is part of the test install (see README)"
        self.proc = subprocess.Popen(
            [mavproxy, f"--master=udpout:127.0.0.1:{port}", "--nodtr",
             f"--default-modules={modules}", f"--state-basedir={state_dir}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def expect(self, needle: str, timeout: float = 30.0) -> str:
        """The next console line holding ``needle`` (AssertionError with all it said)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            self.seen.append(line)
            if needle in line:
                return line
        raise AssertionError(f"MAVProxy never said {needle!r}; it said:\n{''.join(self.seen)}")

    def say(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def arm(self, timeout: float = 30.0) -> str:
        """``arm throttle`` until accepted (the position estimate needs a few sim seconds
        after boot); returns the last answer."""
        deadline = time.monotonic() + timeout
        while True:
            self.say("arm throttle")
            line = self.expect("COMPONENT_ARM_DISARM")
            if "ACCEPTED" in line or time.monotonic() > deadline:
                return line
            time.sleep(1.0)

    def close(self) -> None:
        stop_process(self.proc)


class UdpRelay:
    """A loopback UDP relay for one vehicle: a GCS sends to ``port``, the relay forwards to
    the vehicle's ``target_port`` and the answers back; ``dark = True`` drops everything
    both ways (a radio drop-out). Runs in a daemon thread until ``close``."""

    def __init__(self, target_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.target = ("127.0.0.1", target_port)
        self.dark = False
        self._peer = None
        self._stop = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if addr != self.target:
                self._peer = addr
                to = self.target
            else:
                to = self._peer
            if not self.dark and to is not None:
                self.sock.sendto(data, to)

    def close(self) -> None:
        self._stop.set()
        self.sock.close()


class PlumefleetRun:
    """``plumefleet run --out OUT ARGS`` in a child process (cwd: the repository), its stderr
    (progress lines, events) read line by line by a thread; always ended by :meth:`close`."""

    def __init__(self, out: Path, *args: str) -> None:
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "run", "--out", str(out), *args],
            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.lines: list[str] = []  # every stderr line read so far
        self._new: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self._new.put(line)
        self._new.put(None)

    def until(self, pattern: str, timeout_s: float) -> re.Match:
        """The match of the first stderr line from here on that matches ``pattern`` (a
        regular expression); AssertionError with the last lines if none within ``timeout_s``
        wall seconds or the process ended first."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self._new.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                self._new.put(None)  # ended: so says every later call too
                break
            self.lines.append(line)
            if match := re.search(pattern, line):
                return match
        raise AssertionError(f"no line matching {pattern!r} within {timeout_s} s:\n"
                             + "".join(self.lines[-40:]))  # fmt: skip

    def vehicle_pids(self) -> dict[int, int]:
        """The PID of each of the run's vehicle processes (``python -m sitl --sysid N ...``
        naming OUT), by system id."""
        pids = {}
        for pid in pids_with_args("-m\0sitl\0", str(self.out)):
            args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            pids[int(args[args.index(b"--sysid") + 1])] = pid
        return pids

    def finish(self, timeout_s: float) -> tuple[int, str, str]:
        """Wait for the run to end: (exit code, stdout, every stderr line)."""
        self.proc.wait(timeout=timeout_s)
        stdout = self.proc.stdout.read()
        self._reader.join(timeout=10)
        while not self._new.empty():
            if (line := self._new.get_nowait()) is not None:
                self.lines.append(line)
        return self.proc.returncode, stdout, "".join(self.lines)

    def close(self) -> None:
        stop_process(self.proc)
