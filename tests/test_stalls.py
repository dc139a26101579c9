"""Stalls, end to end (issue 20 item 8): ``plumefleet run`` with the paper scenario's six
drones while the ground station, a vehicle or a bus subscriber is stopped (SIGSTOP, then
SIGCONT) mid-search, or beside busy CPUs and a busy disk. Real processes; every claim is in
sim time and metres, judged by the vehicles' own truth logs (OUT/logs/vehicle-N.tlog, read
with pymavlink and by ``plumefleet separation OUT --json``): no two airborne vehicles ever
within 0.5 m, the failsafe that fires (none, or BRAKE and back to GUIDED, never LAND) as the
mode says, and the mission converged (free-running: or ended cleanly); the harness
(tests/conftest.py) fails any test whose processes printed a traceback. Wall bounds are
generous; the figures each test measured (closest pair, iterations, error, failsafes, wall
and CPU time) are its ``record_property``s:
``pytest tests/test_stalls.py -o junit_family=legacy --junitxml FILE`` lists them.

Lockstep (the default) runs at ``--speedup max``; free-running at small speedups
(FREE_SPEEDUP), yet enough that the stop is more than the FS_GCS_TIMEOUT sim seconds the
vehicles wait before braking.
"""

from __future__ import annotations

import bisect
import contextlib
import itertools
import json
import math
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from mavclient import ROOT, PlumefleetRun, stop_process
from pymavlink import mavutil
from stall_tools import StopWindow, cpu_burners, fsync_writer, process_state, stop_for, stopped

from gcs.launcher import free_tcp_port
from gcs.link.lockstep import DROP_AFTER_WALL_S, MERGE_MAX_S
from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode
from protocol.tlog import TRUTH_COMPONENT_ID

# free-running speedups: a 1 s stop at 6x is 6 sim s of GCS silence, a 3 s one at 4x 12 s,
# both past the FS_GCS_TIMEOUT the GCS sets (5 s); small, because a ground station starved of
# CPU falls behind its vehicles' telemetry (at 8x beside two other runs it lost every ACK of
# its configure and GUIDED commands), and a loop held for 0.8 s (1.25 s) is a failsafe
FREE_SPEEDUP = {1.0: 6.0, 3.0: 4.0}
MID_SEARCH = r"iteration +10/"  # the (first) stall comes at the 10th PSO iteration
SPREADING = r"-- spreading out over separate landing spots"  # the final action's start
MIN_SEPARATION_M = 0.5
GUIDED, BRAKE = CopterMode.GUIDED, CopterMode.BRAKE  # ArduCopter custom_mode numbers
FS_GCS_TIMEOUT_DEFAULT_S = 5.0  # ArduCopter's, when the log holds no PARAM_VALUE of it
SILENCE_MARGIN_S = 0.5  # sim s beyond FS_GCS_TIMEOUT (the vehicle's checks, heartbeat phase)
BRAKE_SEEN_AFTER_WALL_S = 1.0  # a braked vehicle still says so this long after the stop
LOOP_HELD_MAX_MS = 100.0  # issue 20 item 8: a stopped subscriber never holds the loop longer
# ... judged at the 99th percentile of the loop's naps: on two cores shared with the suite and
# two burners the scheduler itself holds any process past 100 ms now and then (142 ms seen in
# the loaded CI round), while a blocking put holds it every time; the longest hold must still
# stay far from the 2.7-3.9 s a stopped subscriber's run showed before the fit left the loop
LOOP_HELD_ONCE_MAX_MS = 1000.0
# the burners' test and the one that measures the loop in wall ms run one after the other
# (in one xdist worker, with --dist loadgroup): beside four burners the loop is starved for
# seconds, whoever holds it
BUSY_CPU_GROUP = "busy-cpu"
RUN_WALL_S = 400.0  # generous: three of these runs share two cores in CI
QUIET = ("--rerun", "off")


