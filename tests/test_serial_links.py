"""The links a real flight controller or ArduCopter SITL uses: a TCP server (``tcpin``), a
serial port (over pseudo-terminals) and one 57,600-baud telemetry radio carrying six vehicles.
"""

import json
import socket
import statistics
import subprocess
import sys
import time

from mavclient import (
    ROOT,
    TWO_DRONES,
    SitlProcess,
    free_udp_port,
    run_plumefleet,
    spawn_args,
    stop_process,
)
from ptybridge import PtyCable, Radio
from pymavlink import mavutil

from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec


def heartbeat_from(conn, sysid: int, timeout: float = 15.0):
    return conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout,
                           condition=f"HEARTBEAT.get_srcSystem() == {sysid}")  # fmt: skip


def test_tcpin_serves_clients_that_come_and_go_and_frames_split_across_reads(tmp_path):
    port = free_udp_port()  # a free number; TCP binds it below
    sitl = SitlProcess(tmp_path, sysid=7, extra=["--mavlink", f"tcpin:127.0.0.1:{port}"])
    try:
        conn = None
        for _ in range(100):  # the server is up when a connection is accepted
            try:
                conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                                  autoreconnect=False)  # fmt: skip
                break
            except OSError:
                time.sleep(0.1)
        assert conn is not None
        assert heartbeat_from(conn, 7) is not None
        conn.close()  # the first client leaves ...
        time.sleep(0.5)
        assert sitl.proc.poll() is None  # ... and the vehicle carries on
        # a second and third client at once, each answered
        a = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
        b = socket.create_connection(("127.0.0.1", port))
        try:
            assert heartbeat_from(a, 7) is not None
            a.mav.param_request_read_send(7, 1, b"SYSID_THISMAV", -1)
            value = a.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            assert value is not None and value.param_value == 7.0
            # one COMMAND_LONG written in two pieces, 0.3 s apart: decoded whole
            frame = mav.MAVLink_command_long_message(
                7, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                0, 0, 0, 0, 0, 0).pack(new_codec(255, 190))  # fmt: skip
            b.sendall(frame[:9])
            time.sleep(0.3)
            b.sendall(frame[9:])
            decoder, ack, end = new_codec(255, 190), None, time.monotonic() + 5
            b.settimeout(0.5)
            while ack is None and time.monotonic() < end:
                try:
                    data = b.recv(65536)
                except TimeoutError:
                    continue
                for msg in decoder.parse_buffer(data) or []:
                    if (msg.get_type() == "COMMAND_ACK"
                            and msg.command == mav.MAV_CMD_REQUEST_MESSAGE):  # fmt: skip
                        ack = msg
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        finally:
            a.close()
            b.close()
        assert sitl.proc.poll() is None
    finally:
        sitl.close()
    log = sitl.log.read_text()
    assert "up on tcpin" in log and "Traceback" not in log


def test_bad_link_urls_are_one_line_errors(tmp_path):
    for url, needle in [("serial:/dev/nonexistent-tty:57600", "cannot open"),
                        ("serial:/dev/ttyUSB0:fast", "expected"),
                        ("tcpin:127.0.0.1:99999", "port out of range")]:  # fmt: skip
        result = run_plumefleet("sitl", "--sysid", "1", "--mavlink", url,
                                "--params", str(tmp_path / "p.json"), timeout=30)  # fmt: skip
        assert result.returncode == 2, result.stderr
        assert needle in result.stderr and len(result.stderr.strip().splitlines()) == 1
    result = run_plumefleet("gcs", "--vehicle", "serial:/dev/nonexistent-tty:57600",
                            "--rerun", "off", "--zenoh", "off", "--out", str(tmp_path / "o"),
                            timeout=60)  # fmt: skip
    assert result.returncode == 2 and "cannot open serial:/dev/nonexistent-tty" in result.stderr


def test_gcs_flies_two_vehicles_each_on_its_own_serial_cable(tmp_path):
    scenario = tmp_path / "two.toml"
    scenario.write_text(TWO_DRONES)
    cables = [PtyCable(), PtyCable()]
    sitls = [
        SitlProcess(tmp_path, sysid=i + 1, extra=[
            "--mavlink", f"serial:{cable.paths[0]}:115200", "--scenario", str(scenario), spawn])
        for i, (cable, spawn) in enumerate(zip(cables, spawn_args(scenario, 2), strict=True))
    ]  # fmt: skip
    out = tmp_path / "out"
    try:
        result = run_plumefleet(
            "gcs", *(a for c in cables for a in ("--vehicle", f"serial:{c.paths[1]}:115200")),
            "--scenario", str(scenario), "--speedup", "5", "--sensor", "model",
            "--rerun", "off", "--zenoh", "off", "--out", str(out), timeout=400)  # fmt: skip
    finally:
        for s in sitls:
            s.close()
        for c in cables:
            c.close()
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True and summary["error_m"] <= 0.5
    assert set(summary["vehicles"]) == {"1", "2"}
    assert all(c.bytes[0] > 10_000 and c.bytes[1] > 1_000 for c in cables)  # both ways
    # each cable is its own 115200-baud link: 8640 B/s with headroom, one vehicle each
    for sysid in (1, 2):
        assert f"link budget: vehicles [{sysid}] share 8640 B/s" in result.stderr
    for s in sitls:
        assert "up on serial" in s.log.read_text()


