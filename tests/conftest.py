"""The suite's harness: no process of any test prints a Python traceback (issue 20 item 7).

Every child process a test starts (directly, through tests/mavclient.py's helpers, through
``subprocess.run``, asyncio or a fixture of any scope) is started while its test is current,
and its output is kept for that test:

- a stdout or stderr the test left inherited or asked to be a PIPE goes through a tee: a
  thread copies it into ``BASETEMP/child-output/<test>/`` and on to where it was going (the
  terminal or pytest's capture; the pipe the test reads, which behaves as Popen's own);
- a stderr sent to DEVNULL goes to a file there instead;
- a stdout or stderr the test sent to a file is remembered by its path.

After the test's teardown (its fixtures have ended its processes) those files are read, with
every ``*.log``, ``*.txt`` and ``*stderr*`` file under the temporary directories made during
the test (its ``tmp_path``, a module fixture's ``tmp_path_factory.mktemp``), where the
children of children write (``plumefleet run``'s vehicles log to OUT/logs/). A Python
traceback in any of them ("Traceback (most recent call last)", or faulthandler's "most
recent call first") fails the test's teardown, naming the file and the traceback's lines.

A test that makes a process crash on purpose says so: ``@pytest.mark.allow_traceback(
reason="...")``; keep those rare.
"""

from __future__ import annotations

import inspect
import io
import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import pytest

sys.path.insert(0, str(Path(__file__).parent))

# `--rerun auto` spawns a viewer when a display exists; tests never do (DESIGN.md): with no
# display in the environment every child process only saves its recording.
for _name in ("DISPLAY", "WAYLAND_DISPLAY"):
    os.environ.pop(_name, None)

TRACEBACK = re.compile(rb"Traceback \(most recent call (?:last|first)\)")
SCANNED_SUFFIXES = (".log", ".txt", ".err")
TEE_JOIN_WALL_S = 5.0  # after the teardown, the most the tees wait for their last bytes
SHOWN_LINES = 12  # of each traceback in the failure message


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "allow_traceback(reason): this test makes a process print a traceback on purpose; "
        "the harness does not fail it for that",
    )


@dataclass
class _TestOutputs:
    """What one test's child processes wrote, and where."""

    name: str  # the test's node id, as a file name
    temp_before: set[str]  # the basetemp's entries when the test began
    files: list[Path] = field(default_factory=list)  # tee copies and files children got
    tees: list[threading.Thread] = field(default_factory=list)
    count: int = 0

    def new_file(self, pid_hint: str, stream: str) -> Path:
        """A new file for one stream of one child, in BASETEMP/child-output/<test>/."""
        capture_dir = _basetemp_dir() / "child-output" / self.name
        capture_dir.mkdir(parents=True, exist_ok=True)
        self.count += 1
        path = capture_dir / f"{self.count:03d}-{pid_hint}-{stream}.txt"
        self.files.append(path)
        return path


_basetemp: Path | None = None
_current: _TestOutputs | None = None
_popen_init = subprocess.Popen.__init__
_POPEN_SIGNATURE = inspect.signature(_popen_init)


def _basetemp_dir() -> Path:
    """The session's basetemp (known once the session fixture below is set up, which is
    before the first test's other fixtures)."""
    assert _basetemp is not None, "the child-output guard is not set up"
    return _basetemp


@pytest.fixture(scope="session", autouse=True)
def _child_output_guard(tmp_path_factory: pytest.TempPathFactory):
    """Route every child process's output to the current test's record (see the module
    docstring) for the whole session; Popen is as it was afterwards."""
    global _basetemp
    _basetemp = tmp_path_factory.getbasetemp()
    subprocess.Popen.__init__ = _guarded_popen_init
    try:
        yield
    finally:
        subprocess.Popen.__init__ = _popen_init


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_setup(item: pytest.Item):
    """The test is current from before its fixtures (of any scope) are set up."""
    global _current
    # the first test runs before the session fixture: everything in the basetemp is its own
    before = set(os.listdir(_basetemp)) if _basetemp is not None else set()
    _current = _TestOutputs(re.sub(r"[^\w.-]+", "_", item.nodeid)[-120:], before)
    return (yield)


@pytest.hookimpl(wrapper=True, trylast=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None):
    """After every fixture of the test has ended (and its processes with it): fail the
    teardown if any of its processes printed a traceback."""
    global _current
    try:
        result = yield
    finally:
        outputs, _current = _current, None
    if outputs is None or item.get_closest_marker("allow_traceback") is not None:
        return result
    found = _tracebacks(outputs)
    if found:
        pytest.fail(
            "a process of this test printed a Python traceback (a test that means it: "
            "@pytest.mark.allow_traceback(reason=...)):\n" + "\n".join(found),
            pytrace=False,
        )
    return result