# -- the vehicles' truth logs -----------------------------------------------------------------
@dataclass
class TruthLog:
    """What one vehicle's truth log says (stamps: wall Unix s, the tlog's; sim: its clock)."""

    sysid: int
    modes: list[tuple[float, int]] = field(default_factory=list)  # HEARTBEATs it sent
    gcs_beats: list[float] = field(default_factory=list)  # HEARTBEATs it got from the GCS
    sim: list[tuple[float, float]] = field(default_factory=list)  # (stamp, its sim s), 25 Hz
    fs_gcs_timeout_s: float = FS_GCS_TIMEOUT_DEFAULT_S  # the last PARAM_VALUE it sent of it
    landed_state: int | None = None  # its last true MAV_LANDED_STATE

    def mode_changes(self) -> list[tuple[int, int]]:
        """(mode, heartbeats in a row) of every run of one mode, in order."""
        return [(m, len(list(g))) for m, g in itertools.groupby(m for _, m in self.modes)]

    def brakes(self) -> int:
        """How many times it went into BRAKE."""
        return sum(m == BRAKE for m, _ in self.mode_changes())

    def sim_at(self, stamp: float) -> float:
        """The vehicle's sim time at wall ``stamp`` (the truth sample at or before it)."""
        i = bisect.bisect_right(self.sim, (stamp, math.inf))
        return self.sim[max(0, i - 1)][1]

    def modes_between(self, start: float, end: float) -> list[int]:
        return [m for w, m in self.modes if start <= w <= end]

    def flying_from(self) -> float:
        """The stamp of its first HEARTBEAT in GUIDED."""
        return next(w for w, m in self.modes if m == GUIDED)

    def longest_gcs_silence_sim_s(self, start: float, end: float) -> float:
        """The longest the vehicle went without a GCS heartbeat around [start, end] wall,
        in its own sim seconds."""
        beats = [self.sim_at(w) for w in self.gcs_beats]
        gaps = [b - a for a, b in itertools.pairwise(beats)
                if self.sim_at(start) - 2.0 <= b and a <= self.sim_at(end) + 2.0]  # fmt: skip
        return max(gaps, default=0.0)


def read_truth_log(path: Path, sysid: int) -> TruthLog:
    """The log read with pymavlink's mavutil (a MAVProxy tlog: ``msg._timestamp``)."""
    log = TruthLog(sysid)
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    try:
        kinds = ["HEARTBEAT", "LOCAL_POSITION_NED", "PARAM_VALUE", "EXTENDED_SYS_STATE"]
        while (msg := conn.recv_match(type=kinds)) is not None:
            src, comp, kind = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
            if kind == "HEARTBEAT" and src == sysid and comp != TRUTH_COMPONENT_ID:
                log.modes.append((msg._timestamp, msg.custom_mode))
            elif kind == "HEARTBEAT" and msg.type == mav.MAV_TYPE_GCS:
                log.gcs_beats.append(msg._timestamp)
            elif kind == "LOCAL_POSITION_NED" and comp == TRUTH_COMPONENT_ID:
                log.sim.append((msg._timestamp, msg.time_boot_ms / 1000.0))
            elif kind == "PARAM_VALUE" and src == sysid and msg.param_id == "FS_GCS_TIMEOUT":
                log.fs_gcs_timeout_s = msg.param_value
            elif kind == "EXTENDED_SYS_STATE" and comp == TRUTH_COMPONENT_ID:
                log.landed_state = msg.landed_state
    finally:
        conn.close()
    assert log.modes and log.sim, f"{path}: no heartbeats or no truth frames"
    return log


def truth_logs(out: Path) -> dict[int, TruthLog]:
    logs = sorted((out / "logs").glob("vehicle-*.tlog"))
    assert len(logs) == 6, f"expected six truth logs in {out / 'logs'}, found {logs}"
    return {int(p.stem.split("-")[1]): read_truth_log(p, int(p.stem.split("-")[1])) for p in logs}


