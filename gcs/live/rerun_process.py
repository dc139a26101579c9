"""The ground station's Rerun logger, in a process of its own.

The mission's listener collects ``(kind, payload)`` events and every ``BATCH_S`` wall
seconds writes them, pickled in one length-prefixed frame, to the child's stdin. The pipe is
non-blocking and enlarged to 1 MiB: what the pipe cannot take at once waits in a buffer for
the next write, so the PSO loop never waits for the child and there is no extra thread. The child
(``python -m gcs.live.rerun_process``) turns them into Rerun data (gcs/live/rerun_logger.py), writes
``recording.rrd`` as it goes, and at the end of its input (the end frame, or end of file when
the ground station died: what is still in the pipe is logged too) flushes, closes and
compacts it. It runs at a lower priority (nice 10).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any, BinaryIO

from gcs.child_process import stop_process_group
from gcs.live.rerun_output import RerunMode, viewer_executable

__all__ = ["RerunProcess", "compact_recording", "log_batches", "read_frames", "record_batches"]

log = logging.getLogger("plumefleet.rerun")

_HEADER = struct.Struct("<I")  # frame length; 0 ends the stream
_MAX_BUFFERED = 64 * 1024 * 1024  # bytes the child may fall behind before we stop feeding it
_PIPE_BYTES = 1024 * 1024  # Linux's default pipe-max-size: what the kernel holds for the child


def log_batches(batches: Iterable[list[tuple[str, dict[str, Any]]]], logger: Any) -> None:
    """Feed every batch to ``logger.log_batch``; ``logger.flush()`` at the end, however the
    stream ends."""
    try:
        for batch in batches:
            logger.log_batch(batch)
    finally:
        logger.flush()


def read_frames(stream: BinaryIO) -> Iterator[list[tuple[str, dict[str, Any]]]]:
    """The batches a :class:`RerunProcess` wrote, until its end frame or end of file."""
    while len(header := stream.read(_HEADER.size)) == _HEADER.size:
        (size,) = _HEADER.unpack(header)
        if size == 0:
            return
        data = stream.read(size)
        if len(data) < size:
            return
        yield pickle.loads(data)


def compact_recording(rrd_path: Path, timeout_s: float = 120.0) -> None:
    """Merge the recording's many small chunks (``rerun rrd optimize``), replacing the file
    only when that worked: a live view wants small chunks, a file few large ones."""
    exe = viewer_executable()
    if exe is None or not rrd_path.is_file():
        return
    tmp = rrd_path.with_name(rrd_path.name + ".tmp")
    try:
        proc = subprocess.Popen([exe, "rrd", "optimize", str(rrd_path), "-o", str(tmp)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)  # fmt: skip
    except OSError:
        proc = None
    try:
        ok = proc is not None and proc.wait(timeout_s) == 0 and tmp.is_file()
        ok = ok and tmp.stat().st_size > 0
    except subprocess.TimeoutExpired:
        stop_process_group(proc)  # type: ignore[arg-type]
        ok = False
    if ok:
        os.replace(tmp, rrd_path)
    else:
        tmp.unlink(missing_ok=True)
        log.warning("could not compact %s; it is kept as written", rrd_path)


def _background_child() -> None:
    """The child yields the CPU to the ground station and the vehicles."""
    os.nice(10)


class RerunProcess:
    """A child process logging the mission to Rerun; :meth:`listener` is a Mission listener.

    Parameters
    ----------
    mode : a resolved ``--rerun`` mode (gcs.live.rerun_output.resolve_mode).
    rrd_path : the recording file it always writes.
    recording_id : names the recording in the viewer.
    """

    BATCH_S = 0.05  # wall seconds of vehicle states collected per frame

    def __init__(self, mode: RerunMode, rrd_path: Path, recording_id: str) -> None:
        spec = json.dumps({k: str(v) if isinstance(v, Path) else v
                           for k, v in asdict(mode).items()})  # fmt: skip
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gcs.live.rerun_process", spec, str(rrd_path), recording_id],
            stdin=subprocess.PIPE, preexec_fn=_background_child)  # fmt: skip
        assert self.process.stdin is not None
        self._fd = self.process.stdin.fileno()
        os.set_blocking(self._fd, False)
        # a large pipe: what the kernel holds outlives a killed ground station and is logged,
        # while what waits in self._out dies with it (the niced child lags on a busy machine)
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        self._out = bytearray()
        self._batch: list[tuple[str, dict[str, Any]]] = []
        self._batch_wall = time.monotonic()
        self._gone = False

    def listener(self, kind: str, payload: dict[str, Any]) -> None:
        """Collect one mission event; write what was collected every ``BATCH_S`` wall
        seconds and at every event that is not a vehicle state."""
        if self._gone:
            return
        self._batch.append((kind, payload))
        now = time.monotonic()
        if kind == "vehicle" and now - self._batch_wall < self.BATCH_S:
            return
        self._batch_wall = now
        self._frame(pickle.dumps(self._batch, protocol=pickle.HIGHEST_PROTOCOL))
        self._batch = []
        self._write()

    def _frame(self, data: bytes) -> None:
        self._out += _HEADER.pack(len(data))
        self._out += data

    def _write(self) -> None:
        try:
            while self._out:
                written = os.write(self._fd, self._out)
                del self._out[:written]
        except BlockingIOError:
            if len(self._out) > _MAX_BUFFERED:
                self._give_up("it fell too far behind")
        except (BrokenPipeError, OSError) as exc:
            self._give_up(f"it exited (code {self.process.poll()}): {exc}")

    def _give_up(self, why: str) -> None:
        self._gone = True
        self._out.clear()
        log.warning("the Rerun logger stopped: %s; the mission goes on without it", why)

    def close(self, timeout_s: float = 60.0) -> None:
        """Send what is left and the end frame, let the child flush and compact the file,
        then reap it."""
        if not self._gone and self.process.poll() is None:
            if self._batch:
                self._frame(pickle.dumps(self._batch, protocol=pickle.HIGHEST_PROTOCOL))
            self._frame(b"")
            deadline = time.monotonic() + timeout_s
            while self._out and not self._gone and time.monotonic() < deadline:
                select.select([], [self._fd], [], max(0.0, deadline - time.monotonic()))
                self._write()
        with contextlib.suppress(OSError):
            self.process.stdin.close()  # type: ignore[union-attr]
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("the Rerun logger did not finish in %.0f s; stopping it", timeout_s)
            self.process.kill()
            self.process.wait(10.0)


def record_batches(mode: RerunMode, rrd_path: Path, recording_id: str,
                   batches: Iterable[list[tuple[str, dict[str, Any]]]]) -> None:  # fmt: skip
    """Log every batch to a recording (``rrd_path`` and the sink ``mode`` names, resolved),
    then close the file, footer and all, and compact it; the file is complete however the
    batches end (also on KeyboardInterrupt or SystemExit, which then propagate)."""
    from gcs.live.rerun_logger import RerunLogger
    from gcs.live.rerun_output import open_recording

    try:
        rec = open_recording(mode, rrd_path, recording_id)
    except RuntimeError as exc:  # its file writer failed at once (a full disk): no recording
        log.warning("%s is incomplete: %s", rrd_path, exc)
        return
    live = mode.kind in ("connect", "serve")  # someone watches: small, frequent chunks
    try:
        log_batches(batches, RerunLogger(rec, flush_s=0.25 if live else 2.0))
    finally:
        try:
            rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # its file writer died (a full disk): the file ends there
            log.warning("%s is incomplete: %s", rrd_path, exc)
        rec.set_sinks()
        compact_recording(rrd_path)
        copy = mode.path if mode.kind == "save" else None
        if copy is not None and copy.resolve() != rrd_path.resolve():
            compact_recording(copy)  # the copy --rerun save:FILE asked for


def main(argv: list[str]) -> int:
    """The child: ``python -m gcs.live.rerun_process MODE_JSON RRD_PATH RECORDING_ID``, frames
    on stdin."""
    # it ends when its input does: at the end frame, or at end of file when the ground station
    # died (the pipe still holds what it wrote, and that is logged too); Ctrl-C and SIGTERM
    # would cut that short
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    spec = json.loads(argv[0])
    mode = RerunMode(**{**spec, "path": spec["path"] and Path(spec["path"])})
    record_batches(mode, Path(argv[1]), argv[2], read_frames(sys.stdin.buffer))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
