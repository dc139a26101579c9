"""End to end (issue 11 item 3): the ground station killed with SIGKILL mid-search. Every drone
runs its GCS-loss failsafe (LAND: the scenario's ``[mission] gcs_failsafe``, set by the GCS at
configure, where the default is BRAKE), lands and disarms inside the fence; samples.csv and
checkpoint.json are readable after the kill; ``plumefleet gcs --resume OUT`` takes the landed
drones back (GUIDED, re-armed, taken off) and goes on with the search from the checkpoint's
iteration to convergence. A corrupt checkpoint, or one of another scenario, is one line and
exit 2."""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mavclient import ROOT, Gcs, SitlProcess, mav, run_plumefleet, spawn_args, stop_process

SPEEDUP = 5.0
THREE = """
[fleet]
start_ned = [[1.0, 20.0, -25.0], [1.0, -15.0, -12.0], [1.0, 5.0, -35.0]]
[search]
min_ned = [1.0, -40.0, -50.0]
max_ned = [1.0, 40.0, -5.0]
[pso]
max_iterations = 150
[mission]
gcs_failsafe = "land"
# 3 wall s at SPEEDUP: a GCS starved for a wall second on a busy machine is not lost
gcs_failsafe_timeout_s = 15.0
"""
ITERATION = re.compile(r"^iteration +(\d+)/")
LAND = 9  # ArduCopter's LAND
FENCE_RADIUS_M, FENCE_ALT_MAX_M = 300.0, 120.0  # the vehicle's defaults (sitl parameters)
PSO_PERIOD_S = 1.0  # [pso] period_s, the scenario's default


class Stderr:
    """A child's stderr read by a thread; ``until`` waits for a line holding a needle."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue = queue.Queue()
        self.lines: list[str] = []
        threading.Thread(target=self._read, args=(proc.stderr,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.q.put(line)
        self.q.put(None)

    def until(self, needle: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.q.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if needle in line:
                return line
        raise AssertionError(f"no {needle!r} within {timeout_s} s:\n" + "".join(self.lines[-40:]))

    def rest(self, timeout_s: float) -> str:
        """Everything until the stream ends (the process exited)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            if line is None:
                break
            self.lines.append(line)
        return "".join(self.lines)


def gcs_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs.cli", "gcs", "--rerun", "off", "--zenoh", "off", *args]


def watch_failsafe(sitls: list[SitlProcess], timeout_s: float) -> dict[int, dict]:
    """Listen to every vehicle as a bystander (system id 250: its heartbeats do not count as
    the GCS's) until each has landed and disarmed; per sysid the modes seen, the first and
    last positions heard (NED m), the largest horizontal drift from where it was when its
    heartbeat first said LAND (until then it flies on to its last GUIDED target, as
    ArduCopter does) and the greatest height (m)."""
    seen = {
        s.sysid: {
            "modes": set(),
            "first": None,
            "last": None,
            "landing_from": None,
            "drift": 0.0,
            "max_up": 0.0,
            "disarmed": False,
        }
        for s in sitls
    }
    monitors = {s.sysid: Gcs(s.port, sysid=250) for s in sitls}
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not all(v["disarmed"] for v in seen.values()):
            for sysid, mon in monitors.items():
                m = mon.recv(["HEARTBEAT", "LOCAL_POSITION_NED"], 0.2)
                if m is None or m.get_srcSystem() != sysid:
                    continue
                v = seen[sysid]
                if m.get_type() == "HEARTBEAT":
                    v["modes"].add(m.custom_mode)
                    if m.custom_mode == LAND and v["landing_from"] is None:
                        v["landing_from"] = v["last"]
                    armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                    v["disarmed"] = v["disarmed"] or (not armed and LAND in v["modes"])
                else:
                    v["first"] = v["first"] or (m.x, m.y, m.z)
                    v["last"] = (m.x, m.y, m.z)
                    if (start := v["landing_from"]) is not None:
                        drift = math.hypot(m.x - start[0], m.y - start[1])
                        v["drift"] = max(v["drift"], drift)
                    v["max_up"] = max(v["max_up"], -m.z)
    finally:
        for mon in monitors.values():
            mon.close()
    return seen


