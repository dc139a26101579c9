"""Lossy links and radio drop-outs (issue 11 items 4 and 5), with real processes and bytes.

- A retried or duplicated command runs once on the vehicle, a late setpoint is ignored by its
  time stamp (one sitl, MAVLink bytes sent by hand).
- Six drones, each behind its own seeded lossy proxy (20 % of datagrams dropped each way,
  some reordered and duplicated, 50 +- 30 ms): the mission converges within 0.5 m and every
  drone lands.
- The same with radio drop-outs on top: one link at a time dark for longer than the GCS's
  loss window and FS_GCS_TIMEOUT, each link once through take-off and search, after a first
  one so long at configure that vehicle 6 joins the search late.
"""

import ast
import csv
import json
import math
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from lossy_proxy import ProxyProcess
from mavclient import ROOT, SitlProcess, sitl_and_gcs, stop_process
from test_vehicle_loss import SIX, Lines

from gcs.search.starts import start_positions
from protocol.mavlink import mavlink as mav
from protocol.plume import GaussianPlume
from protocol.scenario import load_scenario

SPEEDUP = 5.0
# The vehicles' GCS failsafe after 10 sim s without a GCS heartbeat (ArduCopter's default is
# 5; set by the GCS at configure, `[mission] gcs_failsafe_timeout_s`): at speedup 5 that is 2
# wall s, so a busy test machine that stalls the proxies or the GCS for a second does not
# brake the fleet on top of the drop-outs under test.
FAILSAFE = "[mission]\ngcs_failsafe_timeout_s = 10.0\n"
# a drop-out: 12 sim s, past the GCS's loss window (LOST_AFTER_MIN_WALL_S, 1.5 wall s = 7.5
# sim s here) and FS_GCS_TIMEOUT
DARK_WALL_S = 2.4
GAP_WALL_S = 2.5  # bright time between two drop-outs
LATE_DARK_WALL_S = 9.0  # 45 sim s: longer than a command's deadline (30 sim s) at configure
# at least 60 iterations (12 wall s) of search, so that the swarm refines its best well
# within 0.5 m whatever the losses cost it
LOSSY_SCENARIO = SIX + FAILSAFE + "[convergence]\nmin_iterations = 60\n"
# room to converge after a round of drop-outs that takes much of the search, and at least 140
# iterations: the late vehicle 6 (configured, armed, taken off through a lossy link) joins
# (its take-back can meet its own drop-out of the round: then it needs 50-60 sim s)
DROP_OUT_SCENARIO = SIX.replace("max_iterations = 120", "max_iterations = 250") + FAILSAFE + (
    "[convergence]\nmin_iterations = 140\n")  # fmt: skip
COUNTERS = re.compile(r"counters (\{.*\})")


def _counters(sitl: SitlProcess) -> dict:
    """The counters a sitl logs when it stops (it must have been stopped)."""
    match = COUNTERS.search(sitl.log.read_text())
    assert match, sitl.log.read_text()[-2000:]
    return ast.literal_eval(match.group(1))


def _yaw_target(gcs, after_ms: int) -> float:
    """The yaw (rad) of the first POSITION_TARGET_LOCAL_NED echo stamped after ``after_ms``."""
    msg = gcs.recv("POSITION_TARGET_LOCAL_NED", 10.0, lambda m: m.time_boot_ms > after_ms)
    assert msg is not None, "no POSITION_TARGET_LOCAL_NED"
    return msg.yaw


def _target_n(gcs, after_ms: int) -> float:
    msg = gcs.recv("POSITION_TARGET_LOCAL_NED", 10.0, lambda m: m.time_boot_ms > after_ms)
    assert msg is not None, "no POSITION_TARGET_LOCAL_NED"
    return msg.x


def _now(gcs):
    """The vehicle's latest LOCAL_POSITION_NED, after reading all that waits in the socket."""
    latest = gcs.recv("LOCAL_POSITION_NED", 5.0)
    assert latest is not None
    while (msg := gcs.conn.recv_match(blocking=False)) is not None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            latest = msg
    return latest


def _now_ms(gcs) -> int:
    return _now(gcs).time_boot_ms


