"""An ``--out`` that cannot be written is one line and exit 2 before anything starts; a disk
that fills in flight is one event and the mission flies on and lands; samples.csv holds only
whole rows, up to the last iteration, after a kill -9 of the ground station.

The tests run as root, where file modes do not stop writes: the unwritable places are a path
below a regular file, /sys, and (in a user and mount namespace, ``unshare -rm``, when the
machine allows one) a read-only bind mount and a 20 KiB tmpfs that really fills up."""

from __future__ import annotations

import asyncio
import csv
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavclient import ROOT, TWO_DRONES, free_udp_port, pids_with_args, stop_process

from gcs.disk_worker import DiskWorker
from gcs.launcher import free_tcp_port
from gcs.link.vehicle_link import GasSample
from gcs.loop_stall import PERIOD_WALL_S, LoopStallMeter
from gcs.outputs import OutputError, SamplesWriter, write_summary
from protocol.scenario import load_scenario

PLUMEFLEET = [sys.executable, "-m", "gcs.cli"]
QUIET = ["--rerun", "off", "--zenoh", "off"]


def _can_unshare() -> bool:
    try:
        probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs none /mnt"],
                               capture_output=True, timeout=10)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


needs_unshare = pytest.mark.skipif(not _can_unshare(), reason="no user+mount namespaces here")


@pytest.fixture
def scenario(tmp_path) -> Path:
    path = tmp_path / "two.toml"
    path.write_text(TWO_DRONES)
    return path


def _in_namespace(setup: str, args: list[str], timeout: float, after: str = ""):
    """``plumefleet ARGS`` after the shell ``setup`` (mounts) in a new user and mount
    namespace, then ``after``; its stdout holds the shell's output, stderr plumefleet's."""
    script = f"{setup} && {shlex.join([*PLUMEFLEET, *args])}; rc=$?; {after} exit $rc"
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)  # fmt: skip