def test_a_link_baud_in_the_scenario_budgets_every_link_and_says_when_it_cannot_fit(tmp_path):
    scenario = tmp_path / "slow.toml"
    scenario.write_text(TWO_DRONES + "[link]\nbaud = 1200\n")
    sitls = [SitlProcess(tmp_path, sysid=i + 1, extra=["--scenario", str(scenario), spawn])
             for i, spawn in enumerate(spawn_args(scenario, 2))]  # fmt: skip
    gcs = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", *(a for s in sitls for a in (
            "--vehicle", f"udpout:127.0.0.1:{s.port}")), "--scenario", str(scenario),
         "--speedup", "5", "--sensor", "model", "--rerun", "off", "--zenoh", "off",
         "--out", str(tmp_path / "out")],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    lines = []
    try:
        for line in gcs.stderr:
            lines.append(line)
            if "mission: guided" in line:
                break
    finally:
        stop_process(gcs)
        for s in sitls:
            s.close()
    problems = [x for x in lines if "link budget:" in x]
    # two links (one URL each), one vehicle on each: 5 x (2 x 40 + 63 + 65) = 1040 B/s at
    # the floors, against 1200 / 10 x 0.75 = 90
    assert len(problems) == 2, "".join(lines)
    assert all("1 vehicle(s) at speedup 5 need 1040 B/s" in x and "carries 90 B/s" in x
               for x in problems)  # fmt: skip


def test_six_vehicles_on_one_57600_baud_radio_stay_under_its_rate_and_converge(tmp_path):
    """A SiK-like radio (tests/ptybridge.py Radio) carries six UDP sitls to the GCS's one
    serial port. The vehicles run at speedup 2: sim time is twice wall time, so every
    stream costs twice as much per wall second, and the budget is sized for that."""
    speedup = "2"
    radio = Radio(57600)
    sitls = [
        SitlProcess(tmp_path, sysid=i + 1, speedup=float(speedup), extra=[
            "--mavlink", f"udpout:127.0.0.1:{radio.port}", spawn])
        for i, spawn in enumerate(spawn_args("paper", 6))
    ]  # fmt: skip
    out = tmp_path / "out"
    gcs = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", "--vehicle", f"serial:{radio.path}:57600",
         "--vehicles", "6", "--speedup", speedup, "--sensor", "model", "--rerun", "off",
         "--zenoh", "off", "--out", str(out)],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    lines, configured = [], None
    try:
        for line in gcs.stderr:
            lines.append(line)
            if configured is None and "mission: guided" in line:
                configured = radio.second()  # the rates are set: the budget applies
        gcs.wait(timeout=900)
    finally:
        stop_process(gcs)
        for s in sitls:
            s.close()
        radio.close()
    stderr = "".join(lines)
    assert gcs.returncode == 0, stderr[-3000:]
    assert configured is not None
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True and summary["error_m"] <= 0.5, summary
    assert "link budget: vehicles [1, 2, 3, 4, 5, 6] share 4320 B/s" in stderr
    # what the radio carried: never more than its air rate in any whole second
    seconds = sorted(radio.carried)[1:-1]  # the first and last seconds are partial
    carried = [radio.carried[s] for s in seconds]
    assert max(carried) <= 5760 + radio.burst_bytes, max(carried)
    # what was offered to it once the GCS had set the rates (the vehicles' boot defaults
    # before that are not the GCS's to shape): within the rate, on average and nearly always
    settled = [radio.offered.get(s, 0) for s in seconds if s > configured]
    lost = sum(n for s, n in radio.dropped_at.items() if s > configured)
    mean = statistics.mean(settled)
    print(f"radio: carried max {max(carried)} B/s; offered after configure: mean {mean:.0f} "
          f"B/s, max {max(settled)} B/s over {len(settled)} s, {lost} frames dropped; "
          f"before: {sum(radio.dropped) - lost} dropped")  # fmt: skip
    assert max(settled) <= 5760, settled
    assert mean <= 5760 * 0.8, mean
    assert lost <= 5, lost
