"""MAVLink 2 signing end to end (issue 11 item 9), with real processes and real frames.

- ``plumefleet run --signing`` makes a key (OUT/signing.key, mode 0600) and flies with it.
- A signed vehicle obeys no one without the key: unsigned and wrongly signed commands
  (arm, mode, parameter, position target, disarm) change nothing, while the key holder's
  same commands work; captured signed frames replayed later are refused by the signing
  spec's time-stamp rule (an older stamp than its stream's last one, or for a new stream a
  stamp over a minute old), and a forged frame stamped far ahead does not lock the key
  holder out (protocol/signing.py).
- A signed ground station ignores unsigned telemetry, even from a sysid of its fleet.
"""

from __future__ import annotations

import json
import re
import stat
import subprocess
import sys
import time

import pytest
from mavclient import (
    ROOT,
    TWO_DRONES,
    Gcs,
    SitlProcess,
    free_udp_port,
    run_plumefleet,
    spawn_args,
    stop_process,
)
from pymavlink import mavutil

from protocol.mavlink import mavlink as mav
from protocol.signing import create_signing_key, signing_now

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
FORCE_DISARM = 21196  # param2 of COMPONENT_ARM_DISARM: disarm even in flight
SHORT_SEARCH = TWO_DRONES.replace("max_iterations = 150", "max_iterations = 6")
UNKNOWN_MODEL = '[estimate]\nunknown = ["sigma", "wind_direction"]\n'


def write_key(path, key: bytes = KEY):
    path.write_bytes(key)
    path.chmod(0o600)
    return path


def codec(key: bytes, sysid: int, stamp: int):
    """A bare pymavlink codec signing with ``key`` from time stamp ``stamp`` (10 us units)."""
    c = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    c.signing.secret_key, c.signing.sign_outgoing, c.signing.timestamp = key, True, stamp
    return c


def param_set(value: float, target: int = 1):
    return mav.MAVLink_param_set_message(target, 1, b"ANGLE_MAX", value, mav.MAV_PARAM_TYPE_REAL32)


def angle_max(owner: Gcs) -> float:
    """ANGLE_MAX (centidegrees) as the key holder reads it, after the echoes of earlier
    sets have been drained."""
    owner.recv("NO_SUCH_MESSAGE", 0.5)
    msg = owner.param("ANGLE_MAX")
    assert msg is not None, "the key holder gets no PARAM_VALUE"
    return msg.param_value


def set_angle(owner: Gcs, value: float) -> bool:
    """The key holder sets ANGLE_MAX; True once the vehicle echoes the new value."""
    owner.conn.mav.param_set_send(1, 1, b"ANGLE_MAX", value, mav.MAV_PARAM_TYPE_REAL32)
    echo = owner.recv("PARAM_VALUE", 5.0,
                      lambda m: m.param_id == "ANGLE_MAX" and m.param_value == value)  # fmt: skip
    return echo is not None