def _acks(gcs, command: int, count: int) -> list[int]:
    results = []
    for _ in range(count):
        ack = gcs.recv("COMMAND_ACK", 5.0, lambda m: m.command == command)
        assert ack is not None, f"only {len(results)} of {count} ACKs for {command}"
        results.append(ack.result)
    return results


def test_retried_and_duplicated_commands_run_once_and_late_setpoints_are_ignored(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (sitl, gcs):
        gcs.connect()
        gcs.takeoff(10.0)
        link = gcs.conn.mav

        def frame(command: int, confirmation: int, *params: float) -> bytes:
            p = list(params) + [0.0] * (7 - len(params))
            return link.command_long_encode(1, 1, command, confirmation, *p).pack(link)

        # CONDITION_YAW +30 deg relative: the datagram twice, then a retry (confirmation 1)
        t0 = _now_ms(gcs)
        yaw0 = _yaw_target(gcs, t0)
        once = frame(mav.MAV_CMD_CONDITION_YAW, 0, 30.0, 0.0, 1.0, 1.0)
        gcs.conn.write(once)
        gcs.conn.write(once)
        gcs.conn.write(frame(mav.MAV_CMD_CONDITION_YAW, 1, 30.0, 0.0, 1.0, 1.0))
        assert _acks(gcs, mav.MAV_CMD_CONDITION_YAW, 3) == [mav.MAV_RESULT_ACCEPTED] * 3
        turned = math.remainder(_yaw_target(gcs, _now_ms(gcs)) - yaw0, math.tau)
        assert math.degrees(turned) == pytest.approx(30.0, abs=0.01)  # once, not 90
        # the same command again, new (confirmation 0, a new sequence number): it runs
        gcs.conn.write(frame(mav.MAV_CMD_CONDITION_YAW, 0, 30.0, 0.0, 1.0, 1.0))
        assert _acks(gcs, mav.MAV_CMD_CONDITION_YAW, 1) == [mav.MAV_RESULT_ACCEPTED]
        turned = math.remainder(_yaw_target(gcs, _now_ms(gcs)) - yaw0, math.tau)
        assert math.degrees(turned) == pytest.approx(60.0, abs=0.01)

        # NAV_TAKEOFF retried after lift-off: the first copy's ACCEPTED, not "already flying";
        # the same take-off sent anew is refused as ArduCopter refuses it
        gcs.conn.write(frame(mav.MAV_CMD_NAV_TAKEOFF, 1, 0, 0, 0, 0, 0, 0, 10.0))
        assert _acks(gcs, mav.MAV_CMD_NAV_TAKEOFF, 1) == [mav.MAV_RESULT_ACCEPTED]
        gcs.conn.write(frame(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10.0))
        assert _acks(gcs, mav.MAV_CMD_NAV_TAKEOFF, 1) == [mav.MAV_RESULT_FAILED]
        assert gcs.statustext("already flying")

        # setpoints stamped by the sender's clock: a late (older) one is ignored
        mask = 0b100111111000
        stamp = _now_ms(gcs)
        link.set_position_target_local_ned_send(stamp, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask,
                                                3.0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
        link.set_position_target_local_ned_send(stamp - 50, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask,
                                                -7.0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
        assert _target_n(gcs, _now_ms(gcs)) == pytest.approx(3.0)
        # an offset (LOCAL_OFFSET_NED) datagram twice moves the target once
        here_n = _now(gcs).x  # on its way to 3 m north, slowly
        offset = link.set_position_target_local_ned_encode(
            stamp + 100, 1, 1, mav.MAV_FRAME_LOCAL_OFFSET_NED, mask, 5.0, 0, 0, 0, 0, 0, 0, 0, 0,
            0, 0).pack(link)  # fmt: skip
        gcs.conn.write(offset)
        gcs.conn.write(offset)
        assert _target_n(gcs, _now_ms(gcs)) == pytest.approx(here_n + 5.0, abs=0.3)  # not + 10
    counters = _counters(sitl)
    assert counters.get("commands_repeated") == 3, counters  # two yaw copies, one take-off
    assert counters.get("targets_stale") == 2, counters  # the late one, the offset's copy


def _fleet(tmp_path, scenario, n: int):
    starts = start_positions(load_scenario(str(scenario)), n, 0)
    sitls = [SitlProcess(tmp_path, sysid=i + 1, speedup=SPEEDUP, extra=[
        "--scenario", str(scenario), f"--spawn={s[0]},{s[1]},0"])
        for i, s in enumerate(starts)]  # fmt: skip
    proxies = [ProxyProcess(s.port, seed=100 + s.sysid) for s in sitls]
    return sitls, proxies


def _gcs(scenario, proxies, out) -> subprocess.Popen:
    urls = [a for p in proxies for a in ("--vehicle", f"udpout:127.0.0.1:{p.port}")]
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", *urls, "--scenario", str(scenario),
         "--speedup", str(SPEEDUP), "--rerun", "off", "--zenoh", "off", "--out", str(out)],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip


def _check_landed_and_converged(gcs, summary, text):
    assert gcs.returncode == 0, text[-3000:]
    assert summary["converged"] is True, text[-3000:]
    assert summary["error_m"] < 0.5, summary
    for sysid, v in summary["vehicles"].items():  # all on the ground, the swarm's by LAND
        assert v["armed"] is False and (v["final_mode"] == "LAND" or not v["in_swarm"]), (sysid, v)


def _stop_fleet(gcs, proxies, sitls, lines, tmp_path) -> None:
    """Stop the GCS, the proxies and the vehicles; keep the GCS's stderr in gcs.stderr."""
    stop_process(gcs)
    for p in proxies:
        p.close()
    for s in sitls:
        s.close()
    (tmp_path / "gcs.stderr").write_text("".join(lines.text))


def _landed_and_converged(gcs, lines, out) -> tuple[str, dict]:
    """The GCS's stderr and summary, after :func:`_check_landed_and_converged`."""
    text = "".join(lines.text)
    summary = json.loads((out / "summary.json").read_text())
    _check_landed_and_converged(gcs, summary, text)
    return text, summary


def _proxy_figures(proxies) -> dict:
    total = sum((p.stats for p in proxies), start=type(proxies[0].stats)())
    sent = total["up_in"] + total["down_in"]
    dropped = total["up_dropped"] + total["down_dropped"]
    return {"datagrams": sent, "dropped": dropped, "dark": total["up_dark"] + total["down_dark"],
            "duplicated": total["up_duplicated"] + total["down_duplicated"],
            "duplicated_down": total["down_duplicated_frames"],
            "held": total["up_held"] + total["down_held"]}  # fmt: skip


def test_six_drones_on_lossy_links_converge_and_land(tmp_path):
    scenario = tmp_path / "six.toml"
    scenario.write_text(LOSSY_SCENARIO)
    out = tmp_path / "out"
    sitls, proxies = _fleet(tmp_path, scenario, 6)
    gcs = _gcs(scenario, proxies, out)
    lines = Lines(gcs.stderr)
    try:
        lines.until("mission: done", timeout_s=400)
        gcs.wait(timeout=60)
    finally:
        _stop_fleet(gcs, proxies, sitls, lines, tmp_path)
    _text, summary = _landed_and_converged(gcs, lines, out)
    figures = _proxy_figures(proxies)
    # the proxy did what it says: 20 % dropped (+- 3 sigma of a binomial), copies, holds
    n = figures["datagrams"]
    assert abs(figures["dropped"] / n - 0.2) < 3 * math.sqrt(0.2 * 0.8 / n), figures
    assert figures["duplicated"] > 0 and figures["held"] > 0, figures
    vehicles = summary["vehicles"].values()
    retries = sum(v["command_retries"] for v in vehicles)
    duplicates = sum(v["duplicates_ignored"] for v in vehicles)
    counters = [_counters(s) for s in sitls]
    stale = sum(c.get("targets_stale", 0) for c in counters)
    assert retries > 0 and stale > 0, (retries, stale)
    # the GCS ignored the proxy's copies of frames towards it, and nothing else (a few may
    # have come before their vehicle's first heartbeat, or been in flight at the end)
    assert 0.9 * figures["duplicated_down"] <= duplicates <= figures["duplicated_down"], figures
    # every reading is where it was taken: the field at its recorded place is its value (the
    # readings carry only their time; placed on the reported track, not moved on from the
    # last report: that was 84 % above 1e-6 relative, up to 3 %)
    rows = list(csv.DictReader((out / "samples.csv").open()))
    places = np.array([[float(r[k]) for k in ("n", "e", "d")] for r in rows])
    field = GaussianPlume().concentration_grid(places)
    mismatch = np.abs(np.array([float(r["concentration"]) for r in rows]) - field) / field
    assert np.median(mismatch) < 1e-5 and np.quantile(mismatch, 0.99) < 1e-3, mismatch.max()
    print(f"lossy links: error {summary['error_m']:.3f} m, {summary['iterations']} iterations, "
          f"{retries} command retries, {duplicates} duplicates ignored by the GCS, {stale} "
          f"late setpoints ignored by the vehicles, proxy {figures}, wall "
          f"{summary['wall_time_s']:.0f} s")  # fmt: skip


class DropOuts:
    """Radio drop-outs, one link at a time: first the last link's for LATE_DARK_WALL_S (from
    configure on), then each link in turn for DARK_WALL_S with GAP_WALL_S before each (one
    round), unless :meth:`stop` comes first. ``log``: (link index, wall start, wall end)."""

    def __init__(self, proxies):
        self.proxies = proxies
        self.log: list[tuple[int, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _dark(self, i: int, wall_s: float) -> None:
        start = time.monotonic()
        self.proxies[i].dark = True
        self._stop.wait(wall_s)
        self.proxies[i].dark = False
        self.log.append((i, start, time.monotonic()))

    def _run(self) -> None:
        self._dark(len(self.proxies) - 1, LATE_DARK_WALL_S)
        for i in range(len(self.proxies)):
            if self._stop.wait(GAP_WALL_S):
                return
            self._dark(i, DARK_WALL_S)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=DARK_WALL_S + 5.0)


def test_radio_drop_outs_on_lossy_links_vehicles_are_taken_back_and_all_land(tmp_path):
    scenario = tmp_path / "six.toml"
    scenario.write_text(DROP_OUT_SCENARIO)
    out = tmp_path / "out"
    sitls, proxies = _fleet(tmp_path, scenario, 6)
    gcs = _gcs(scenario, proxies, out)
    lines = Lines(gcs.stderr)
    drop_outs = DropOuts(proxies)
    try:
        lines.until("mission: configure", timeout_s=120)
        drop_outs.start()
        lines.until("vehicle 6 is back: rejoins the swarm", timeout_s=300)
        lines.until("mission: done", timeout_s=400)
        gcs.wait(timeout=60)
    finally:
        drop_outs.stop()
        _stop_fleet(gcs, proxies, sitls, lines, tmp_path)
    text, summary = _landed_and_converged(gcs, lines, out)
    assert "vehicle 6 answers: configuring it to join late" in text, text[-3000:]
    v6 = summary["vehicles"]["6"]
    assert v6["lost"] >= 1 and v6["rejoined_at_s"] and v6["samples"] > 0, v6
    failsafes = sum("GCS failsafe" in s.log.read_text() for s in sitls)
    taken_back = len(re.findall(r"vehicle \d+ is back in (BRAKE|LAND|RTL)", text))
    rejoined = sum(len(v["rejoined_at_s"]) for v in summary["vehicles"].values())
    assert len(drop_outs.log) >= 5, drop_outs.log
    assert failsafes >= 1 and taken_back >= 1, (failsafes, taken_back, text[-3000:])
    retries = sum(v["command_retries"] for v in summary["vehicles"].values())
    print(f"drop-outs: {len(drop_outs.log)} ({DARK_WALL_S * SPEEDUP:.0f} sim s each, the first "
          f"{LATE_DARK_WALL_S * SPEEDUP:.0f}), {failsafes} vehicles ran their GCS failsafe, "
          f"{taken_back} taken back from BRAKE/LAND/RTL, {rejoined} rejoins, {retries} command "
          f"retries, error {summary['error_m']:.3f} m, {summary['iterations']} iterations, "
          f"wall {summary['wall_time_s']:.0f} s, proxy {_proxy_figures(proxies)}")  # fmt: skip