def read_samples(path) -> list[list[str]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "sysid", "n", "e", "d", "concentration"]
    for row in rows[1:]:
        assert len(row) == 6 and all(math.isfinite(float(x)) for x in row), row
    return rows[1:]


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """Fly three drones, SIGKILL the GCS at iteration 3, watch the failsafe, resume."""
    tmp = tmp_path_factory.mktemp("resume")
    scenario = tmp / "three.toml"
    scenario.write_text(THREE)
    spawns = spawn_args(scenario, 3)
    sitls = [
        SitlProcess(
            tmp, sysid=i + 1, speedup=SPEEDUP, extra=["--scenario", str(scenario), spawns[i]]
        )
        for i in range(3)
    ]
    urls = [a for s in sitls for a in ("--vehicle", f"udpout:127.0.0.1:{s.port}")]
    out = tmp / "out"
    first = subprocess.Popen(
        gcs_command(
            *urls, "--scenario", str(scenario), "--speedup", str(SPEEDUP), "--out", str(out)
        ),
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )
    second = None
    try:
        err = Stderr(first)
        err.until("iteration    3/", timeout_s=180)
        os.kill(first.pid, signal.SIGKILL)
        first.wait(timeout=10)
        killed = {
            "checkpoint": json.loads((out / "checkpoint.json").read_text()),
            "samples": read_samples(out / "samples.csv"),
            "samples_bytes": (out / "samples.csv").read_bytes(),
            "stderr": "".join(err.lines),
        }
        failsafe = watch_failsafe(sitls, timeout_s=120)
        second = subprocess.Popen(
            gcs_command("--resume", str(out)), cwd=ROOT, stderr=subprocess.PIPE, text=True
        )
        err2 = Stderr(second)
        err2.until("mission: done", timeout_s=300)
        second.wait(timeout=60)
        text = err2.rest(5)
        yield {
            "tmp": tmp,
            "out": out,
            "scenario": scenario,
            "sitls": sitls,
            "killed": killed,
            "failsafe": failsafe,
            "resumed": text,
            "code": second.returncode,
        }
    finally:
        stop_process(first)
        if second is not None:
            stop_process(second)
        for s in sitls:
            s.close()


def test_a_killed_gcs_leaves_every_drone_landed_and_its_outputs_readable(killed_and_resumed):
    r = killed_and_resumed
    for sysid, v in r["failsafe"].items():
        assert v["disarmed"] and LAND in v["modes"], (sysid, v)
        assert v["max_up"] < FENCE_ALT_MAX_M, (sysid, v)
        assert v["landing_from"] is not None and v["drift"] < 1.0, (
            sysid,
            v,
        )  # LAND: down where it is
        n, e, d = v["last"]
        assert abs(n - 1.0) < 3.0 and -43.0 < e < 43.0 and abs(d) < 0.5, (sysid, v)  # on the
        assert math.hypot(n, e) < FENCE_RADIUS_M  # ground below the search plane, in the fence
    for s in r["sitls"]:
        assert "GCS failsafe" in s.log.read_text()
    cp = r["killed"]["checkpoint"]
    assert cp["iteration"] in (2, 3, 4), cp["iteration"]  # written after each iteration
    # samples.csv: whole rows only, every row the checkpoint knows, and beyond them at most
    # the readings of one more iteration (taken within a PSO period of the checkpoint; a row
    # count bound from the average rows per iteration failed once on a loaded machine)
    rows = r["killed"]["samples"]
    known = sum(p["samples"] for p in cp["particles"])
    assert len(rows) >= known and all(len(row) == 6 for row in rows), (known, len(rows))
    latest = max(float(row[0]) for row in rows)
    assert latest <= cp["sim_time_s"] + PSO_PERIOD_S + 0.5, (latest, cp["sim_time_s"])
    for row in rows:  # every drone stays inside its fence while searching
        assert math.hypot(float(row[2]), float(row[3])) < FENCE_RADIUS_M
    drift = max(v["drift"] for v in r["failsafe"].values())
    print(
        f"killed: checkpoint of iteration {cp['iteration']}, samples.csv {len(rows)} rows "
        f"({known} in the checkpoint); all landed and disarmed, largest drift {drift:.2f} m"
    )


def test_resume_takes_the_landed_drones_back_and_goes_on_to_converge(killed_and_resumed):
    r = killed_and_resumed
    text = r["resumed"]
    cp = r["killed"]["checkpoint"]
    k = cp["iteration"]
    assert r["code"] == 0, text[-3000:]
    assert f"resuming the search after iteration {k}" in text, text[-3000:]
    for sysid in (1, 2, 3):
        assert f"vehicle {sysid} is back in LAND, disarmed on the ground" in text, text[-3000:]
        assert f"vehicle {sysid} re-armed" in text and f"vehicle {sysid} taken off" in text
    iterations = [int(m.group(1)) for line in text.splitlines() if (m := ITERATION.match(line))]
    assert iterations[0] == k + 1, iterations[:3]  # the counter goes on, not from 1
    summary = json.loads((r["out"] / "summary.json").read_text())
    assert summary["resumed_from_iteration"] == k
    assert summary["converged"] is True and summary["error_m"] < 0.5, summary
    assert summary["iterations"] == iterations[-1] > k
    rows = read_samples(r["out"] / "samples.csv")
    assert len(rows) == sum(v["samples"] for v in summary["vehicles"].values())
    # appended, not truncated: what the checkpoint knew is still the file's beginning
    head = r["killed"]["samples_bytes"][: cp["samples_bytes"]]
    assert (r["out"] / "samples.csv").read_bytes().startswith(head)
    for v in summary["vehicles"].values():
        assert v["final_mode"] == "LAND" and not v["armed"], v
    print(
        f"resumed from iteration {k}: converged at {summary['iterations']}, error "
        f"{summary['error_m']:.3f} m, {len(rows)} samples"
    )