# -- the tee -----------------------------------------------------------------------------------
def _guarded_popen_init(self: subprocess.Popen, *args: Any, **kwargs: Any) -> None:
    """Popen.__init__ with the current test's tees put in (see the module docstring)."""
    outputs = _current
    if outputs is None:
        _popen_init(self, *args, **kwargs)
        return
    call = dict(_POPEN_SIGNATURE.bind(self, *args, **kwargs).arguments)
    call.pop("self")
    teed: dict[str, Any] = {}  # stream name: what the test asked for (None or PIPE)
    opened: list[IO[bytes]] = []
    for stream in ("stdout", "stderr"):
        target = call.get(stream)
        if target is None or target == subprocess.PIPE:
            teed[stream] = target
            call[stream] = subprocess.PIPE
        elif target == subprocess.DEVNULL and _carries_stderr(stream, call):
            sink = outputs.new_file("devnull", stream).open("ab")
            opened.append(sink)
            call[stream] = sink
        elif (path := _file_path(target)) is not None:
            outputs.files.append(path)
    try:
        _popen_init(self, **call)
    finally:
        for sink in opened:
            sink.close()
    for stream, asked in teed.items():
        source = getattr(self, stream)
        copy = outputs.new_file(str(self.pid), stream)
        if asked is None:
            forward_fd = os.dup(1 if stream == "stdout" else 2)
            setattr(self, stream, None)
        else:
            read_fd, forward_fd = os.pipe()
            setattr(self, stream, _like(source, read_fd))
        tee = threading.Thread(target=_tee, args=(source, copy, forward_fd), daemon=True,
                               name=f"tee-{self.pid}-{stream}")  # fmt: skip
        tee.start()
        outputs.tees.append(tee)


def _carries_stderr(stream: str, call: dict[str, Any]) -> bool:
    """Whether this stream gets the child's stderr (stdout does with stderr=STDOUT)."""
    return stream == "stderr" or call.get("stderr") == subprocess.STDOUT


def _file_path(target: Any) -> Path | None:
    """The regular file a stdout/stderr argument (file object or descriptor) points at."""
    try:
        fd = target if isinstance(target, int) else target.fileno()
        path = Path(os.readlink(f"/proc/self/fd/{fd}"))
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return None
    return path if path.is_file() else None


def _like(original: IO, read_fd: int) -> IO:
    """A reader of ``read_fd`` that behaves as Popen's own pipe ``original`` (text or bytes,
    its encoding and errors)."""
    raw = open(read_fd, "rb")  # noqa: SIM115 (the test's, closed by Popen or the test)
    if isinstance(original, io.TextIOWrapper):
        return io.TextIOWrapper(raw, encoding=original.encoding, errors=original.errors)
    return raw


def _tee(source: IO, copy_path: Path, forward_fd: int) -> None:
    """Copy ``source`` (the child's end) into ``copy_path`` and on to ``forward_fd`` until
    the child (and every process that inherited the stream) has closed it. Forwarding ends
    quietly when the reader went away (the copy goes on)."""
    fd = source.fileno()
    forwarding = True
    with copy_path.open("ab", buffering=0) as copy:
        try:
            while chunk := os.read(fd, 65536):
                copy.write(chunk)
                while forwarding and chunk:
                    try:
                        chunk = chunk[os.write(forward_fd, chunk) :]
                    except OSError:  # the test closed its end of the pipe
                        forwarding = False
        finally:
            source.close()
            os.close(forward_fd)


# -- the scan ----------------------------------------------------------------------------------
def _tracebacks(outputs: _TestOutputs) -> list[str]:
    """Each file holding a traceback, with the traceback's lines (the first one per file)."""
    end = time.monotonic() + TEE_JOIN_WALL_S
    for tee in outputs.tees:
        tee.join(max(0.0, end - time.monotonic()))
    files = dict.fromkeys(p.resolve() for p in outputs.files if p.is_file())
    if _basetemp is not None:
        for entry in sorted(set(os.listdir(_basetemp)) - outputs.temp_before):
            for path in sorted((_basetemp / entry).rglob("*")):
                if path.is_file() and _scanned(path):
                    files[path.resolve()] = None
    found = []
    for path in files:
        data = path.read_bytes()
        if (match := TRACEBACK.search(data)) is not None:
            found.append(f"--- {path}:\n{_shown(data[match.start() :])}")
    return found


def _scanned(path: Path) -> bool:
    return path.suffix in SCANNED_SUFFIXES or "stderr" in path.name.lower()


def _shown(text: bytes) -> str:
    """The traceback at the start of ``text``: its indented lines and the exception line
    after them, shortened to the first and last lines when long."""
    lines = text.decode(errors="replace").splitlines()
    end = 1
    while end < len(lines) and lines[end].startswith((" ", "\t")):
        end += 1
    shown = lines[: end + 1]
    if len(shown) > SHOWN_LINES:
        shown = [*shown[:2], "    ...", *shown[-(SHOWN_LINES - 3) :]]
    return "\n".join(f"    {line}" for line in shown)
