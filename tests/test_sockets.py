"""Every socket of every process ``plumefleet run`` starts (the GCS, its sitl children, the
Rerun logger child, zenoh's threads), of ``plumefleet sitl`` alone and of ``plumefleet view``
is on 127.0.0.1 when no host was given: read from /proc while they fly, not from our code."""

from __future__ import annotations

import ipaddress
import os
import re
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from mavclient import ROOT, TWO_DRONES, SitlProcess, stop_process

from gcs.launcher import free_tcp_port
from protocol.bus import DEFAULT_ENDPOINT

_INET_TABLES = {"tcp": 4, "udp": 4, "raw": 4, "tcp6": 6, "udp6": 6, "raw6": 6}
_OTHER_TABLES = ("unix", "netlink")  # local to the machine: fine wherever they are
_LOOPBACK = {ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1"),
             ipaddress.ip_address("::ffff:127.0.0.1")}  # fmt: skip


@dataclass(frozen=True)
class InetSocket:
    pid: int
    command: str
    table: str
    local: tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]
    remote: tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]

    def on_loopback(self) -> bool:
        """Bound to loopback, and connected (if at all) to loopback."""
        local_ip, _ = self.local
        remote_ip, remote_port = self.remote
        return local_ip in _LOOPBACK and (remote_ip in _LOOPBACK or remote_port == 0)

    def __str__(self) -> str:
        return (f"pid {self.pid} ({self.command}) {self.table} {self.local[0]}:{self.local[1]}"
                f" -> {self.remote[0]}:{self.remote[1]}")  # fmt: skip


def _address(text: str, family: int):
    """A /proc/net address ``HEX_IP:HEX_PORT`` (the IP in host byte order, 32-bit words)."""
    ip_hex, port_hex = text.split(":")
    raw = bytes.fromhex(ip_hex)
    words = struct.unpack(f"<{len(raw) // 4}I", raw)
    packed = struct.pack(f">{len(words)}I", *words)
    ip = ipaddress.ip_address(packed) if family == 6 else ipaddress.IPv4Address(packed)
    return ip, int(port_hex, 16)


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    return inodes


def _tables(pid: int) -> tuple[dict[int, tuple[str, tuple, tuple]], set[int]]:
    """The process's network namespace: INET sockets by inode, and the other inodes."""
    inet, other = {}, set()
    for table, family in _INET_TABLES.items():
        lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        for line in lines:
            f = line.split()
            inet[int(f[9])] = (table, _address(f[1], family), _address(f[2], family))
    for table in _OTHER_TABLES:
        inode_col = {"unix": 6, "netlink": 8}[table]
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            other.add(int(line.split()[inode_col]))
    return inet, other


def _descendants(root: int) -> list[int]:
    """``root`` and every live process below it."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


def inet_sockets(root: int) -> tuple[list[InetSocket], list[str]]:
    """Every INET socket of ``root`` and its descendants, and a line for each socket inode
    that is in no table at all (so nothing is left unchecked)."""
    sockets, unknown = [], []
    for pid in _descendants(root):
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            inodes = _socket_inodes(pid)
            inet, other = _tables(pid)
        except OSError:
            continue  # ended meanwhile
        for inode in inodes:
            if inode in inet:
                table, local, remote = inet[inode]
                sockets.append(InetSocket(pid, command[:80], table, local, remote))
            elif inode not in other:
                unknown.append(f"pid {pid} ({command[:80]}) socket inode {inode}")
    return sockets, unknown


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if needle in line:
            return
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"{needle!r} not seen within {timeout_s} s (exit {proc.poll()})")


def _assert_loopback(root: int, what: str, processes_at_least: int) -> list[InetSocket]:
    sockets, unknown = inet_sockets(root)
    outside = [str(s) for s in sockets if not s.on_loopback()]
    assert outside == [], f"{what}: sockets not on 127.0.0.1:\n" + "\n".join(outside)
    assert unknown == [], f"{what}: sockets in no /proc/net table:\n" + "\n".join(unknown)
    assert len({s.pid for s in sockets}) >= processes_at_least, [str(s) for s in sockets]
    return sockets


@pytest.mark.parametrize("rerun", ["save", "serve"])
def test_every_socket_of_run_its_children_and_a_view_is_on_loopback(tmp_path, rerun):
    """The GCS (its MAVLink links and the zenoh listener), 3 sitl, the Rerun logger child
    (with serve, its gRPC server for viewers) and a view connected to the bus."""
    scenario = tmp_path / "two.toml"
    scenario.write_text(TWO_DRONES)
    bus_port, rerun_port = free_tcp_port(), free_tcp_port()
    bus = f"tcp/127.0.0.1:{bus_port}"  # the default endpoint's config on a free port
    rerun_arg = f"save:{tmp_path / 'copy.rrd'}" if rerun == "save" else f"serve:{rerun_port}"
    run = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", "--drones", "3", "--scenario", str(scenario),
         "--speedup", "5", "--out", str(tmp_path / "out"), "--zenoh", bus, "--rerun", rerun_arg],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    view = None
    try:
        view = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "view", "--zenoh", bus, "--rerun",
             f"save:{tmp_path / 'view.rrd'}", "--out", str(tmp_path / "view")],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        _wait_for_line(run, "iteration    2/", 300)  # mid-search: every link is up
        assert view.poll() is None
        descendants = _descendants(run.pid)
        assert len(descendants) >= 5, descendants  # run, 3 sitl, the Rerun logger
        sockets = _assert_loopback(run.pid, "plumefleet run", 4)  # the GCS and 3 sitl
        listening = {(s.pid, s.local[1]) for s in sockets if s.table.startswith("tcp")}
        assert (run.pid, bus_port) in listening, "the zenoh listener was not found"
        _assert_loopback(view.pid, "plumefleet view", 1)  # while the mission runs
        if rerun == "serve":  # the niced logger child may still be starting on a busy machine
            end = time.monotonic() + 60
            while not any(port == rerun_port and pid != run.pid for pid, port in listening):
                assert time.monotonic() < end, "the Rerun child's gRPC server was not found"
                time.sleep(0.5)  # the mission may have ended meanwhile: its sitl with it
                sockets = _assert_loopback(run.pid, "plumefleet run", 1)
                listening = {(s.pid, s.local[1]) for s in sockets if s.table.startswith("tcp")}
    finally:
        if view is not None:
            stop_process(view)
        stop_process(run, timeout_s=60)


def test_every_socket_of_sitl_alone_is_on_loopback(tmp_path):
    sitl = SitlProcess(tmp_path, speedup=5)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not inet_sockets(sitl.proc.pid)[0]:
            time.sleep(0.2)
        sockets = _assert_loopback(sitl.proc.pid, "plumefleet sitl", 1)
        assert any(s.local == (ipaddress.ip_address("127.0.0.1"), sitl.port) for s in sockets)
    finally:
        sitl.close()


def test_the_proc_reader_sees_a_socket_bound_elsewhere():
    """The check itself can fail: a socket on another address than 127.0.0.1 in this process
    is reported (127.0.0.2: still loopback, so nothing leaves this machine)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.2", 0))
        port = s.getsockname()[1]
        sockets, _ = inet_sockets(os.getpid())
        mine = [x for x in sockets if x.local[1] == port]
        assert len(mine) == 1 and not mine[0].on_loopback()


def test_the_default_bus_endpoint_is_the_one_tested_above():
    """The run test uses our config on a free port (7447 may be another test's); the
    default differs from it only in the port."""
    assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", DEFAULT_ENDPOINT)
