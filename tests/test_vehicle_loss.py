"""End to end (issue 11 item 2): six sitl drones, two killed with SIGKILL mid-search, one of
them restarted on the ground; the GCS marks both lost within 3 heartbeat periods, takes the
restarted one back (GUIDED, re-armed, taken off, back in the swarm) and converges."""

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
from mavclient import ROOT, SitlProcess, UdpRelay, stop_process

from gcs.flight.link_watch import HEARTBEAT_PERIOD_SIM_S
from gcs.search.starts import start_positions
from protocol.scenario import load_scenario

SPEEDUP = 5.0
# Loss is judged over 2.5 heartbeat periods but never less than LOST_AFTER_MIN_WALL_S of wall
# time: up to this speedup the heartbeat rule alone applies, so "lost within 3 periods" holds.
LOSS_SPEEDUP = 1.6
SIX = """
[fleet]
start_ned = [[1.0, 20.0, -25.0], [1.0, -15.0, -12.0], [1.0, 8.0, -35.0],
             [1.0, -30.0, -30.0], [1.0, 30.0, -10.0], [1.0, -5.0, -42.0]]
[search]
min_ned = [1.0, -40.0, -50.0]
max_ned = [1.0, 40.0, -5.0]
[pso]
max_iterations = 120
"""
ITERATION = re.compile(r"iteration +(\d+)/\d+ +t +([\d.]+) s")


