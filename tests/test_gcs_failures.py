"""Every way a mission ends early ends the same way: exit 1, one line, summary.json with
``failure`` naming the cause, and never a traceback. Real processes on 127.0.0.1."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavclient import (
    ROOT,
    TWO_DRONES,
    SitlProcess,
    free_udp_port,
    pids_with_args,
    spawn_args,
    stop_process,
)

SPEEDUP = "10"
QUIET = ["--rerun", "off", "--zenoh", "off"]


@pytest.fixture
def scenario(tmp_path) -> Path:
    path = tmp_path / "two.toml"
    path.write_text(TWO_DRONES)
    return path


def _gcs(tmp_path: Path, scenario: Path, urls: list[str], *extra: str) -> subprocess.Popen:
    args = [a for url in urls for a in ("--vehicle", url)]
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", *args, "--scenario", str(scenario),
         "--speedup", SPEEDUP, "--out", str(tmp_path / "out"), *QUIET, *extra],
        cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip


def _sitls(tmp_path: Path, scenario: Path, params: dict | None = None, extra=()) -> list:
    """One sitl per start position of ``scenario``, with ``params`` in its params file."""
    sitls = []
    for i, spawn in enumerate(spawn_args(scenario, 2)):
        if params:
            (tmp_path / f"params-{i + 1}.json").write_text(json.dumps(params))
        sitls.append(SitlProcess(tmp_path, sysid=i + 1, speedup=float(SPEEDUP), extra=[
            "--scenario", str(scenario), spawn, *extra]))  # fmt: skip
    return sitls


def _wait_for(proc: subprocess.Popen, needle: str, timeout_s: float = 120.0) -> str:
    """Read the process's stderr up to the line holding ``needle``; returns what was read."""
    seen = []
    end = time.monotonic() + timeout_s
    for line in proc.stderr:
        seen.append(line)
        if needle in line or time.monotonic() > end:
            break
    text = "".join(seen)
    assert needle in text, text[-3000:]
    return text


def _finish(proc: subprocess.Popen, timeout_s: float = 180.0) -> str:
    _, err = proc.communicate(timeout=timeout_s)
    return err


def _assert_failed(proc: subprocess.Popen, stderr: str, out: Path, needle: str, cmd="gcs") -> dict:
    """Exit 1, exactly one 'mission failed' line (the last), no traceback, and a summary
    whose failure holds ``needle``; returns the summary."""
    assert proc.returncode == 1, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    lines = [ln for ln in stderr.splitlines() if ln.startswith(f"plumefleet {cmd}:")]
    assert len(lines) == 1, stderr[-3000:]
    assert lines[0].startswith(f"plumefleet {cmd}: mission failed: ") and needle in lines[0]
    summary = json.loads((out / "summary.json").read_text())
    assert needle in summary["failure"], summary["failure"]
    assert summary["converged"] is False
    assert lines[0] == f"plumefleet {cmd}: mission failed: {summary['failure']}"
    return summary


class _Fakes:
    def __init__(self, tmp_path: Path, *args_per_vehicle: list[str]) -> None:
        self.procs = []
        self.ports = []
        for sysid, args in enumerate(args_per_vehicle, start=1):
            port = free_udp_port()
            self.ports.append(port)
            self.procs.append(subprocess.Popen(
                [sys.executable, str(ROOT / "tests" / "fake_vehicle.py"), "--port", str(port),
                 "--sysid", str(sysid), *args], stdout=subprocess.PIPE, text=True))  # fmt: skip

    @property
    def urls(self) -> list[str]:
        return [f"udpout:127.0.0.1:{p}" for p in self.ports]

    def close(self) -> list[str]:
        """Stop them; returns each one's stdout."""
        outs = []
        for proc in self.procs:
            stop_process(proc)
            outs.append(proc.stdout.read())
        return outs


def test_a_needed_stream_refused_is_an_error_and_an_optional_one_a_warning(tmp_path, scenario):
    refuse = ["--refuse", "LOCAL_POSITION_NED", "--refuse", "ATTITUDE"]
    fakes = _Fakes(tmp_path, refuse, refuse)
    try:
        gcs = _gcs(tmp_path, scenario, fakes.urls, "--sensor", "model")
        err = _finish(gcs, 90)
    finally:
        stop_process(gcs)
        asked = fakes.close()
    needle = ("fewer than 2 vehicles left after configure: vehicle 1: stream "
              "LOCAL_POSITION_NED refused: No ap_message for mavlink id (32)")  # fmt: skip
    summary = _assert_failed(gcs, err, tmp_path / "out", needle)
    assert "vehicle 2: stream LOCAL_POSITION_NED refused" in summary["failure"]
    for sysid in (1, 2):
        assert (f"-- vehicle {sysid}: optional stream ATTITUDE (for the view) refused: "
                "No ap_message for mavlink id (30)") in err  # fmt: skip
    for out in asked:  # --sensor model: no gas stream asked for
        ids = {int(line.split()[1]) for line in out.splitlines()}
        assert 32 in ids and 30 in ids and 251 not in ids