def heartbeat(owner: Gcs):
    return owner.recv("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)


def armed(hb) -> bool:
    return bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def test_run_with_signing_makes_a_private_key_and_flies_with_it(tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_SEARCH + UNKNOWN_MODEL)  # the same run checks [estimate] wiring
    out = tmp_path / "out"
    result = run_plumefleet("run", "--signing", "--scenario", str(scenario), "--speedup", "5",
                            "--rerun", "off", "--zenoh", "off", "--out", str(out),
                            timeout=300)  # fmt: skip
    key_file = out / "signing.key"
    assert f"-- signing: key in {key_file} (mode 0600)" in result.stderr
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600 and len(key_file.read_bytes()) == 32
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None, result.stderr[-3000:]
    assert summary["signed"] is True and summary["iterations"] == 6
    estimate = summary["source_estimate"]  # fitted without the true sigmas and wind
    assert {"sigma_y_m", "sigma_z_m", "wind_to_deg"} <= set(estimate["fitted"])
    assert "sigma_y_m" not in estimate["given"] and "wind_to_deg" not in estimate["given"]
    # the ground station hears only signed frames: the vehicles had the key
    for v in summary["vehicles"].values():
        assert v["samples"] > 0 and v["final_mode"] == "LAND" and v["armed"] is False


def test_each_key_is_new_and_private(tmp_path):
    path = tmp_path / "signing.key"
    path.write_bytes(KEY)
    path.chmod(0o644)  # a readable key left from before is replaced
    first = create_signing_key(path)
    assert path.read_bytes() == first != KEY and len(first) == 32
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert create_signing_key(path) != first
    assert [p.name for p in tmp_path.iterdir()] == ["signing.key"]  # no temporary left


def test_without_the_key_nobody_commands_a_signed_vehicle_and_replays_are_refused(tmp_path):
    sitl = SitlProcess(tmp_path, speedup=5.0,
                       extra=["--signing-key", str(write_key(tmp_path / "key"))])  # fmt: skip
    owner = Gcs(sitl.port, signing_key=KEY)
    unsigned = Gcs(sitl.port)  # same sysid 255 as the owner: an impostor
    wrong = Gcs(sitl.port, signing_key=OTHER_KEY)
    rejected_sent = 0
    try:
        owner.connect()
        assert owner.position(20.0) is not None  # the position estimate is ready
        start_angle = angle_max(owner)
        for outsider in (unsigned, wrong):
            outsider.target = 1
            assert outsider.set_mode(4) is None  # GUIDED: dropped, so never acknowledged
            assert outsider.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=1.0) is None
            outsider.conn.mav.param_set_send(1, 1, b"ANGLE_MAX", 1000.0, mav.MAV_PARAM_TYPE_REAL32)
            rejected_sent += 3
        hb = heartbeat(owner)
        assert hb.custom_mode == 0 and not armed(hb)  # still STABILIZE, disarmed
        assert angle_max(owner) == start_angle
        # the key holder's same commands work
        hover = owner.takeoff(5.0)
        assert hover is not None
        for outsider in (unsigned, wrong):
            for _ in range(5):
                outsider.goto(15.0, 15.0, -12.0)
                outsider.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM, timeout=0.2)
                outsider.command(mav.MAV_CMD_DO_SET_MODE, 1, 9, timeout=0.2)  # LAND
                rejected_sent += 3
        for _ in range(20):  # it holds where the owner put it
            pos = owner.position()
            assert abs(pos.x - hover.x) < 0.5 and abs(pos.y - hover.y) < 0.5
            assert abs(pos.z + 5.0) < 0.5
        hb = heartbeat(owner)
        assert hb.custom_mode == 4 and armed(hb)

        # a captured frame of the owner's, replayed after the owner moved on: refused
        captured = param_set(2500.0).pack(owner.conn.mav)
        owner.conn.write(captured)
        assert angle_max(owner) == 2500.0
        assert set_angle(owner, 3500.0)
        unsigned.conn.write(captured)  # from another address
        owner.conn.write(captured)  # and from the owner's own
        rejected_sent += 2
        assert angle_max(owner) == 3500.0
        # captured two minutes ago on a stream the vehicle has not seen: over a minute old
        old = codec(KEY, 250, signing_now() - 12_000_000)
        unsigned.conn.write(param_set(1500.0).pack(old))
        rejected_sent += 1
        assert angle_max(owner) == 3500.0
        fresh = codec(KEY, 251, signing_now())  # the same, stamped now: accepted
        unsigned.conn.write(param_set(1500.0).pack(fresh))
        assert angle_max(owner) == 1500.0
        # a forged frame in the owner's name stamped ten days ahead changes nothing, and
        # the owner's next frame (stamped now) is still accepted
        forged = codec(OTHER_KEY, 255, signing_now() + 10 * 86400 * 100_000)
        unsigned.conn.write(param_set(1000.0).pack(forged))
        rejected_sent += 1
        assert set_angle(owner, 4000.0)
    finally:
        for client in (owner, unsigned, wrong):
            client.close()
        sitl.close()
    counts = re.findall(r"'signing_rejected': (\d+)", sitl.log.read_text())
    assert counts and int(counts[-1]) >= rejected_sent  # (the outsiders' heartbeats too)


def test_signed_ground_station_ignores_unsigned_telemetry(tmp_path):
    """Two signed vehicles send to a listening signed GCS; an impostor sends it unsigned
    heartbeats and gas readings (1000, far above the plume's 0.0018) as vehicle 1 and as a
    vehicle 3: the swarm is vehicles 1 and 2, and no impostor reading counts."""
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_SEARCH)
    key = write_key(tmp_path / "key")
    port = free_udp_port()
    sitls = [SitlProcess(tmp_path, sysid=i + 1, speedup=5.0, extra=[
                "--mavlink", f"udpout:127.0.0.1:{port}", "--scenario", str(scenario), spawn,
                "--signing-key", str(key)])
             for i, spawn in enumerate(spawn_args(scenario, 2))]  # fmt: skip
    out = tmp_path / "out"
    gcs = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", "--vehicle", f"udpin:127.0.0.1:{port}",
         "--vehicles", "2", "--signing-key", str(key), "--scenario", str(scenario),
         "--speedup", "5", "--rerun", "off", "--zenoh", "off", "--out", str(out)],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    impostors = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=s,
                                            source_component=1) for s in (1, 3)]  # fmt: skip
    sent = 0
    try:
        for imp in impostors:
            imp.port.bind(("127.0.0.1", 0))
        while gcs.poll() is None and sent < 4000:
            for imp in impostors:
                imp.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4,
                                       mav.MAV_STATE_ACTIVE)  # fmt: skip
                imp.mav.named_value_float_send(0, b"PLUME", 1000.0)
                sent += 2
            time.sleep(0.02)
        stderr = gcs.communicate(timeout=300)[1]
    finally:
        stop_process(gcs)
        for imp in impostors:
            imp.close()
        for s in sitls:
            s.close()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None, stderr[-3000:]
    assert summary["signed"] is True and set(summary["vehicles"]) == {"1", "2"}
    assert 0.0 < summary["best_concentration"] < 0.002
    decode = summary["link_decode"][f"udpin:127.0.0.1:{port}"]
    assert decode["bad_data"]["bad signature"] >= min(sent, 100)
    assert "vehicle 3" not in stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--signing-key", "missing.key"],
            "missing.key: cannot read signing key: No such file or directory",
        ),
        (
            ["--signing-key", "short.key"],
            "short.key: a signing key is exactly 32 bytes, this file has 9",
        ),
    ],
)
def test_a_bad_key_file_is_one_line_and_exit_2(tmp_path, args, message):
    (tmp_path / "short.key").write_bytes(b"too short")
    result = run_plumefleet("gcs", "--vehicle", "udpout:127.0.0.1:9", *args, "--rerun", "off",
                            "--zenoh", "off", "--out", str(tmp_path / "out"),
                            cwd=tmp_path)  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"plumefleet gcs: error: {message}"]
