"""Lockstep (issue 10 items 1-3, issue 20 item 3): ``plumefleet run --speedup max``
(lockstep, run's default) with real sitl processes, MAVLink on 127.0.0.1 and the clock over
zenoh. Two runs with one seed give the same samples.csv byte for byte and the same
summary.json but for its wall-clock figures, the second with every round a single step and
the vehicles' physics in Python alone (PLUMEFLEET_NATIVE=0: neither merged rounds nor the
compiled batch may change a bit); a bus subscriber sees every vehicle answer every round at
exactly the round's end; a vehicle killed in flight leaves the barrier and is judged lost in
sim time; the barrier waits out a chain of wake-ups that never touch the clock before it
grants the next round."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
import zenoh
from mavclient import ROOT, pids_with_args, run_plumefleet, stop_process

from gcs.flight.link_watch import HEARTBEAT_PERIOD_SIM_S, LOST_AFTER_HEARTBEATS
from gcs.launcher import START_WATCH_WALL_S, free_tcp_port
from protocol.bus import decode, joiner_config

CONTROL_PERIOD_S = 1.0 / 500.0  # the vehicle's controller (sitl/control/gains.py rate_hz)
THREE = """
[fleet]
start_ned = [[1.0, 15.0, -20.0], [1.0, -12.0, -12.0], [1.0, 5.0, -30.0]]
[search]
min_ned = [1.0, -30.0, -40.0]
max_ned = [1.0, 30.0, -5.0]
[sensor]
noise_rel = 0.01
[pso]
max_iterations = {iterations}
[convergence]
min_iterations = {min_iterations}
[mission]
final_action = "{final_action}"
"""
ITERATION = re.compile(r"iteration +(\d+)/\d+")
# summary.json keys that measure wall time and so differ between two identical runs
WALL_KEYS = {
    "wall_time_s",
    "sim_wall_ratio",
    "heartbeat_gap_max_wall_s",
    "gcs_loop_stall_max_ms",
    "gcs_loop_stall_p99_ms",
}
CLOCK_WALL_KEYS = {"round_wall_ms"}
CLOCK_SCHEDULE_KEYS = {"rounds"}  # grants: fewer when steps merge, the steps are the same
# ``plumefleet ARGS`` with every lockstep round one step (gcs/link/lockstep.py MERGE_MAX_S)
SINGLE_STEPS = "import sys, gcs.link.lockstep as m; m.MERGE_MAX_S = 0.0; import gcs.cli as c; "
VEHICLE_CLOCK_WALL_KEYS = {"sim_wall_ratio"}


def _scenario(tmp_path, iterations: int, final_action: str = "land", min_iterations: int = 10):
    path = tmp_path / "three.toml"
    path.write_text(THREE.format(iterations=iterations, final_action=final_action,
                                 min_iterations=min_iterations))  # fmt: skip
    return path


def _run_args(scenario, out, bus: str | None = None, speedup: str = "max") -> list[str]:
    """``run --speedup SPEEDUP`` (lockstep: the default) of three drones on ``bus`` (default:
    a free port)."""
    bus = bus or f"tcp/127.0.0.1:{free_tcp_port()}"
    return ["run", "--speedup", speedup, "--drones", "3", "--seed", "7",
            "--scenario", str(scenario), "--rerun", "off", "--zenoh", bus,
            "--out", str(out)]  # fmt: skip


class ClockWatcher:
    """Subscribes to ``plumefleet/default/clock/**`` on ``bus``: every grant and answer."""

    def __init__(self, bus: str):
        conf = zenoh.Config()
        for key, value in joiner_config(bus).items():
            conf.insert_json5(key, value)
        end = time.monotonic() + 60
        while True:
            try:
                self.session = zenoh.open(conf)
                break
            except zenoh.ZError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.05)
        self.grants: dict[int, dict] = {}
        self.readies: list[dict] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber("plumefleet/default/clock/**", self._on)

    def _on(self, sample):
        msg = decode(str(sample.key_expr), sample.payload.to_bytes())
        with self.lock:
            if msg.kind == "grant":
                self.grants[msg.payload["seq"]] = msg.payload
            else:
                self.readies.append(msg.payload)

    def close(self):
        self.sub.undeclare()
        self.session.close()


def _comparable(summary: dict) -> dict:
    """The summary without its wall-clock figures (the phases' wall stamps too), and
    ``link_decode`` without the vehicle URLs that key it (the launcher's free ports differ
    between runs)."""
    out = {k: v for k, v in summary.items() if k not in WALL_KEYS}
    out["phases"] = [{k: v for k, v in phase.items() if k != "wall_unix_s"}
                     for phase in summary.get("phases", [])]  # fmt: skip
    if "link_decode" in out:
        out["link_decode"] = list(out["link_decode"].values())
    out["clock"] = {k: v for k, v in summary["clock"].items()
                    if k not in CLOCK_WALL_KEYS | CLOCK_SCHEDULE_KEYS}  # fmt: skip
    out["vehicles"] = {
        sysid: {**{k: x for k, x in v.items() if k not in WALL_KEYS},
                "clock": {k: x for k, x in v["clock"].items()
                          if k not in VEHICLE_CLOCK_WALL_KEYS}}
        for sysid, v in summary["vehicles"].items()
    }  # fmt: skip
    return out


def test_two_lockstep_runs_repeat_exactly_and_no_vehicle_runs_ahead(tmp_path):
    scenario = _scenario(tmp_path, iterations=8)
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"
    cmd = [sys.executable, "-m", "gcs.cli", *_run_args(scenario, tmp_path / "a", bus)]
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)  # fmt: skip
    try:
        watcher = ClockWatcher(bus)  # a client of the ground station's bus once it is up
        try:
            _, err = run.communicate(timeout=400)
        finally:
            watcher.close()
    finally:
        stop_process(run)
    single = SINGLE_STEPS + f"sys.exit(c.main({_run_args(scenario, tmp_path / 'b')!r}))"
    python_only = {**os.environ, "PLUMEFLEET_NATIVE": "0"}  # no compiled batch (sitl/_flight.c)
    second = subprocess.run([sys.executable, "-c", single], cwd=ROOT, capture_output=True,
                            text=True, timeout=400, env=python_only)  # fmt: skip
    assert run.returncode in (0, 1), err[-2000:]
    assert second.returncode == run.returncode, second.stderr[-2000:]
    a = json.loads((tmp_path / "a" / "summary.json").read_text())
    b = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert a["failure"] is None, a["failure"]
    assert a["iterations"] == 8 or a["converged"]
    samples = (tmp_path / "a" / "samples.csv").read_bytes()
    assert samples.count(b"\n") > 100  # three drones' readings over the search
    for run_dir, physics in (("a", "(compiled batch)"), ("b", "(Python)")):
        log = (tmp_path / run_dir / "logs" / "sitl-1.log").read_text()
        assert physics in log.splitlines()[0], log[:300]
    assert samples == (tmp_path / "b" / "samples.csv").read_bytes()
    assert _comparable(a) == _comparable(b)
    assert a["wall_time_s"] > 0 and a["sim_wall_ratio"] > 0  # measured, not assumed
    clock = a["clock"]
    assert clock["lockstep"] and clock["drops"] == 0 and clock["lost_messages"] == 0
    steps = a["sim_time_s"] / clock["step_s"]
    assert clock["early_wakes"] == 0
    assert clock["rounds"] < steps / 2  # most rounds merge steps ...
    assert b["clock"]["rounds"] == pytest.approx(steps, abs=1)  # ... none in the single run
    assert clock["skew_max_s"] <= CONTROL_PERIOD_S

    # what an outside subscriber saw: each answer at exactly its round's end, none ahead
    grants, readies = watcher.grants, [r for r in watcher.readies if r["seq"] is not None]
    assert len(grants) > 300 and len(readies) > 900, (len(grants), len(readies))
    by_seq: dict[int, list[float]] = {}
    for r in readies:
        grant = grants.get(r["seq"])
        if grant is not None:
            assert r["t_s"] == pytest.approx(grant["until_s"], abs=1e-9)
            steps = (grant["until_s"] - grant["from_s"]) / grant["step_s"]
            assert len(r["marks"]) == round(steps) - 1  # its sent after each step but the last
            assert r["marks"] == sorted(r["marks"]) and all(m <= r["sent"] for m in r["marks"])
            by_seq.setdefault(r["seq"], []).append(r["t_s"])
    full = [ts for ts in by_seq.values() if len(ts) == 3]
    assert len(full) > 300
    assert max(max(ts) - min(ts) for ts in full) <= CONTROL_PERIOD_S
    steps = [(g["until_s"] - g["from_s"]) / clock["step_s"] for g in grants.values()]
    assert all(g["step_s"] == clock["step_s"] for g in grants.values())
    assert all(n == pytest.approx(round(n), abs=1e-6) and round(n) >= 1 for n in steps)
    assert max(steps) > 1.5  # some rounds merged steps
    seqs = sorted(grants)
    assert seqs == list(range(seqs[0], seqs[-1] + 1))  # no round skipped


def test_a_vehicle_killed_in_lockstep_leaves_the_barrier_and_is_lost_in_sim_time(tmp_path):
    # long enough that the kill (after the launcher's start-up watch) comes mid-search: paced
    # at 10x, so a fast machine does not finish the search before the watch ends
    scenario = _scenario(tmp_path, iterations=100, final_action="hold", min_iterations=100)
    out = tmp_path / "out"
    bus = f"tcp/127.0.0.1:{free_tcp_port()}"
    args = _run_args(scenario, out, bus, speedup="10")
    run = subprocess.Popen([sys.executable, "-m", "gcs.cli", *args], cwd=ROOT,
                           stderr=subprocess.PIPE, text=True)  # fmt: skip
    # a vehicle that exits within the launcher's start-up watch (from about when the mission
    # starts connecting) is a launch failure, not a loss: kill it after that
    watch_end = math.inf
    try:
        end = time.monotonic() + 300
        seen = []
        for line in run.stderr:
            seen.append(line)
            if "mission: connect" in line:
                watch_end = time.monotonic() + START_WATCH_WALL_S + 1.0
            match = ITERATION.search(line)
            if (match and int(match[1]) >= 4) or time.monotonic() > end:
                break
        time.sleep(max(0.0, watch_end - time.monotonic()))
        pids = pids_with_args("-m\x00sitl\x00--sysid\x003\x00", str(out))
        assert len(pids) == 1, pids
        os.kill(pids[0], signal.SIGKILL)
        seen.append(run.stderr.read())
        assert run.wait(timeout=300) in (0, 1), "".join(seen)[-3000:]
    finally:
        stop_process(run)
    assert (out / "summary.json").exists(), "".join(seen)[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None, summary["failure"]
    assert summary["clock"]["drops"] == 1
    lost = summary["vehicles"]["3"]
    assert lost["lost"] >= 1 and not lost["in_swarm"]
    rows = [row.split(",") for row in (out / "samples.csv").read_text().splitlines()[1:]]
    last_t = max(float(row[0]) for row in rows if row[1] == "3")
    # lockstep: while the barrier waits for the dead vehicle sim time stands still, so the
    # loss window is exact sim time whatever the machine's load
    delay = lost["lost_at_s"][0] - last_t
    assert delay >= LOST_AFTER_HEARTBEATS * HEARTBEAT_PERIOD_SIM_S - 1.0
    assert delay <= 3 * HEARTBEAT_PERIOD_SIM_S + 0.5
    for sysid in ("1", "2"):
        assert summary["vehicles"][sysid]["lost"] == 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--speedup", "max", "--zenoh", "off"], "--speedup max needs --lockstep"),
        (["--lockstep", "--zenoh", "off"], "--lockstep runs its clock over the zenoh bus"),
    ],
)
def test_gcs_lockstep_arguments_that_cannot_work_are_one_line_and_exit_2(tmp_path, args, needle):
    # gcs is free-running unless --lockstep, and its own vehicles must be told the bus; run's
    # clock arguments: tests/test_run_defaults.py
    result = run_plumefleet("gcs", "--vehicle", "udpout:127.0.0.1:9", *args, "--rerun", "off",
                            "--out", str(tmp_path), timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert needle in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_the_barrier_settles_only_when_the_mission_has_nothing_left_to_run():
    """A wake-up that runs through futures, events, ``asyncio.wait`` and ``gather`` (none of
    them the clock's) before anything acts: the barrier's settle (gcs/link/lockstep.py, on
    gcs/link/event_loop.py's counting loop) returns only once the last link has run."""
    import asyncio

    from gcs.link.clock import LockstepClock
    from gcs.link.event_loop import run
    from gcs.link.lockstep import LockstepAuthority, LockstepSettings

    async def scenario() -> list[str]:
        loop = asyncio.get_running_loop()
        authority = LockstepAuthority(LockstepSettings(None, "default"), LockstepClock(), None, 0)
        authority._loop = loop  # what start() checks and keeps, without a bus
        message, ran = loop.create_future(), []
        first, second = asyncio.Event(), asyncio.Event()

        async def hop(name: str, wait, then) -> None:
            await wait()
            ran.append(name)
            then()

        async def waits_on_both() -> None:  # asyncio.wait's own callbacks, then a gather
            await asyncio.wait([asyncio.ensure_future(second.wait())])
            await asyncio.gather(asyncio.sleep(0), asyncio.sleep(0))
            ran.append("last")

        tasks = [asyncio.create_task(hop("a", lambda: message, first.set)),
                 asyncio.create_task(hop("b", first.wait, second.set)),
                 asyncio.create_task(waits_on_both())]  # fmt: skip
        await authority._settle()
        assert ran == []  # all asleep: nothing to run
        message.set_result(None)  # a message delivered: the chain starts
        await authority._settle()
        done = list(ran)
        await asyncio.gather(*tasks)
        return done

    assert run(scenario()) == ["a", "b", "last"]


def test_the_lockstep_clock_needs_the_counting_event_loop():
    import asyncio

    from gcs.link.clock import LockstepClock
    from gcs.link.lockstep import LockstepAuthority, LockstepSettings

    async def start() -> None:
        LockstepAuthority(LockstepSettings(None, "default"), LockstepClock(), None, 0).start()

    with pytest.raises(TypeError, match=r"gcs\.link\.event_loop\.run"):
        asyncio.run(start())


class FakeWall:
    """A monotonic clock the test moves by hand."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_free_running_time_is_the_vehicles_and_a_slow_one_is_seen_behind(monkeypatch):
    from gcs.link import clock as clock_module

    wall = FakeWall()
    monkeypatch.setattr(clock_module.time, "monotonic", wall)
    clock = clock_module.MissionClock(speedup=10.0)
    wall.t += 1.0
    assert clock.now() == pytest.approx(10.0)  # nobody heard yet: speedup x wall
    for sysid in (1, 2, 3):
        clock.observe(sysid, 2.0)  # booted 2 sim s ago: offset 8 s onto the mission's time
    for _ in range(10):  # 1 wall s: vehicles 1 and 2 at 10x, vehicle 3 at 5x
        wall.t += 0.1
        clock.observe(1, 2.0 + 10 * (wall.t - 1001.0))
        clock.observe(2, 2.0 + 10 * (wall.t - 1001.0))
        clock.observe(3, 2.0 + 5 * (wall.t - 1001.0))
    assert clock.now() == pytest.approx(20.0)  # the median: the vehicles that keep up
    assert clock.vehicle_report(3)["max_lag_s"] == pytest.approx(5.0)  # (10 - 5) x 1 wall s
    assert clock.vehicle_report(3)["sim_wall_ratio"] == pytest.approx(5.0)
    assert clock.vehicle_report(1)["max_lag_s"] == pytest.approx(0.0)
    wall.t += 5.0  # vehicles 1 and 2 die; 3 goes on at 5x: the time follows the live one
    clock.observe(3, 2.0 + 5 * (wall.t - 1001.0))
    assert clock.now() == pytest.approx(8.0 + 2.0 + 5 * 6.0)  # its offset + its own clock
    assert clock.sim_wall_ratio() == pytest.approx((40.0 - 10.0) / 6.0, rel=1e-3)


def test_lockstep_clock_wakes_sleepers_in_deadline_order_and_times_out_in_sim_time():
    import asyncio

    from gcs.link.clock import LockstepClock

    async def scenario() -> list[str]:
        clock = LockstepClock()
        woke: list[str] = []

        async def nap(name: str, sim_s: float) -> None:
            assert await clock.sleep(sim_s) == 0.0
            woke.append(f"{name}@{clock.now():g}")

        async def ack() -> None:
            try:
                await clock.wait_for(asyncio.get_running_loop().create_future(), 1.0)
            except TimeoutError:
                woke.append(f"timeout@{clock.now():g}")

        tasks = [asyncio.create_task(c) for c in
                 (nap("a", 0.1), nap("b", 0.05), nap("c", 0.1), ack())]  # fmt: skip
        await asyncio.sleep(0.05)  # wall time passes: nothing wakes
        assert woke == []
        for k in range(1, 61):
            clock.set_time(k * 0.02)
            clock.wake_due()
            for _ in range(5):
                await asyncio.sleep(0)
        await asyncio.gather(*tasks)
        return woke

    assert asyncio.run(scenario()) == ["b@0.06", "a@0.1", "c@0.1", "timeout@1"]


def test_lockstep_clock_names_its_next_deadline_and_its_waits_on_messages():
    """What the barrier merges rounds by: the earliest deadline (an idle task's is none) and
    how many waits on a message are open."""
    import asyncio

    from gcs.link.clock import LockstepClock

    async def scenario() -> None:
        clock = LockstepClock()
        ack = asyncio.get_running_loop().create_future()
        woke: list[str] = []

        async def nap(name: str, sim_s: float, idle: bool = False) -> None:
            await (clock.idle(sim_s) if idle else clock.sleep(sim_s))
            woke.append(f"{name}@{clock.now():g}")

        tasks = [asyncio.create_task(c) for c in (nap("guard", 0.1), nap("view", 0.03, idle=True),
                                                  clock.wait_for(ack, 1.0))]  # fmt: skip
        await asyncio.sleep(0)
        assert clock.open_waits == 1
        assert clock.next_wake_s() == pytest.approx(0.1)  # not the idle 0.03
        clock.set_time(0.12)  # one merged round to the guard's deadline and past the view's
        clock.wake_due()
        await asyncio.sleep(0)
        assert woke == ["view@0.12", "guard@0.12"]  # in deadline order
        assert clock.next_wake_s() == pytest.approx(1.0)  # the acknowledgement's timeout
        ack.set_result(0)
        assert await tasks[2] == 0
        assert clock.open_waits == 0 and clock.next_wake_s() == math.inf

    asyncio.run(scenario())