def test_a_late_origin_is_waited_for_and_a_reason_is_never_a_stale_statustext(tmp_path, scenario):
    fakes = _Fakes(tmp_path, ["--origin-after", "2", "--refuse", "ATTITUDE"],
                   ["--origin-after", "3", "--refuse", "ATTITUDE"],
                   ["--origin-after", "-1"])  # fmt: skip
    try:
        gcs = _gcs(tmp_path, scenario, fakes.urls, "--sensor", "model")
        err = _finish(gcs, 120)
    finally:
        stop_process(gcs)
        fakes.close()
    # vehicle 3 never sets its origin: dropped after the deadline; 1 and 2 get theirs late
    assert "vehicle 3: no GPS_GLOBAL_ORIGIN within 120 sim s (origin not set; request accepted)" \
        in err  # fmt: skip
    assert "vehicle 1: parameter FS_GCS_TIMEOUT not set (no answer): its GCS failsafe is not " \
        "known; flown without it" in err  # fmt: skip
    # GUIDED is refused with no STATUSTEXT: the reason is the result, not the old stream text
    _assert_failed(gcs, err, tmp_path / "out", "fewer than 2 vehicles left after GUIDED: "
                   "vehicle 1: mode GUIDED refused: MAV_RESULT_UNSUPPORTED; vehicle 2: mode "
                   "GUIDED refused: MAV_RESULT_UNSUPPORTED")  # fmt: skip


def _fly_sitls(tmp_path: Path, scenario: Path, params: dict, timeout_s: float):
    """The GCS flying sitl vehicles that boot with ``params``, to its end; (gcs, stderr)."""
    sitls = _sitls(tmp_path, scenario, params)
    try:
        gcs = _gcs(tmp_path, scenario, [f"udpout:127.0.0.1:{s.port}" for s in sitls])
        return gcs, _finish(gcs, timeout_s)
    finally:
        stop_process(gcs)
        for s in sitls:
            s.close()


def test_arming_that_never_succeeds_times_out(tmp_path, scenario):
    gcs, err = _fly_sitls(tmp_path, scenario, {"BATT_CRT_MAH": 5000}, 180)  # >= BATT_CAPACITY
    assert "not armed yet (Arm: Battery 1 below minimum arming capacity); retry in" in err
    _assert_failed(gcs, err, tmp_path / "out", "fewer than 2 vehicles left after arming: "
                   "vehicle 1: not armed within 120 sim s: Arm: Battery 1 below minimum "
                   "arming capacity")  # fmt: skip


def test_a_refused_take_off_fails_the_mission(tmp_path, scenario):
    gcs, err = _fly_sitls(tmp_path, scenario, {"FENCE_ALT_MAX": 10.0}, 120)  # starts 12-25 m up
    _assert_failed(gcs, err, tmp_path / "out", "fewer than 2 vehicles left after take-off: "
                   "vehicle 1: takeoff refused: Takeoff: altitude above FENCE_ALT_MAX")  # fmt: skip


def _mid_search(tmp_path: Path, scenario: Path, interrupt, *gcs_args: str):
    """Fly the scenario's sitls until iteration 3, call ``interrupt(gcs, sitls)``, and return
    the GCS process and its stderr once it has ended; every process is stopped after."""
    sitls = _sitls(tmp_path, scenario)
    gcs = None
    try:
        gcs = _gcs(tmp_path, scenario, [f"udpout:127.0.0.1:{s.port}" for s in sitls], *gcs_args)
        _wait_for(gcs, "iteration    3/", 180)
        interrupt(gcs, sitls)
        return gcs, _finish(gcs, 60)
    finally:
        if gcs is not None:
            stop_process(gcs)
        for s in sitls:
            s.close()


def _kill_all(_gcs, sitls) -> None:
    for s in sitls:
        os.kill(s.proc.pid, signal.SIGKILL)


def test_all_vehicles_lost_mid_search(tmp_path, scenario):
    gcs, err = _mid_search(tmp_path, scenario, _kill_all)
    summary = _assert_failed(gcs, err, tmp_path / "out", "no heartbeat for")
    assert summary["failure"].startswith(("all vehicles lost", "fewer than 2 vehicles remain"))
    assert summary["iterations"] >= 3
    assert sum(v["lost"] for v in summary["vehicles"].values()) >= 1