def resume_error(out_dir, *extra: str) -> str:
    """``gcs --resume out_dir``'s error line (it must be one line and exit 2)."""
    res = run_plumefleet(
        "gcs", "--resume", str(out_dir), "--rerun", "off", "--zenoh", "off", *extra
    )
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    return res.stderr


def test_a_corrupt_or_foreign_checkpoint_is_one_line_and_exit_2(killed_and_resumed, tmp_path):
    r = killed_and_resumed
    good = json.dumps(r["killed"]["checkpoint"])  # the one the kill left
    cases = {
        "truncated": good[: len(good) // 2],
        "not ours": json.dumps({"format": "something else"}),
        "field missing": json.dumps(
            {k: v for k, v in r["killed"]["checkpoint"].items() if k != "particles"}
        ),
        "good": good,
    }
    for name, text in cases.items():
        d = tmp_path / name.replace(" ", "-")
        d.mkdir()
        (d / "checkpoint.json").write_text(text)
    for name in ("truncated", "not ours", "field missing"):
        assert "checkpoint" in resume_error(tmp_path / name.replace(" ", "-")), name
    assert "not a plumefleet checkpoint" in resume_error(tmp_path / "not-ours")
    other = tmp_path / "other.toml"
    other.write_text(THREE.replace("max_iterations = 150", "max_iterations = 151"))
    assert "not of" in resume_error(tmp_path / "good", "--scenario", str(other))
    assert "--speedup 2.0" in resume_error(tmp_path / "good", "--speedup", "2")
    # the resumed mission's own search ended: its checkpoint says so
    assert "nothing to resume" in resume_error(r["out"])


@pytest.mark.parametrize("name", ["pso", "pso-gc"])
def test_a_planner_restored_from_its_json_state_plans_exactly_as_the_original(name):
    """Five steps, a state_dict through JSON into a fresh planner, then both step on alike:
    the same targets to the last bit (bests, velocities and random generator restored)."""
    from gcs.planners import PLANNERS, Observation, make_planner
    from protocol.scenario import load_scenario

    assert name in PLANNERS
    scenario = load_scenario("paper")
    n = len(scenario.fleet.start_ned)
    rng = np.random.default_rng(5)
    lo, hi = np.array(scenario.search.min_ned), np.array(scenario.search.max_ned)
    original = make_planner(name, scenario, n, 3)

    def observation(k: int) -> Observation:
        pos = lo + rng.random((n, 3)) * (hi - lo)
        return Observation.from_readings(float(k), pos, rng.normal(size=(n, 3)),
                                         rng.random(n), np.ones(n, bool))  # fmt: skip

    for k in range(5):
        original.step(observation(k))
    copy = make_planner(name, scenario, n, 99)  # another seed: the state must carry it
    copy.load_state(json.loads(json.dumps(original.state_dict())))
    for k in range(5, 10):
        obs = observation(k)
        assert np.array_equal(original.step(obs), copy.step(obs))
    assert copy.gbest[1] == original.gbest[1]
    with pytest.raises(ValueError):
        make_planner(name, scenario, n + 1, 3).load_state(original.state_dict())


def test_sensor_health_restored_from_its_json_state_judges_on_alike():
    """A stuck sensor half way to its verdict, and one already judged NaN: restored through
    JSON, the copy reaches the same verdicts on the same readings."""
    from gcs.link.vehicle_link import GasSample
    from gcs.search.sensor_health import SensorHealth

    def readings(k: int) -> dict[int, list[GasSample]]:
        return {1: [GasSample(k, (1.0, float(k), -10.0), 0.5)],  # stuck while moving
                2: [GasSample(k, (1.0, 0.0, -10.0), math.nan if k == 0 else 0.1 * k)]}  # fmt: skip

    original = SensorHealth([1, 2])
    for k in range(3):
        original.judge(readings(k), float(k))
    copy = SensorHealth([1, 2])
    copy.load_state(json.loads(json.dumps(original.state_dict())))
    for k in range(3, 6):
        assert copy.judge(readings(k), float(k)) == original.judge(readings(k), float(k))
    assert copy.faults == original.faults and copy.faulty(1) and not copy.faulty(2)
