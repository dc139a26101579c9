"""``plumefleet run``'s defaults (issue 20 items 1-2): it flies lockstep unless
``--free-running``, also with ``--zenoh off`` (the clock then on a private loopback session);
two runs side by side and two back to back all start and converge, a taken default bus port
replaced by a free one and printed, while a ``--zenoh`` endpoint given is kept to. Small fast
runs: two drones at ``--speedup max`` (lockstep, so a loaded machine only makes them slower)."""

import json
import re
import socket
import subprocess
import sys
import time

import pytest
from mavclient import ROOT, TWO_DRONES, run_plumefleet, stop_process

from gcs.live import run_endpoints as run_endpoints_module
from gcs.live.run_endpoints import run_endpoints
from gcs.live.zenoh_session import BusError
from protocol.bus import DEFAULT_ENDPOINT

BUS_LINE = re.compile(r"^-- bus: plumefleet/default/\*\* on (tcp/127\.0\.0\.1:\d+)(.*)$", re.M)
RUN_WALL_S = 600  # generous: two runs share the machine's two cores with whatever else runs


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(TWO_DRONES)
    return path


def _run_cmd(scenario, out, *extra: str) -> list[str]:
    """``plumefleet run`` of the two-drone scenario, no Rerun, the bus left at its default."""
    return [sys.executable, "-m", "gcs.cli", "run", "--drones", "2", "--scenario", str(scenario),
            "--rerun", "off", "--out", str(out), *extra]  # fmt: skip


def _fly(scenario, out, *extra: str) -> subprocess.CompletedProcess:
    """:func:`_run_cmd` run to its end."""
    return subprocess.run(_run_cmd(scenario, out, *extra), cwd=ROOT, capture_output=True,
                          text=True, timeout=RUN_WALL_S)  # fmt: skip


def _summary(out) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_run_flies_lockstep_by_default_and_free_running_when_told(tmp_path, scenario):
    lockstep = _fly(scenario, tmp_path / "a", "--speedup", "max", "--zenoh", "off")
    assert lockstep.returncode == 0, lockstep.stderr[-3000:]
    summary = _summary(tmp_path / "a")
    assert summary["converged"] and summary["clock"]["lockstep"] is True
    assert summary["clock"]["drops"] == 0 and summary["clock"]["rounds"] > 0
    # --zenoh off: no bus, the clock on a session of its own on a loopback port
    assert "-- bus:" not in lockstep.stderr
    assert re.search(r"^-- clock: lockstep, as fast as the vehicles go, over a zenoh session "
                     r"of its own on tcp/127\.0\.0\.1:\d+ \(--zenoh off\)$", lockstep.stderr,
                     re.M), lockstep.stderr  # fmt: skip
    free = _fly(scenario, tmp_path / "b", "--free-running", "--speedup", "10", "--zenoh", "off")
    assert free.returncode == 0, free.stderr[-3000:]
    assert _summary(tmp_path / "b")["clock"] == {"lockstep": False, "speedup_asked": 10.0}
    assert "-- clock: free-running, the vehicles' own at 10x" in free.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--free-running", "--speedup", "max"], "--speedup max needs the lockstep clock"),
        (["--free-running", "--lockstep"], "not allowed with argument"),
        (["--resume", "out"], "unrecognized arguments: --resume"),  # gcs's, free-running
    ],
)
def test_clock_arguments_that_cannot_work_are_one_line_and_exit_2(tmp_path, args, needle):
    result = run_plumefleet("run", *args, "--rerun", "off", "--zenoh", "off", "--out",
                            str(tmp_path), timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert needle in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_two_runs_side_by_side_each_take_their_own_bus_and_converge(tmp_path, scenario):
    runs = [subprocess.Popen(_run_cmd(scenario, tmp_path / name, "--speedup", "max"), cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for name in ("a", "b")]  # fmt: skip
    try:
        done = [run.communicate(timeout=RUN_WALL_S) for run in runs]
    finally:
        for run in runs:
            stop_process(run)
    endpoints = []
    for run, (_, err) in zip(runs, done, strict=True):
        assert run.returncode == 0, err[-3000:]
        found = BUS_LINE.findall(err)
        assert len(found) == 1, err[-3000:]
        endpoint, note = found[0]
        # the default, or a free port with the taken default named
        assert endpoint == DEFAULT_ENDPOINT or note == f" ({DEFAULT_ENDPOINT} is taken)", err
        endpoints.append(endpoint)
    assert endpoints[0] != endpoints[1]
    for name in ("a", "b"):
        summary = _summary(tmp_path / name)
        assert summary["converged"] and summary["clock"]["lockstep"] is True
        assert summary["clock"]["drops"] == 0  # each barrier heard only its own two vehicles
        assert set(summary["vehicles"]) == {"1", "2"}


def test_a_lockstep_run_right_after_a_lockstep_run_starts_and_converges(tmp_path, scenario):
    # the first run's bus connections may linger in TIME_WAIT on its port: the second takes
    # another when that port is the default
    for name in ("first", "second"):
        result = _fly(scenario, tmp_path / name, "--speedup", "max")
        assert result.returncode == 0, result.stderr[-3000:]
        assert len(BUS_LINE.findall(result.stderr)) == 1, result.stderr[-3000:]
        assert _summary(tmp_path / name)["clock"]["lockstep"] is True


def _port_in_time_wait() -> int:
    """A loopback port whose listener accepted a connection and closed first: the port sits
    in TIME_WAIT (for a minute) and cannot be bound without SO_REUSEADDR."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        client = socket.create_connection(("127.0.0.1", port))
        accepted, _ = listener.accept()
        accepted.close()  # the server side closes first: its end goes to TIME_WAIT
        time.sleep(0.05)
        client.close()
    return port


def test_a_taken_default_port_is_replaced_and_a_given_one_is_kept_to(monkeypatch):
    port = _port_in_time_wait()
    given = f"tcp/127.0.0.1:{port}"
    with pytest.raises(BusError, match="the port is taken"):
        run_endpoints(given, lockstep=True)
    # the same port as the default: run_endpoints's fallback is the default's alone
    monkeypatch.setattr(run_endpoints_module, "DEFAULT_ENDPOINT", given)
    ends = run_endpoints(None, lockstep=True)
    try:
        assert ends.replaced == given
        assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", ends.bus) and ends.bus != given
        assert ends.clock == ends.bus and not ends.private_clock  # the clock rides the bus
        with pytest.raises(OSError):  # listened on from before any vehicle starts
            socket.create_server(("127.0.0.1", int(ends.bus.rsplit(":", 1)[1])))
    finally:
        ends.close()


@pytest.mark.parametrize("zenoh_arg", ["off", "CONFIG"])
def test_the_clock_has_a_private_loopback_session_without_a_joinable_bus(tmp_path, zenoh_arg):
    if zenoh_arg == "CONFIG":  # a config file of the user's: its listening side is the GCS's
        zenoh_arg = str(tmp_path / "gcs.json5")
        (tmp_path / "gcs.json5").write_text("{ mode: 'peer', listen: { endpoints: [] } }")
    ends = run_endpoints(zenoh_arg, lockstep=True)
    try:
        assert ends.bus == zenoh_arg and ends.private_clock
        assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", ends.clock)
        with pytest.raises(OSError):  # the clock's session listens there
            socket.create_server(("127.0.0.1", int(ends.clock.rsplit(":", 1)[1])))
    finally:
        ends.close()
    free = run_endpoints(zenoh_arg, lockstep=False)
    free.close()
    assert free.clock is None and not free.private_clock  # free-running: no clock
