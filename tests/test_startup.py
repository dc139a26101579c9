"""``plumefleet run``'s start-up (issue 10 item 7): the start watch ends once every vehicle
has been heard; the vehicles still die with the launcher now that each asks for it itself
(protocol/parent_death.py) instead of in a preexec_fn; a vehicle woken before it boots is
heard at its boot HEARTBEAT. No wall-clock limits: speed is benchmarks/startup.py's."""

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mavclient import ROOT, Gcs, free_udp_port, pids_with_args, stop_process
from test_vehicle_loss import Lines

from gcs.launcher import WATCH_PERIOD_WALL_S, SitlFleet
from gcs.link.clock import MissionClock
from gcs.link.fleet import Fleet
from protocol.parent_death import PARENT_PID_ENV
from protocol.scenario import load_scenario

SPEEDUP = 4.0
WAKE_PERIOD_S = 0.1  # as the ground station heart-beats a vehicle not heard yet


def _start_run(out, drones: int, *clock: str) -> tuple[subprocess.Popen, Lines, dict[int, int]]:
    """``plumefleet run`` of the paper scenario, no live outputs (lockstep, or ``clock``'s
    ``--free-running``), stderr read by a Lines, once the GCS has heard its ``drones``
    vehicles; with their pids. The caller stops the run."""
    run = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", "--drones", str(drones), *clock,
         "--speedup", str(SPEEDUP), "--rerun", "off", "--zenoh", "off", "--out", str(out)],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    lines = Lines(run.stderr)
    try:
        sysids = list(range(1, drones + 1))
        lines.until("-- vehicles: " + ", ".join(map(str, sysids)), timeout_s=120)
        pids = _vehicle_pids(out)
        assert sorted(pids) == sysids, pids
    except BaseException:
        stop_process(run)
        raise
    return run, lines, pids


def _vehicle_pids(out) -> dict[int, int]:
    """sysid -> pid of the live sitl processes writing their logs under ``out``."""
    found = {}
    for pid in pids_with_args("-m\x00sitl\x00", str(out)):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\x00")
        except OSError:  # it has just exited
            continue
        if "--sysid" not in cmd:  # exiting: a zombie's cmdline reads empty
            continue
        found[int(cmd[cmd.index("--sysid") + 1])] = pid
    return found


def test_the_start_watch_ends_once_the_ground_station_has_heard_every_vehicle(tmp_path):
    # however long the watch (here 600 s), a vehicle that dies after every one was heard is
    # no start failure: the flight goes on (the old watch raised "exited at start")
    fleet = SitlFleet("paper", tmp_path, 1.0, 0)
    origin = load_scenario("paper").origin

    async def flight() -> str:
        links = Fleet(MissionClock(1.0), (origin.lat, origin.lon, origin.alt))
        await links.open(fleet.urls())
        fleet.opened(links)
        try:
            await links.wait_for(2, timeout_wall_s=120)
            assert sorted(links.vehicles) == [1, 2]
            fleet.procs[1].kill()
            fleet.procs[1].wait(timeout=30)
            await asyncio.sleep(5 * WATCH_PERIOD_WALL_S)  # a watch still on would see it
            return "flew on"
        finally:
            links.close()

    try:
        fleet.start([(0.0, 0.0, 0.0), (0.0, 5.0, 0.0)])
        assert asyncio.run(fleet.watch_start(flight(), watch_wall_s=600)) == "flew on"
    finally:
        fleet.stop()
    assert fleet.procs[1].returncode == -signal.SIGKILL


def test_a_vehicle_killed_after_it_was_heard_is_the_missions_loss_not_a_start_failure(tmp_path):
    # end to end; the old 5 s watch failed this whenever the vehicles were heard within 5 s
    # of the flight's start (on a quiet machine about 1-2 s; not always on a loaded one)
    # free-running: the loss is judged by heartbeats missing in the vehicles' time (lockstep's
    # barrier first waits for a silent member: tests/test_lockstep.py)
    out = tmp_path / "out"
    run, lines, pids = _start_run(out, 3, "--free-running")
    try:
        os.kill(pids[3], signal.SIGKILL)  # well within the 5 s start watch of old
        # the mission's own handling names it (lost, or its setup step unanswered)
        lines.until("-- vehicle 3", timeout_s=120)
        run.send_signal(signal.SIGINT)  # the other two would fly the whole search
        lines.until("mission: failed", timeout_s=120)
        assert run.wait(timeout=120) == 1
        lines.drain()
    finally:
        stop_process(run)
    text = "".join(lines.text)
    assert "exited at start" not in text, text[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] == "interrupted (SIGINT)", text[-2000:]
    lost = summary["vehicles"]["3"]
    assert lost["in_swarm"] is False and lost["lost"] >= 1, (lost, text[-2000:])


def test_the_vehicles_die_with_the_launcher(tmp_path):
    # lockstep (run's default, here on its private clock session): the vehicles waiting for
    # the clock's next grant stop too
    out = tmp_path / "out"
    run, _lines, _pids = _start_run(out, drones=2)
    try:
        run.kill()  # SIGKILL: the launcher stops nothing itself
        run.wait(timeout=30)
        end = time.monotonic() + 60
        while _vehicle_pids(out) and time.monotonic() < end:
            time.sleep(0.1)
        left = _vehicle_pids(out)
    finally:
        stop_process(run)
        for pid in _vehicle_pids(out).values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    assert not left, f"orphaned vehicles: {left}"
    assert "sysid 1: stopping" in (out / "logs" / "sitl-1.log").read_text()  # SIGTERM, handled


def test_a_vehicle_whose_launcher_died_before_it_asked_stops_at_once(tmp_path):
    # as if the launcher (pid 1 is never our parent) died between spawn and the request
    env = {**os.environ, PARENT_PID_ENV: "1"}
    child = subprocess.run(
        [sys.executable, "-m", "sitl", "--sysid", "1", "--mavlink", "udpin:127.0.0.1:0",
         "--params", str(tmp_path / "p.json")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert child.returncode == -signal.SIGTERM, child.stderr[-2000:]
    assert "up on" not in child.stderr


def test_a_vehicle_woken_before_it_boots_answers_with_its_boot_heartbeat(tmp_path):
    # the launcher's ground station heart-beats each port before its vehicle has bound it; the
    # vehicle binds before its slow imports, so a wake-up is waiting when it boots and its
    # first HEARTBEAT (sim t = 0) reaches the ground station, not the one a sim second later
    port = free_udp_port()
    gcs = Gcs(port)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--sysid", "1", "--mavlink", f"udpin:127.0.0.1:{port}",
         "--params", str(tmp_path / "p.json")],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    latest_boot_ms, heartbeat = 0, None
    try:
        end = time.monotonic() + 60
        next_wake = 0.0
        while heartbeat is None and time.monotonic() < end:
            if time.monotonic() >= next_wake:
                gcs.heartbeat()
                next_wake = time.monotonic() + WAKE_PERIOD_S
            msg = gcs.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                heartbeat = msg
            elif getattr(msg, "time_boot_ms", None) is not None:
                latest_boot_ms = max(latest_boot_ms, msg.time_boot_ms)
    finally:
        gcs.close()
        stop_process(proc)
    assert heartbeat is not None, "no heartbeat within 60 s"
    assert latest_boot_ms < 500, f"first HEARTBEAT after messages stamped {latest_boot_ms} ms"