def test_ctrl_c_writes_the_summary_and_exits_1(tmp_path, scenario):
    gcs, err = _mid_search(tmp_path, scenario, lambda gcs, _sitls: gcs.send_signal(signal.SIGINT),
                           "--sensor", "model")  # fmt: skip
    summary = _assert_failed(gcs, err, tmp_path / "out", "interrupted (SIGINT)")
    assert summary["iterations"] >= 3 and summary["sensor"] == "model"
    assert (tmp_path / "out" / "samples.csv").read_text().count("\n") > 3


def _run(scenario: Path, out: Path) -> subprocess.Popen:
    """``plumefleet run`` with two drones of ``scenario``, its stderr and stdout piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", "--drones", "2", "--scenario", str(scenario),
         "--speedup", SPEEDUP, "--out", str(out), *QUIET],
        cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip


def test_sigterm_to_run_writes_the_summary_stops_its_vehicles_and_exits_1(tmp_path, scenario):
    out = tmp_path / "out"
    run = _run(scenario, out)
    try:
        _wait_for(run, "iteration    2/", 180)
        assert len(pids_with_args("sitl", str(out))) == 2
        run.send_signal(signal.SIGTERM)
        err = _finish(run, 60)
    finally:
        stop_process(run)
    _assert_failed(run, err, out, "interrupted (SIGTERM)", cmd="run")
    time.sleep(0.5)
    assert pids_with_args("sitl", str(out)) == []


def test_no_gas_readings_from_any_vehicle_fails_with_a_hint(tmp_path, scenario):
    sitls = _sitls(tmp_path, scenario, extra=["--stock-arducopter"])  # no gas sensor at all
    try:
        gcs = _gcs(tmp_path, scenario, [f"udpout:127.0.0.1:{s.port}" for s in sitls],
                   "--sensor", "vehicle")  # fmt: skip
        err = _finish(gcs, 120)
    finally:
        stop_process(gcs)
        for s in sitls:
            s.close()
    assert (
        "vehicle 1: optional stream NAMED_VALUE_FLOAT (gas readings (--sensor vehicle); a "
        "Lua script sends them unasked) refused: No ap_message for mavlink id (251)"
    ) in err
    assert "vehicle 2: no NAMED_VALUE_FLOAT 'PLUME' within 20 sim s" in err
    _assert_failed(gcs, err, tmp_path / "out", "no vehicle sent a NAMED_VALUE_FLOAT named "
                   "'PLUME' within 20 sim s; for vehicles without a gas sensor use --sensor "
                   "model")  # fmt: skip


@pytest.mark.parametrize("delay_s", [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2])
def test_ctrl_c_while_run_starts_its_vehicles_still_leaves_a_summary(tmp_path, scenario, delay_s):
    # ``delay_s`` after the vehicles appear: while the ground station imports and opens its
    # outputs. A KeyboardInterrupt raised in there could land inside a dataclass's exec and
    # CPython 3.11 then ended the process by SIGINT (-2) after the summary: 1 try in 12.
    out = tmp_path / "out"
    run = _run(scenario, out)
    try:
        end = time.monotonic() + 60
        while len(pids_with_args("sitl", str(out))) < 2 and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(delay_s)
        run.send_signal(signal.SIGINT)  # within run's start-up, or just after
        err = _finish(run, 60)
    finally:
        stop_process(run)
    _assert_failed(run, err, out, "interrupted", cmd="run")
    time.sleep(0.5)
    assert pids_with_args("sitl", str(out)) == []


def test_a_scenario_with_fewer_than_two_starts_and_no_drone_count_is_one_line_and_exit_2(tmp_path):
    scenario = tmp_path / "noisy.toml"
    scenario.write_text("[sensor]\nnoise_rel = 0.01\n")  # no [fleet] start_ned rows
    result = subprocess.run([sys.executable, "-m", "gcs.cli", "run", "--scenario", str(scenario),
                             "--out", str(tmp_path / "out")], cwd=ROOT, capture_output=True,
                            text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "swarm needs 2" in result.stderr
    assert "--drones N" in result.stderr
    assert pids_with_args("sitl", str(tmp_path)) == []  # nothing was started


@pytest.mark.parametrize("name", ["", "ELEVENCHARS", "TWO WORDS"])
def test_a_bad_gas_name_is_one_line_and_exit_2(tmp_path, name):
    for cmd in (["gcs", "--vehicle", "udpout:127.0.0.1:9"], ["run"]):
        result = subprocess.run([sys.executable, "-m", "gcs.cli", *cmd, "--gas-name", name,
                                 "--out", str(tmp_path)], cwd=ROOT, capture_output=True,
                                text=True, timeout=60)  # fmt: skip
        assert result.returncode == 2
        assert result.stderr.count("\n") == 1 and "is not a NAMED_VALUE_FLOAT name" in result.stderr