def separation(out: Path) -> dict:
    """``plumefleet separation OUT --json`` (DESIGN.md "Truth log")."""
    result = subprocess.run([sys.executable, "-m", "gcs.cli", "separation", str(out), "--json"],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def final_action_unix_s(summary: dict) -> float:
    """When the mission's final action (landing) began: summary.json ``phases``."""
    assert summary.get("phases"), "summary.json has no phases"
    return next(p["wall_unix_s"] for p in summary["phases"] if p["phase"].startswith("final"))


# -- one run ----------------------------------------------------------------------------------
@dataclass
class Flown:
    """A finished run: its summary, truth logs, separation and the figures for the report."""

    out: Path
    code: int
    stderr: str
    summary: dict
    logs: dict[int, TruthLog]
    closest: dict
    wall_s: float
    cpu_s: float  # the run's processes' CPU time (user + system)

    @property
    def landing_unix_s(self) -> float:
        return final_action_unix_s(self.summary)

    def modes_in_flight(self, sysid: int) -> set[int]:
        """Every mode vehicle ``sysid`` reported from GUIDED until the final action."""
        log = self.logs[sysid]
        return set(log.modes_between(log.flying_from(), self.landing_unix_s))

    def figures(self, record, **extra) -> None:
        """Record what the test measured (junitxml properties)."""
        s = self.summary
        record("closest_pair_m", self.closest["min_separation_m"])
        record("closest_pair", self.closest["pair"])
        record("closest_phase", self.closest["phase"])
        record(
            "gcs_min_separation_m", s.get("min_separation_m") and round(s["min_separation_m"], 3)
        )
        record("converged", s["converged"])
        record("failure", s.get("failure"))
        record("iterations", s["iterations"])
        record("error_m", s.get("error_m") and round(s["error_m"], 3))
        record("sim_time_s", s["sim_time_s"])
        record("wall_time_s", round(self.wall_s, 1))
        record("cpu_s", round(self.cpu_s, 1))
        record("lost", {k: v["lost"] for k, v in s["vehicles"].items()})
        record("brakes", {k: log.brakes() for k, log in self.logs.items()})
        record("gcs_loop_stall_max_ms", s.get("gcs_loop_stall_max_ms"))
        for key, value in extra.items():
            record(key, value)

    def check_safe(self, modes: set[int]) -> None:
        """No two airborne vehicles ever within 0.5 m by the truth logs, and no vehicle in a
        mode outside ``modes`` from GUIDED to the final action (no LAND)."""
        sep = self.closest["min_separation_m"]
        assert sep is not None and sep >= MIN_SEPARATION_M, (self.closest, self.stderr[-3000:])
        for sysid, log in self.logs.items():
            assert self.modes_in_flight(sysid) <= modes, (sysid, log.mode_changes())

    def check_ended(self, converged: bool) -> None:
        """Exit 0 and converged; or, unless ``converged`` is required, a clean end: no
        failure, every vehicle disarmed and on the ground (summary.json, truth logs)."""
        s, tail = self.summary, self.stderr[-3000:]
        if converged or s["converged"]:
            assert self.code == 0 and s["converged"], tail
            return
        assert s.get("failure") is None, (s["failure"], tail)
        vehicles = {k: (v.get("armed"), v.get("final_mode")) for k, v in s["vehicles"].items()}
        assert not any(armed for armed, _ in vehicles.values()), (vehicles, tail)
        landed = {k: log.landed_state for k, log in self.logs.items()}
        assert set(landed.values()) == {mav.MAV_LANDED_STATE_ON_GROUND}, landed

    def check_separation_figures_agree(self) -> None:
        """summary.json's ``truth_separation`` is ``plumefleet separation``'s, and its own
        ``min_separation_m`` (the GCS's, from telemetry) agrees within 0.1 m."""
        assert self.summary.get("truth_separation") == self.closest, self.summary.get(
            "truth_separation")  # fmt: skip
        gcs_m, truth_m = self.summary["min_separation_m"], self.closest["min_separation_m"]
        assert abs(gcs_m - truth_m) <= 0.1, (gcs_m, self.closest)


def fly(out: Path, *args: str, during=None, at: str = MID_SEARCH) -> Flown:
    """``plumefleet run --out OUT ARGS``; ``during(run)`` is called once the run printed a
    line matching ``at`` (the stall); a context manager it returns is held until the run has
    ended. The run is always ended; its truth logs are read afterwards."""
    start = time.monotonic()
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    run = PlumefleetRun(out, *QUIET, *args)
    try:
        with contextlib.ExitStack() as held:
            if during is not None:
                run.until(at, RUN_WALL_S)
                if (hold := during(run)) is not None:
                    held.enter_context(hold)
            code, _, stderr = run.finish(RUN_WALL_S)
    finally:
        run.close()
    wall_s = time.monotonic() - start
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime
    summary = json.loads((out / "summary.json").read_text())
    return Flown(out, code, stderr, summary, truth_logs(out), separation(out), wall_s, cpu_s)


def stop_the_gcs(stops_s: tuple[float, ...], windows: list[StopWindow]):
    """A ``during`` that stops the run's own process (the ground station: ``plumefleet
    run`` flies the mission in-process, gcs/launcher.py run_mission) for each of
    ``stops_s`` wall seconds, the next one 10 PSO iterations after the last; its vehicles,
    child processes, run on (checked while it is stopped)."""

    def during(run: PlumefleetRun) -> None:
        vehicles = run.vehicle_pids()
        assert len(vehicles) == 6, vehicles
        for i, wall_s in enumerate(stops_s):
            if i > 0:
                run.until(rf"iteration +{10 * (i + 1)}/", RUN_WALL_S)
            with stopped(run.proc.pid) as window:
                assert {process_state(p) for p in vehicles.values()}.isdisjoint("Tt")
                time.sleep(max(0.0, wall_s - window.wall_s))
            windows.append(window)

    return during


def stop_a_vehicle(sysid: int, wall_s: float, windows: list[StopWindow]):
    """A ``during`` that stops vehicle ``sysid``'s process for ``wall_s``."""

    def during(run: PlumefleetRun) -> None:
        windows.append(stop_for(run.vehicle_pids()[sysid], wall_s))

    return during


@contextlib.contextmanager
def stopped_until_the_end(pid: int, windows: list[StopWindow]):
    """``pid`` stopped while held (``fly`` holds it until the run has ended)."""
    with stopped(pid) as window:
        windows.append(window)
        yield


# -- the tests --------------------------------------------------------------------------------
@pytest.mark.timeout(900)
@pytest.mark.parametrize("stops_s", [(1.0, 3.0), (30.0,)], ids=["1s-then-3s", "30s"])
def test_gcs_stopped_mid_search_in_lockstep_only_pauses_the_fleet(
    tmp_path, record_property, stops_s
):
    """Lockstep (the default): the ground station grants sim time, so while it is stopped
    (1 s at iteration 10 and 3 s at iteration 20 of one run; 30 s in another) no vehicle's
    clock moves beyond the round under way (MERGE_MAX_S at most) and no vehicle leaves the
    barrier; no failsafe can fire, whatever the wall duration: every vehicle flies GUIDED
    from take-off to the final action, none is lost, the mission converges."""
    windows: list[StopWindow] = []
    flown = fly(tmp_path / "out", "--speedup", "max", "--zenoh", "off", "--seed", "3",
                during=stop_the_gcs(stops_s, windows))  # fmt: skip
    advanced = [{sysid: round(log.sim_at(w.end_unix_s) - log.sim_at(w.start_unix_s), 3)
                 for sysid, log in flown.logs.items()} for w in windows]  # fmt: skip
    flown.figures(
        record_property,
        stops_wall_s=[round(w.wall_s, 2) for w in windows],
        sim_advanced_while_stopped_s=advanced,
        clock=flown.summary.get("clock"),
    )
    flown.check_safe({GUIDED})
    assert flown.summary["lockstep"] is True
    assert max(max(a.values()) for a in advanced) <= MERGE_MAX_S + 0.05, advanced
    assert not any(v["lost"] for v in flown.summary["vehicles"].values())
    assert flown.summary["clock"]["drops"] == 0, flown.summary["clock"]
    flown.check_ended(converged=True)
    flown.check_separation_figures_agree()


@pytest.mark.timeout(900)
@pytest.mark.parametrize(("stop_s", "seed"), [(1.0, 3), (3.0, 1)])
def test_gcs_stopped_mid_search_free_running_vehicles_brake_and_rejoin(
    tmp_path, record_property, stop_s, seed
):
    """``--free-running``: a stop of ``stop_s`` wall s is ``stop_s`` x FREE_SPEEDUP[stop_s]
    sim s of silence on the vehicles' clocks. Each vehicle that went longer than its
    FS_GCS_TIMEOUT (set by the GCS, read from the PARAM_VALUE it sent) without a GCS
    heartbeat brakes (custom_mode 17: the GCS set FS_GCS_ENABLE 7) during the stop, and is
    back in GUIDED after it (taken back where it stands); none lands before the final
    action. The mission converges or ends cleanly (everyone landed and disarmed)."""
    windows: list[StopWindow] = []
    flown = fly(tmp_path / "out", "--free-running", "--speedup", str(FREE_SPEEDUP[stop_s]),
                "--zenoh", "off", "--seed", str(seed),
                during=stop_the_gcs((stop_s,), windows))  # fmt: skip
    (window,) = windows
    end = window.end_unix_s
    silences = {sysid: round(log.longest_gcs_silence_sim_s(window.start_unix_s, end), 2)
                for sysid, log in flown.logs.items()}  # fmt: skip
    due = {s for s, log in flown.logs.items()
           if silences[s] > log.fs_gcs_timeout_s + SILENCE_MARGIN_S}  # fmt: skip
    braked = {
        s
        for s, log in flown.logs.items()
        if BRAKE in log.modes_between(window.start_unix_s, end + BRAKE_SEEN_AFTER_WALL_S)
    }
    back = {s for s in braked if GUIDED in flown.logs[s].modes_between(
        end + BRAKE_SEEN_AFTER_WALL_S, flown.landing_unix_s)}  # fmt: skip
    flown.figures(
        record_property,
        stop_wall_s=round(window.wall_s, 2),
        gcs_silence_sim_s=silences,
        braked=sorted(braked),
        back_in_guided=sorted(back),
        fs_gcs_timeout_s={s: log.fs_gcs_timeout_s for s, log in flown.logs.items()},
    )
    flown.check_safe({GUIDED, BRAKE})
    assert flown.summary["lockstep"] is False
    assert due, ("the stop was shorter than FS_GCS_TIMEOUT on every vehicle", silences)
    assert due <= braked, (sorted(due - braked), silences)
    assert back == braked, sorted(braked - back)
    flown.check_ended(converged=False)
    flown.check_separation_figures_agree()


@pytest.mark.timeout(900)
def test_gcs_stopped_as_the_swarm_spreads_out_to_land_every_braked_vehicle_lands(
    tmp_path, record_property
):
    """``--free-running``, the ground station stopped 1 s (6 sim s of silence) just as the
    swarm spreads out over its landing spots: every vehicle brakes at once. Each is taken
    back where it stands, given a spot and landed; the mission ends cleanly with every
    vehicle on the ground (found by the soak: the spread used to end at once with nobody left
    in the swarm, and the mission failed with all of them hovering in BRAKE)."""
    windows: list[StopWindow] = []
    flown = fly(tmp_path / "out", "--free-running", "--speedup", str(FREE_SPEEDUP[1.0]),
                "--zenoh", "off", "--seed", "3", at=SPREADING,
                during=stop_the_gcs((1.0,), windows))  # fmt: skip
    (window,) = windows
    until = window.end_unix_s + BRAKE_SEEN_AFTER_WALL_S
    braked = {s for s, log in flown.logs.items()
              if BRAKE in log.modes_between(window.start_unix_s, until)}  # fmt: skip
    flown.figures(record_property, stop_wall_s=round(window.wall_s, 2), braked=sorted(braked))
    assert braked, "no vehicle braked: the stop was shorter than FS_GCS_TIMEOUT"
    sep = flown.closest["min_separation_m"]
    assert sep is not None and sep >= MIN_SEPARATION_M, (flown.closest, flown.stderr[-3000:])
    assert flown.summary["failure"] is None, (flown.summary["failure"], flown.stderr[-3000:])
    vehicles = {k: (v["armed"], v["final_mode"]) for k, v in flown.summary["vehicles"].items()}
    assert not any(armed for armed, _ in vehicles.values()), vehicles
    landed = {k: log.landed_state for k, log in flown.logs.items()}
    assert set(landed.values()) == {mav.MAV_LANDED_STATE_ON_GROUND}, landed


@pytest.mark.timeout(900)
@pytest.mark.parametrize("mode", ["lockstep", "free-running"])
def test_a_vehicle_stopped_three_seconds_mid_search(tmp_path, record_property, mode):
    """Vehicle 2 stopped 3 s wall mid-search.

    Lockstep: the clock's authority (gcs/link/lockstep.py) grants a round and waits for
    every member's answer; a silent member is waited for up to DROP_AFTER_WALL_S (5 s wall)
    before it is left out of the barrier (the mission then sees its heartbeats stop in sim
    time and judges it lost, a keep-out sphere, until it answers again and is re-admitted).
    A 3 s stop is shorter: the whole fleet waits, no vehicle's sim time moves beyond the
    round under way, nothing is lost or failsafed, and the run is the one it would have been.

    Free-running: the stopped vehicle's own clock stops with it (and slips on afterwards,
    sitl/vehicle.py MAX_LAG_S), so it sees no GCS silence and stays GUIDED; the ground
    station hears nothing from it for 3 x FREE_SPEEDUP[3.0] sim s, judges it lost (its
    keep-out sphere grows with its top speed), and takes it back when it is heard again."""
    windows: list[StopWindow] = []
    clock = ("--speedup", "max") if mode == "lockstep" else (
        "--free-running", "--speedup", str(FREE_SPEEDUP[3.0]))  # fmt: skip
    flown = fly(tmp_path / "out", *clock, "--zenoh", "off", "--seed", "3",
                during=stop_a_vehicle(2, 3.0, windows))  # fmt: skip
    (window,) = windows
    others = {sysid: round(log.sim_at(window.end_unix_s) - log.sim_at(window.start_unix_s), 3)
              for sysid, log in flown.logs.items() if sysid != 2}  # fmt: skip
    vehicles = flown.summary["vehicles"]
    flown.figures(
        record_property,
        stop_wall_s=round(window.wall_s, 2),
        others_sim_advanced_s=others,
        clock=flown.summary.get("clock"),
    )
    if mode == "lockstep":
        flown.check_safe({GUIDED})
        assert window.wall_s < DROP_AFTER_WALL_S  # the premise: waited for, not dropped
        assert max(others.values()) <= MERGE_MAX_S + 0.05, others
        assert flown.summary["clock"]["drops"] == 0, flown.summary["clock"]
        assert not any(v["lost"] for v in vehicles.values()), vehicles
    else:
        flown.check_safe({GUIDED, BRAKE})
        assert min(others.values()) >= 3.0 * FREE_SPEEDUP[3.0] * 0.5, others  # they flew on
        assert flown.modes_in_flight(2) == {GUIDED}, flown.logs[2].mode_changes()
        assert vehicles["2"]["lost"] >= 1 and vehicles["2"]["rejoined_at_s"], vehicles["2"]
    flown.check_ended(converged=mode == "lockstep")
    flown.check_separation_figures_agree()


@pytest.mark.timeout(900)
@pytest.mark.xdist_group(BUSY_CPU_GROUP)
def test_the_readme_command_beside_four_cpu_burners_and_a_disk_fsyncing(tmp_path, record_property):
    """The README's set-up command, ``plumefleet run --speedup 10`` (lockstep; no bus: tests
    never take the default port) while four processes spin a CPU each and one writes and
    fsyncs a file in a loop: a busy machine only slows the run; no failsafe, nothing lost,
    converged."""
    with cpu_burners(4), fsync_writer(tmp_path / "busy-disk.bin"):
        flown = fly(tmp_path / "out", "--speedup", "10", "--zenoh", "off")
    flown.figures(record_property)
    flown.check_safe({GUIDED})
    assert not any(v["lost"] for v in flown.summary["vehicles"].values())
    flown.check_ended(converged=True)
    flown.check_separation_figures_agree()


@pytest.mark.timeout(900)
@pytest.mark.xdist_group(BUSY_CPU_GROUP)
def test_a_stopped_bus_subscriber_never_holds_the_ground_station(tmp_path, record_property):
    """A bus subscriber (tests/bus_subscriber.py, plain zenoh) stopped from mid-search to
    the end of the run: the ground station's loop is not held for more than 100 ms (99th
    percentile of its naps, summary.json ``gcs_loop_stall_p99_ms``: gcs/loop_stall.py; the
    longest hold under a second, see LOOP_HELD_ONCE_MAX_MS), and it converges."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    cmd = [sys.executable, str(Path(__file__).with_name("bus_subscriber.py")), endpoint,
           str(tmp_path / "subscriber.json"), "60"]  # fmt: skip
    subscriber = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    windows: list[StopWindow] = []

    def stop_the_subscriber(_run: PlumefleetRun):
        return stopped_until_the_end(subscriber.pid, windows)

    try:
        assert subscriber.stdout.readline().strip() == "subscribed"
        flown = fly(tmp_path / "out", "--speedup", "max", "--zenoh", endpoint,
                    during=stop_the_subscriber)  # fmt: skip
    finally:
        stop_process(subscriber)
    stall_ms = flown.summary["gcs_loop_stall_p99_ms"]
    longest_ms = flown.summary["gcs_loop_stall_max_ms"]
    flown.figures(record_property, subscriber_stopped_wall_s=round(windows[0].wall_s, 1))
    flown.check_safe({GUIDED})
    flown.check_ended(converged=True)
    assert stall_ms <= LOOP_HELD_MAX_MS, (stall_ms, longest_ms)
    assert longest_ms <= LOOP_HELD_ONCE_MAX_MS, (stall_ms, longest_ms)
    flown.check_separation_figures_agree()