def start_gcs(urls: list[str], scenario, speedup: float, out) -> subprocess.Popen:
    """``plumefleet gcs`` on ``urls`` with the model sensor, no live outputs, stderr piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", *urls, "--scenario", str(scenario),
         "--speedup", str(speedup), "--sensor", "model", "--rerun", "off", "--zenoh", "off",
         "--out", str(out)],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip


LOST = re.compile(r"vehicle (\d+) lost")
BACK = re.compile(r"vehicle (\d+) is back: rejoins")


class Lines:
    """The GCS's stderr, read by a thread: each line with the wall time it was read;
    ``out``: the vehicles its events last said were out of the swarm."""

    def __init__(self, stream):
        self.q: queue.Queue = queue.Queue()
        self.text: list[str] = []
        self.out: set[int] = set()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream):
        for line in stream:
            self.q.put((time.monotonic(), line))
        self.q.put((time.monotonic(), None))

    def until(self, *needles: str, timeout_s: float) -> tuple[float, str]:
        """Wait until a line holding each of ``needles`` (in any order) was read; the wall
        time the last of them was read, and that line."""
        end = time.monotonic() + timeout_s
        missing = set(needles)
        while time.monotonic() < end:
            try:
                t, line = self.q.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self._take(line)
            missing -= {n for n in missing if n in line}
            if not missing:
                return t, line
        raise AssertionError(f"no {sorted(missing)} within {timeout_s} s:\n"
                             + "".join(self.text[-40:]))  # fmt: skip

    def drain(self) -> None:
        """Take every line read so far."""
        while not self.q.empty():
            _, line = self.q.get()
            if line is not None:
                self._take(line)

    def _take(self, line: str) -> None:
        self.text.append(line)
        if m := LOST.search(line):
            self.out.add(int(m.group(1)))
        elif m := BACK.search(line):
            self.out.discard(int(m.group(1)))


@pytest.mark.timeout(900)
def test_two_killed_drones_are_lost_one_restarted_rejoins_and_four_converge(tmp_path):
    scenario = tmp_path / "six.toml"
    scenario.write_text(SIX)
    starts = start_positions(load_scenario(str(scenario)), 6, 0)

    def sitl(sysid: int, port=None) -> SitlProcess:
        s = starts[sysid - 1]
        return SitlProcess(tmp_path, sysid=sysid, speedup=LOSS_SPEEDUP, port=port, extra=[
            "--scenario", str(scenario), f"--spawn={s[0]},{s[1]},0"])  # fmt: skip

    sitls = [sitl(i + 1) for i in range(6)]
    urls = [a for s in sitls for a in ("--vehicle", f"udpout:127.0.0.1:{s.port}")]
    out = tmp_path / "out"
    gcs = start_gcs(urls, scenario, LOSS_SPEEDUP, out)
    restarted = None
    lines = Lines(gcs.stderr)
    try:
        read_wall, line = lines.until("iteration    5/", timeout_s=120)
        kill_wall = time.monotonic()
        for s in sitls[4:]:  # vehicles 5 and 6 die mid-search
            os.kill(s.proc.pid, signal.SIGKILL)
        # the GCS's sim time at the kill: at most this (the line was printed before it was read)
        kill_sim = float(ITERATION.search(line).group(2)) + (kill_wall - read_wall) * LOSS_SPEEDUP
        for s in sitls[4:]:
            s.close()
        lines.drain()  # a busy machine can starve a vehicle out of the swarm before the kill
        lines.until(*(f"vehicle {i} lost" for i in {5, 6} - lines.out), timeout_s=120)
        restart_wall = time.monotonic()
        restarted = sitl(5, port=sitls[4].port)  # the same vehicle again, on the ground
        lines.until("vehicle 5 is back in", timeout_s=120)
        lines.until("vehicle 5 re-armed", timeout_s=120)
        lines.until("vehicle 5 taken off", timeout_s=120)
        lines.until("vehicle 5 is back: rejoins the swarm", timeout_s=120)
        lines.until("mission: done", timeout_s=600)  # the search and landing at 1.6x, busy
        gcs.wait(timeout=60)
    finally:
        stop_process(gcs)
        for s in [*sitls, *([restarted] if restarted else [])]:
            s.close()
        (tmp_path / "gcs.stderr").write_text("".join(lines.text))
    text = "".join(lines.text)
    summary = json.loads((out / "summary.json").read_text())
    assert gcs.returncode == 0, text[-3000:]
    assert summary["converged"] is True, text[-3000:]
    assert summary["error_m"] < 0.5, summary
    vehicles = summary["vehicles"]
    v5, v6 = vehicles["5"], vehicles["6"]
    assert vehicles["5"]["rejoined_at_s"], vehicles["5"]
    # vehicle 5's take-back: the first rejoin after the kill (a restart takes > 3 sim s)
    took_back = min(t for t in v5["rejoined_at_s"] if t > kill_sim + 3.0)
    delays = []
    for v, until in ((v5, took_back), (v6, float("inf"))):
        assert v["lost"] >= 1 and len(v["lost_at_s"]) == v["lost"], v
        # the loss that held after the kill (before it, if a busy machine starved it out then)
        delay = max(t for t in v["lost_at_s"] if t < until) - kill_sim
        assert delay <= 3 * HEARTBEAT_PERIOD_SIM_S, (delay, kill_sim, v)
        delays.append(delay)
    print("lost after the kill (sim s):", [round(d, 2) for d in delays])
    assert not vehicles["6"]["rejoined_at_s"] and vehicles["6"]["in_swarm"] is False, vehicles["6"]
    assert vehicles["5"]["in_swarm"] is True, vehicles["5"]
    # the outage is the longest heartbeat gap: from the last heartbeat before the kill to the
    # first of the restarted vehicle (the GCS's wall clock is this one's CLOCK_MONOTONIC)
    gaps = {sysid: v["heartbeat_gap_max_wall_s"] for sysid, v in vehicles.items()}
    assert gaps["5"] >= restart_wall - kill_wall - 0.001, (gaps, restart_wall - kill_wall)
    assert summary["heartbeat_gap_max_wall_s"] == max(gaps.values()) == gaps["5"], gaps
    assert all(0.0 < gaps[sysid] < gaps["5"] for sysid in ("1", "2", "3", "4")), gaps
    assert vehicles["5"]["armed"] is False and vehicles["5"]["final_mode"] == "LAND", vehicles["5"]
    for sysid in ("1", "2", "3", "4"):
        assert vehicles[sysid]["final_mode"] == "LAND" and not vehicles[sysid]["armed"]
    counts = [int(line.rsplit("drones", 1)[1]) for line in text.splitlines() if "drones" in line
              and ITERATION.search(line)]  # fmt: skip
    assert 4 in counts and 5 in counts, counts  # searched with four, then five after the rejoin


@pytest.mark.timeout(900)
def test_a_drone_whose_gcs_failsafe_ran_is_taken_back_into_guided(tmp_path):
    """A radio drop-out longer than FS_GCS_TIMEOUT (5 s): the drone is lost, runs its GCS
    failsafe (BRAKE, set by the GCS at configure: it stops and holds where it is); when its
    link returns it is put back in GUIDED where it stands and rejoins, with no landing and no
    climb."""
    scenario = tmp_path / "six.toml"
    scenario.write_text(SIX.replace(", [1.0, 30.0, -10.0], [1.0, -5.0, -42.0]]", "]"))
    starts = start_positions(load_scenario(str(scenario)), 4, 0)
    sitls = [SitlProcess(tmp_path, sysid=i + 1, speedup=SPEEDUP, extra=[
        "--scenario", str(scenario), f"--spawn={s[0]},{s[1]},0"])
        for i, s in enumerate(starts)]  # fmt: skip
    relay = UdpRelay(sitls[2].port)
    ports = [s.port for s in sitls[:2]] + [relay.port, sitls[3].port]
    urls = [a for p in ports for a in ("--vehicle", f"udpout:127.0.0.1:{p}")]
    out = tmp_path / "out"
    gcs = start_gcs(urls, scenario, SPEEDUP, out)
    lines = Lines(gcs.stderr)
    try:
        lines.until("iteration    5/", timeout_s=120)
        relay.dark = True
        lines.until("vehicle 3 lost", timeout_s=120)
        time.sleep(8.0 / SPEEDUP)  # 8 sim s dark: past FS_GCS_TIMEOUT
        relay.dark = False
        _, back = lines.until("vehicle 3 is back in", timeout_s=120)
        lines.until("vehicle 3 is back: rejoins the swarm", timeout_s=120)
        lines.until("mission: done", timeout_s=600)
        gcs.wait(timeout=60)
    finally:
        stop_process(gcs)
        relay.close()
        for s in sitls:
            s.close()
    text = "".join(lines.text)
    assert "is back in BRAKE, armed: taking it back" in back, back
    assert "GCS failsafe" in sitls[2].log.read_text()
    assert "vehicle 3 re-armed" not in text and "vehicle 3 taken off" not in text
    summary = json.loads((out / "summary.json").read_text())
    assert gcs.returncode == 0 and summary["converged"] is True, text[-3000:]
    v3 = summary["vehicles"]["3"]
    assert v3["lost"] >= 1 and v3["rejoined_at_s"] and v3["in_swarm"], v3
    assert v3["final_mode"] == "LAND" and not v3["armed"], v3
