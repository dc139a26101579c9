"""Where the Rerun stream goes: ``--rerun auto|spawn|connect[:URL]|serve[:PORT]|save:FILE|off``.

Every mode but ``off`` also writes ``recording.rrd`` in ``--out`` (DESIGN.md "Command line").
``auto`` spawns a viewer when a display exists and the ``rerun`` viewer is installed, else
only saves. ``spawn`` starts ``rerun --bind 127.0.0.1`` (or uses the viewer already on that
port) and leaves it running after the mission. ``serve`` is a gRPC server on 127.0.0.1 for
viewers to connect to (``rerun --connect rerun+http://127.0.0.1:PORT/proxy``).
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DEFAULT_VIEWER_PORT",
    "RerunMode",
    "RerunModeError",
    "open_recording",
    "parse_rerun_mode",
    "port_open",
    "resolve_mode",
    "viewer_executable",
    "viewer_url",
    "wait_for_port",
]

DEFAULT_VIEWER_PORT = 9876
log = logging.getLogger("plumefleet.rerun")
_KINDS = ("auto", "spawn", "connect", "serve", "save", "off")


class RerunModeError(ValueError):
    """A bad ``--rerun`` value, or a viewer that cannot be started."""


@dataclass(frozen=True)
class RerunMode:
    """A parsed ``--rerun``: ``kind`` one of auto, spawn, connect, serve, save, off; ``url``
    (connect), ``port`` (serve, spawn), ``path`` (save)."""

    kind: str
    url: str | None = None
    port: int = DEFAULT_VIEWER_PORT
    path: Path | None = None


def parse_rerun_mode(text: str) -> RerunMode:
    """``--rerun`` text to a :class:`RerunMode`; raises RerunModeError."""
    kind, _, arg = text.partition(":")
    if kind not in _KINDS:
        raise RerunModeError(
            f"--rerun {text}: expected one of auto, spawn, connect:URL, serve, save:FILE, off"
        )
    if kind == "connect":
        url = arg or viewer_url(DEFAULT_VIEWER_PORT)
        if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise RerunModeError(f"--rerun {text}: URL must look like rerun+http://HOST:PORT/proxy")
        return RerunMode(kind, url=url)
    if kind == "save":
        if not arg:
            raise RerunModeError("--rerun save:FILE: name the .rrd file")
        return RerunMode(kind, path=Path(arg))
    if kind == "serve":
        if arg and not (arg.isdigit() and 0 < int(arg) < 65536):
            raise RerunModeError(f"--rerun {text}: port must be 1-65535")
        return RerunMode(kind, port=int(arg) if arg else DEFAULT_VIEWER_PORT)
    if arg:
        raise RerunModeError(f"--rerun {text}: {kind} takes no argument")
    return RerunMode(kind)


def _display_exists() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_executable() -> str | None:
    """The ``rerun`` viewer installed beside this Python (its venv), else on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.is_file() else shutil.which("rerun")


def port_open(port: int) -> bool:
    """Something accepts TCP connections on 127.0.0.1:``port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def viewer_url(port: int) -> str:
    """The gRPC URL of a viewer or server on 127.0.0.1:``port``."""
    return f"rerun+http://127.0.0.1:{port}/proxy"


def wait_for_port(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> bool:
    """Wait until 127.0.0.1:``port`` accepts connections (True), ``timeout_s`` passes or
    ``proc``, the process meant to open it, exits (False)."""
    deadline = time.monotonic() + timeout_s
    while not port_open(port):
        if time.monotonic() > deadline or (proc is not None and proc.poll() is not None):
            return False
        time.sleep(0.2)
    return True


def launch_viewer(port: int = DEFAULT_VIEWER_PORT, timeout_s: float = 20.0) -> str:
    """Start a Rerun viewer on 127.0.0.1:``port`` unless one already listens there;
    returns its URL. The viewer outlives the mission (the user closes it)."""
    url = viewer_url(port)
    if port_open(port):
        return url
    exe = viewer_executable()
    if exe is None:
        raise RerunModeError(
            "--rerun spawn: the rerun viewer is not installed (pip install rerun-sdk)"
        )
    subprocess.Popen(
        [exe, "--bind", "127.0.0.1", "--port", str(port)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    if wait_for_port(port, timeout_s):
        return url
    raise RerunModeError(f"--rerun spawn: the viewer did not open port {port} in {timeout_s:.0f} s")


def resolve_mode(mode: RerunMode) -> RerunMode:
    """Turn ``auto`` into spawn or save and ``spawn`` into a connection to a running viewer
    (started here); the result names only sinks. Raises RerunModeError."""
    if mode.kind == "auto":
        if not (_display_exists() and viewer_executable() is not None):
            return RerunMode("save")
        try:
            return RerunMode("connect", url=launch_viewer(mode.port))
        except RerunModeError as exc:  # auto asked for a viewer only if one can be had
            log.warning("no viewer (%s); saving the recording only", exc)
            return RerunMode("save")
    if mode.kind == "spawn":
        return RerunMode("connect", url=launch_viewer(mode.port))
    return mode


def open_recording(mode: RerunMode, rrd_path: Path, recording_id: str):
    """A recording stream writing ``rrd_path`` and the sink ``mode`` names (resolved), with
    the default blueprint sent."""
    import rerun as rr

    from gcs.live.rerun_blueprint import default_blueprint

    rec = rr.RecordingStream("plumefleet", recording_id=recording_id)
    sinks: list = [rr.FileSink(str(rrd_path))]
    if mode.kind == "connect":
        sinks.append(rr.GrpcSink(mode.url))
    elif mode.kind == "serve":
        sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=mode.port))
    elif mode.kind == "save" and mode.path and mode.path.resolve() != rrd_path.resolve():
        sinks.append(rr.FileSink(str(mode.path)))
    rec.set_sinks(*sinks)
    rec.send_blueprint(default_blueprint())
    return rec
