"""The ground station's flight log, ``OUT/flight.tlog`` (gcs/flight_log.py): the frames it
logs of its own (the search's figures, the event log) read back by mavutil with their sim
time, a resumed mission's log kept and written on, a failing disk that never stops the
flight, and a ground station killed with SIGKILL leaving a log read to within about a second
of the kill. That it holds every frame sent and received is checked against the vehicles'
own logs in tests/test_truth_separation.py (one run for both)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from mavclient import ROOT
from test_truth_log import read_all

from gcs.flight_log import FlightLog
from protocol.mavlink import frame, new_codec
from protocol.mavlink import mavlink as mav
from protocol.tlog import read_records

ITERATION = {"iteration": 7, "t": 42.5, "gbest_position_ned": [1.0, -2.0, -20.0],
             "gbest_concentration": 0.0125, "spread_m": 3.5, "min_separation_m": None,
             "status": "search"}  # fmt: skip


def test_the_search_and_the_event_log_are_frames_of_the_ground_station_at_sim_time(tmp_path):
    path = tmp_path / "flight.tlog"
    flight_log = FlightLog(path)
    vehicle = new_codec(3, 1)
    heartbeat = frame(mav.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3), vehicle)
    flight_log.received(new_codec(255, 190).parse_buffer(heartbeat))  # as it came in
    flight_log.sent(heartbeat + heartbeat)  # one send of two frames: two records
    flight_log("iteration", ITERATION)
    flight_log("iteration", {**ITERATION, "spread_m": float("nan")})  # a NaN is left out
    long_text = "vehicle 3 lost: " + "x" * 60  # past 50 bytes: two STATUSTEXT chunks
    flight_log("event", {"t": 43.0, "text": long_text})
    flight_log.close()
    msgs = read_all(path)
    by_type = [(m.get_type(), m.get_srcSystem()) for m in msgs]
    assert by_type[:3] == [("HEARTBEAT", 3)] * 3
    named = {m.name: m.value for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert named == {"pf_iter": 7.0, "pf_spread": 3.5, "pf_gbest": pytest.approx(0.0125)}
    assert all(m.time_boot_ms == 42500 for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT")
    vect = [m for m in msgs if m.get_type() == "DEBUG_VECT"]
    assert [(v.name, v.time_usec, v.x, v.y, v.z) for v in vect] == [
        ("pf_gbest", 42_500_000, 1.0, -2.0, -20.0)] * 2  # fmt: skip
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 2 and texts[0].id == texts[1].id != 0
    assert texts[0].text + texts[1].text == long_text
    assert texts[0].severity == mav.MAV_SEVERITY_WARNING
    assert {m.get_srcSystem() for m in msgs[3:]} == {255}


def test_a_resumed_mission_writes_on_after_the_log_it_had(tmp_path):
    path = tmp_path / "flight.tlog"
    first = FlightLog(path)
    first("event", {"t": 1.0, "text": "before the crash"})
    first.close()
    again = FlightLog(path, append=True)
    again("event", {"t": 2.0, "text": "resuming"})
    again.close()
    assert [m.text for m in read_all(path)] == ["before the crash", "resuming"]


def test_a_log_that_cannot_be_written_on_ends_and_the_caller_goes_on(tmp_path, caplog):
    flight_log = FlightLog(tmp_path / "flight.tlog")
    flight_log.writer._file.close()  # as a disk that fails from here on
    flight_log.writer._file = open(os.devnull, "rb")  # noqa: SIM115 - writing raises OSError
    flight_log("event", {"t": 1.0, "text": "x"})
    flight_log.writer.flush()
    flight_log("event", {"t": 2.0, "text": "y"})
    flight_log.close()
    assert flight_log.writer.failure is not None
    assert sum("flight goes on without it" in r.message for r in caplog.records) == 1


def test_a_ground_station_killed_mid_flight_leaves_its_log_to_within_a_second(tmp_path):
    """``plumefleet run`` free-running (5x), SIGKILLed in the search: flight.tlog
    reads back (a record cut by the kill ends it), and its last frame was stamped at most
    about a second before the kill (the writer hands its buffer on every half second)."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "plumefleet", "run", "--drones", "3", "--free-running",
           "--speedup", "5", "--out", str(out), "--rerun", "off", "--zenoh", "off"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    flight = out / "flight.tlog"
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            if flight.exists() and any(m.get_type() == "DEBUG_VECT" for m in read_all(flight)):
                break  # the search has begun
            time.sleep(1.0)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):  # its vehicles, if still there
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stderr.close()
    msgs = read_all(flight)
    assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in msgs)
    last = max(m._timestamp for m in msgs)
    assert killed_at - 1.5 < last <= killed_at + 0.01, (killed_at, last)
    assert len(read_records(flight.read_bytes())[0]) >= len(msgs)