def _assert_one_line_exit_2(proc: subprocess.CompletedProcess, command: str, why: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(rf"plumefleet {command}: error: --out \S+: cannot write there: {why}",
                        lines[0]), lines[0]  # fmt: skip


def _command(command: str, out: Path, scenario: Path) -> list[str]:
    if command == "view":
        return ["view", "--zenoh", f"tcp/127.0.0.1:{free_tcp_port()}", "--rerun",
                f"save:{out.parent / 'view.rrd'}", "--out", str(out)]  # fmt: skip
    where = (["--drones", "2"] if command == "run"
             else ["--vehicle", f"udpout:127.0.0.1:{free_udp_port()}"])  # fmt: skip
    return [command, *where, "--scenario", str(scenario), "--speedup", "10", "--out", str(out),
            *QUIET]  # fmt: skip


@pytest.mark.parametrize("command", ["run", "gcs", "view"])
@pytest.mark.parametrize(
    ("place", "why"),
    [("below a file", "Not a directory"), ("a file", "not a directory"),
     ("under /sys", "Operation not permitted")],
)  # fmt: skip
def test_an_unwritable_out_is_one_line_and_exit_2_and_nothing_starts(
    tmp_path, scenario, command, place, why
):
    (tmp_path / "file").write_text("not a directory\n")
    out = {"below a file": tmp_path / "file" / "out", "a file": tmp_path / "file",
           "under /sys": Path(f"/sys/plumefleet-test-{os.getpid()}/out")}[place]  # fmt: skip
    proc = subprocess.run([*PLUMEFLEET, *_command(command, out, scenario)], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)  # fmt: skip
    _assert_one_line_exit_2(proc, command, why)
    assert proc.stdout == ""  # no result line: nothing flew
    assert pids_with_args("sitl", str(out)) == []


@needs_unshare
@pytest.mark.parametrize("command", ["run", "gcs", "view"])
def test_a_read_only_out_is_one_line_and_exit_2(tmp_path, scenario, command):
    ro = tmp_path / "ro"
    ro.mkdir()
    mount = f"mount --bind {ro} {ro} && mount -o remount,ro,bind {ro}"
    out = ro / "out"
    proc = _in_namespace(mount, _command(command, out, scenario), timeout=60)
    _assert_one_line_exit_2(proc, command, "Read-only file system")
    assert not out.exists()


def _read_samples(path: Path) -> list[list[str]]:
    """samples.csv's rows after its header; every row whole (6 numeric fields)."""
    text = path.read_text()
    assert text == "" or text.endswith("\n"), f"half a row at the end: {text[-80:]!r}"
    rows = list(csv.reader(text.splitlines()))
    assert rows[0] == list(SamplesWriter.COLUMNS)
    for row in rows[1:]:
        assert len(row) == 6, row
        [float(x) for x in row]  # every field a number
    return rows[1:]


@needs_unshare
def test_a_disk_that_fills_in_flight_is_one_event_and_the_mission_lands(tmp_path, scenario):
    """A 20 KiB tmpfs as --out: samples.csv fills it mid-search, summary.json cannot be
    written at the end. One event each, the mission flies on to the landing, exit 1 with
    one line, and samples.csv ends with a whole row."""
    full = tmp_path / "full"
    full.mkdir()
    out = full / "out"
    copy = tmp_path / "samples.csv"
    proc = _in_namespace(f"mount -t tmpfs -o size=20k tmpfs {full}",
                         ["run", "--drones", "2", "--scenario", str(scenario), "--speedup",
                          "10", "--out", str(out), *QUIET],
                         timeout=600, after=f"cp {out / 'samples.csv'} {copy};")  # fmt: skip
    err = proc.stderr
    assert "Traceback" not in err, err
    assert err.count("-- samples.csv: disk full; later samples are not written") == 1, err
    assert "-- all vehicles landed and disarmed" in err, err
    assert err.index("samples.csv: disk full") < err.index("mission: source estimate"), err
    assert proc.returncode == 1, err
    assert err.strip().splitlines()[-1] == (
        f"plumefleet run: error: summary.json: cannot write {out / 'summary.json'}: disk full"
    )
    rows = _read_samples(copy)
    # what fitted before the disk was full is kept (the vehicles' truth logs share the disk)
    assert len(rows) > 10


def test_samples_csv_on_dev_full_is_one_event_and_the_summary_says_so(tmp_path, scenario):
    """samples.csv a link to /dev/full (ENOSPC at the first write): the mission flies as
    ever and summary.json records the error."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "samples.csv").symlink_to("/dev/full")
    proc = subprocess.run([*PLUMEFLEET, "run", "--drones", "2", "--scenario", str(scenario),
                           "--speedup", "10", "--out", str(out), *QUIET], capture_output=True,
                          text=True, timeout=600, cwd=ROOT)  # fmt: skip
    err = proc.stderr
    assert "Traceback" not in err, err
    assert err.count("samples.csv: disk full; later samples are not written") == 1, err
    assert "-- all vehicles landed and disarmed" in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples_error"] == "samples.csv: disk full; later samples are not written"
    assert summary["converged"] is True and proc.returncode == 0, err
    assert sum(v["samples"] for v in summary["vehicles"].values()) > 100  # counted all the same


def test_write_summary_on_a_full_disk_raises_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text('{"old": true}\n')
    (tmp_path / "summary.json.tmp").symlink_to("/dev/full")
    with pytest.raises(OutputError, match=r"^summary.json: cannot write .*: disk full$"):
        write_summary(path, {"new": True})
    assert json.loads(path.read_text()) == {"old": True}
    assert not os.path.lexists(tmp_path / "summary.json.tmp")


def test_a_disk_that_takes_seconds_to_fsync_does_not_stall_the_event_loop(tmp_path, monkeypatch):
    """Every fsync takes 2 s (a disk other programs keep busy): on the DiskWorker's thread the
    event loop runs on meanwhile (on the loop, a loaded CI run once sent no GCS heartbeat for
    3.8 s and a vehicle landed by its GCS failsafe), and once drained the file holds the
    header and the rows in the order handed over."""
    real_fsync = os.fsync

    def slow_fsync(fd: int) -> None:
        time.sleep(2.0)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", slow_fsync)
    disk = DiskWorker()
    writer = SamplesWriter(tmp_path / "samples.csv", disk=disk)  # the header: one slow write

    async def fly() -> tuple[int, int, int]:
        for t in (0.5, 0.7):
            writer.write(1, [GasSample(t, (1.0, 2.0, -3.0), 0.25)])
            writer.flush()  # handed over: returns at once
        sizes = writer.durable_bytes, writer.bytes_written
        drained = asyncio.get_running_loop().run_in_executor(None, disk.close)
        ticks = 0
        while not drained.done():  # the loop's own work while the disk takes ~6 s
            await asyncio.sleep(0.01)
            ticks += 1
        return ticks, *sizes

    ticks, durable_before, queued_before = asyncio.run(fly())
    writer.close()  # a new disk thread closes the file; disk.close waits for it
    disk.close()
    assert ticks >= 20, ticks  # the inline writer blocked the loop for every fsync: ~1 tick
    size = (tmp_path / "samples.csv").stat().st_size
    text = (tmp_path / "samples.csv").read_text()
    assert durable_before < queued_before == size
    assert text.splitlines() == ["t,sysid,n,e,d,concentration",
                                 "0.500,1,1.0000,2.0000,-3.0000,0.25",
                                 "0.700,1,1.0000,2.0000,-3.0000,0.25"]  # fmt: skip
    assert writer.durable_bytes == writer.bytes_written == size


def test_the_loop_stall_meter_sees_a_loop_held_between_two_naps():
    """A synchronous 0.3 s wait on the loop (what an fsync there was) shows in
    gcs_loop_stall_max_ms, though no nap of the mission's own overran."""

    async def fly() -> float:
        meter = LoopStallMeter()
        task = asyncio.create_task(meter.run())
        await asyncio.sleep(0.12)  # the meter is napping
        time.sleep(0.3)  # the loop held
        await asyncio.sleep(0.12)
        task.cancel()
        return meter.max_s

    assert asyncio.run(fly()) >= 0.3 - PERIOD_WALL_S - 0.01  # the hold, less the nap under way


def test_samples_writer_reports_once_and_counts_on(tmp_path):
    (tmp_path / "samples.csv").symlink_to("/dev/full")
    errors: list[str] = []
    writer = SamplesWriter(tmp_path / "samples.csv", on_error=errors.append)
    for t in range(3):
        writer.write(1, [GasSample(float(t), (1.0, 2.0, -3.0), 0.5)])
        writer.flush()
    writer.close()
    assert errors == ["samples.csv: disk full; later samples are not written"]
    assert writer.rows == 3


def test_kill_9_of_the_gcs_mid_search_leaves_whole_rows_up_to_its_last_iteration(
    tmp_path, scenario
):
    """The iteration line is printed after that iteration's rows were fsynced: after a
    kill -9 the file has whole rows up to that iteration's sim time."""
    out = tmp_path / "out"
    cmd = [*PLUMEFLEET, "run", "--drones", "2", "--scenario", str(scenario), "--speedup", "10",
           "--out", str(out), *QUIET]  # fmt: skip
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)  # fmt: skip
    try:
        last_t = None
        for line in run.stderr:
            if m := re.match(r"iteration +(\d+)/\d+ +t +([\d.]+) s", line):
                last_t = float(m.group(2))
                if int(m.group(1)) == 8:
                    run.send_signal(signal.SIGKILL)
                    break
        assert last_t is not None, "no iteration reached"
        run.wait(30)
    finally:
        stop_process(run)
        for pid in pids_with_args("sitl", str(out)):  # its vehicles (they also get SIGTERM)
            os.kill(pid, signal.SIGTERM)
    assert run.returncode == -signal.SIGKILL
    rows = _read_samples(out / "samples.csv")
    period = load_scenario(str(scenario)).pso.period_s
    assert max(float(r[0]) for r in rows) >= last_t - period
    assert {r[1] for r in rows} == {"1", "2"}


@needs_unshare
def test_a_recording_that_fills_the_disk_leaves_the_mission_flying(tmp_path, scenario):
    """The Rerun child's file writer hits a full 200 KiB tmpfs: a warning that the recording
    is incomplete, no traceback from the child, and the mission lands."""
    full = tmp_path / "full"
    full.mkdir()
    out = full / "out"
    proc = _in_namespace(f"mount -t tmpfs -o size=200k tmpfs {full}",
                         ["run", "--drones", "2", "--scenario", str(scenario), "--speedup",
                          "10", "--out", str(out), "--rerun", f"save:{out / 'recording.rrd'}",
                          "--zenoh", "off"], timeout=600)  # fmt: skip
    err = proc.stderr
    assert "Traceback" not in err, err
    assert f"{out / 'recording.rrd'} is incomplete" in err, err
    assert "-- all vehicles landed and disarmed" in err, err


def test_the_loop_stall_meter_s_99th_percentile_counts_the_short_naps_too():
    meter = LoopStallMeter()
    meter.naps, meter.held_s = 100, [0.5, 0.2]  # 98 naps on time, two held
    assert meter.p99_s() == 0.2  # the 99th of 100, sorted (nearest rank)
    meter.naps = 300  # 298 on time: the 297th of 300 overran nothing
    assert meter.p99_s() == 0.0
    meter.naps, meter.held_s = 100, [0.01 * k for k in range(1, 101)]  # every nap held
    assert meter.p99_s() == pytest.approx(0.99)
