"""``plumefleet separation OUT`` (gcs/truth_separation.py): the closest approach of two
airborne vehicles from the vehicles' truth logs. The maths on hand-made logs written through
the vehicle's own writer (sitl/truth_log.py) with known tracks: different origins, landed
vehicles left out, both time bases, interpolation between samples, the phase; then a real
``plumefleet run`` whose logs mavutil reads and whose figure matches summary.json's."""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from mavclient import run_plumefleet
from pymavlink import mavutil

from gcs.truth_separation import SeparationError, closest_approach, describe, read_track
from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav
from protocol.tlog import TRUTH_COMPONENT_ID
from sitl.truth_log import TruthLog

ORIGIN = (-35.363261, 149.165230, 584.0)
W0 = 1_800_000_000.0  # the wall clock (Unix s) when vehicle 1's log starts
STEP_S = 0.04  # 25 Hz
SAMPLES = 501  # 0 .. 20 s of sim time
IN_AIR = mav.MAV_LANDED_STATE_IN_AIR
PHASES = [
    {"phase": "take off", "t": 0.0, "wall_unix_s": W0},
    {"phase": "search", "t": 5.0, "wall_unix_s": W0 + 5.0},
    {"phase": "land", "t": 15.0, "wall_unix_s": W0 + 12.0},
]


def write_log(out: Path, sysid: int, origin, track, wall0: float, landed=IN_AIR) -> Path:
    """``OUT/logs/vehicle-SYSID.tlog`` through the vehicle's writer: at sim times k * STEP_S,
    the local NED position ``track(t)`` about ``origin``, stamped ``wall0 + t`` (wall s), with
    ``landed`` (a MAV_LANDED_STATE, or a function of t giving one), and a frame "sent" between
    samples as a vehicle's would be."""
    path = out / "logs" / f"vehicle-{sysid}.tlog"
    log = TruthLog(path, sysid)
    sent = mav.MAVLink(None, sysid, 1)
    for k in range(SAMPLES):
        t = k * STEP_S
        n, e, d = track(t)
        state = (n, e, d, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        log.sample(t, state, origin, landed(t) if callable(landed) else landed, wall0 + t)
        heartbeat = mav.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3)
        log.write(heartbeat.pack(sent), wall_s=wall0 + t + 0.01)
    log.close()
    return path


def v1(t: float):  # north at 1 m/s, 10 m up
    return t, 0.0, -10.0


def v2_common(t: float):  # beside v1's line, 2 m east of it at t = 10 s and further after/before
    return t, 2.0 + 0.3 * abs(t - 10.0), -10.0


ORIGIN_2 = geodetic_from_ned(ORIGIN, 30.0, -40.0, 2.0)  # vehicle 2's own origin, elsewhere


def v2_local(t: float):  # the same track in vehicle 2's frame (its origin at (30, -40, 2))
    n, e, d = v2_common(t)
    return n - 30.0, e + 40.0, d - 2.0


@pytest.fixture
def fleet(tmp_path):
    """Four logs: 1 and 2 airborne (2 about another origin and 3 s later on the wall
    clock), 3 landed 0.5 m from 1 throughout, 4 in landed state UNDEFINED 0.3 m from 1."""
    write_log(tmp_path, 1, ORIGIN, v1, W0)
    write_log(tmp_path, 2, ORIGIN_2, v2_local, W0 + 3.0)
    write_log(tmp_path, 3, ORIGIN, lambda t: (t, 0.5, -10.0), W0,
              landed=mav.MAV_LANDED_STATE_ON_GROUND)  # fmt: skip
    write_log(tmp_path, 4, ORIGIN, lambda t: (t, -0.3, -10.0), W0,
              landed=mav.MAV_LANDED_STATE_UNDEFINED)  # fmt: skip
    return tmp_path


def summary(out: Path, **fields) -> None:
    (out / "summary.json").write_text(json.dumps(fields))


def test_mavutil_reads_the_hand_made_logs(fleet):
    log = mavutil.mavlink_connection(str(fleet / "logs" / "vehicle-2.tlog"))
    states = []
    while (msg := log.recv_match(type="SIM_STATE")) is not None:
        states.append(msg)
    log.close()
    assert len(states) == SAMPLES
    assert all(m.get_srcComponent() == TRUTH_COMPONENT_ID for m in states)
    assert states[0].get_srcSystem() == 2


def test_sim_time_pairs_the_samples_of_one_instant_across_origins(fleet):
    summary(fleet, lockstep=True, phases=PHASES)
    got = closest_approach(fleet)
    # v2 is 2.0 m east of v1 at t = 10 s, further at any other time; 3 and 4 are not airborne
    assert got["pair"] == [1, 2] and got["time_base"] == "sim"
    assert got["min_separation_m"] == pytest.approx(2.0, abs=0.02)  # degE7: about 1 cm
    assert got["t_s"] == pytest.approx(10.0, abs=1e-9)
    assert got["phase"] == "search"
    assert got["vehicles"] == {str(i): 3 * SAMPLES for i in (1, 2, 3, 4)}


def test_wall_time_pairs_what_happened_at_one_wall_instant(fleet):
    """Vehicle 2's clock ran 3 s behind on the wall: at wall W0 + T vehicle 1 is at sim T and
    vehicle 2 at sim T - 3; the gap is sqrt(3^2 + (2 + 0.3 |T - 13|)^2), least at T = 13."""
    summary(fleet, lockstep=False, phases=PHASES)
    got = closest_approach(fleet)
    assert got["pair"] == [1, 2] and got["time_base"] == "wall"
    assert got["min_separation_m"] == pytest.approx(math.sqrt(13.0), abs=0.02)
    assert got["t_s"] == pytest.approx(W0 + 13.0, abs=1e-3)
    assert got["phase"] == "land"  # entered at wall W0 + 12 (at sim 15 s)


def test_wall_samples_off_the_grid_are_interpolated(tmp_path):
    """Vehicle 1 hovers; vehicle 2 crosses 1 m above it eastward at 10 m/s, over it at its
    sim 9.98 s, and its clock runs 3.02 s behind on the wall: the grid (25 Hz from the first
    stamp) has W0 + 13.00, between vehicle 2's samples at sim 9.96 and 10.00 (0.2 m either
    side). Interpolated, the gap there is the 1 m vertical; a nearest sample would give
    sqrt(1 + 0.2^2) = 1.02 m."""
    write_log(tmp_path, 1, ORIGIN, lambda t: (0.0, 0.0, -10.0), W0)

    def crossing(t: float):
        return -30.0, 10.0 * (t - 9.98) + 40.0, -13.0  # (0, 10 (t - 9.98), -11) about ORIGIN

    write_log(tmp_path, 2, ORIGIN_2, crossing, W0 + 3.02)
    got = closest_approach(tmp_path)  # no summary.json: wall time, no phases
    assert got["time_base"] == "wall" and got["phase"] is None
    assert got["min_separation_m"] == pytest.approx(1.0, abs=0.002)
    assert got["t_s"] == pytest.approx(W0 + 13.0, abs=1e-3)


def test_a_vehicle_on_the_ground_part_of_the_time_counts_only_while_airborne(tmp_path):
    """Vehicle 3 flies 1 m from vehicle 1 except for t < 12 s, when it is on the ground
    0.4 m away: the closest airborne pair is 1-3 at 1 m from t = 12 s on."""
    write_log(tmp_path, 1, ORIGIN, v1, W0)
    write_log(tmp_path, 3, ORIGIN, lambda t: (t, 0.4 if t < 12.0 else 1.0, -10.0), W0,
              landed=lambda t: mav.MAV_LANDED_STATE_ON_GROUND if t < 12.0 else IN_AIR)  # fmt: skip
    summary(tmp_path, lockstep=True)
    got = closest_approach(tmp_path)
    assert got["pair"] == [1, 3] and got["phase"] is None
    assert got["min_separation_m"] == pytest.approx(1.0, abs=0.02)
    assert got["t_s"] == pytest.approx(12.0, abs=1e-9)  # its first airborne sample


def test_a_log_cut_by_a_kill_is_read_up_to_its_last_whole_record(tmp_path):
    path = write_log(tmp_path, 1, ORIGIN, v1, W0)
    whole = read_track(path)
    path.write_bytes(path.read_bytes()[:-30])  # the last heartbeat and EXTENDED_SYS_STATE cut
    cut = read_track(path)
    assert len(whole) == SAMPLES and len(cut) == SAMPLES - 1
    assert cut.frames == 3 * SAMPLES - 1  # the cut sample's SIM_STATE and LOCAL_POSITION_NED


def test_no_two_airborne_vehicles_gives_nulls(tmp_path):
    write_log(tmp_path, 1, ORIGIN, v1, W0)
    got = closest_approach(tmp_path)
    assert got["min_separation_m"] is None and got["pair"] is None and got["t_s"] is None
    assert describe(got) == "no two vehicles airborne at the same time (1 logs)"


def test_the_command_prints_one_line_or_the_json_of_the_library(fleet):
    summary(fleet, lockstep=True, phases=PHASES)
    human = run_plumefleet("separation", str(fleet), timeout=60)
    assert human.returncode == 0, human.stderr
    assert human.stdout.strip() == "closest pair 1-2: 2.00 m at sim 10.0 s (search)"
    as_json = run_plumefleet("separation", str(fleet), "--json", timeout=60)
    assert as_json.returncode == 0, as_json.stderr
    assert json.loads(as_json.stdout) == closest_approach(fleet)


@pytest.mark.parametrize("make", ["empty", "garbage", "bad summary"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, make):
    if make == "garbage":
        (tmp_path / "logs").mkdir()
        (tmp_path / "logs" / "vehicle-1.tlog").write_bytes(b"\x00" * 64)
    elif make == "bad summary":
        write_log(tmp_path, 1, ORIGIN, v1, W0)
        (tmp_path / "summary.json").write_text("{not json")
    result = run_plumefleet("separation", str(tmp_path), timeout=60)
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("plumefleet separation: error: ")
    with pytest.raises(SeparationError):
        closest_approach(tmp_path)


def message_types(path: Path, gcs: bool) -> Counter:
    """How many messages of each type mavutil reads from the tlog ``path``: those of the
    ground station (system 255) or, ``gcs`` False, the vehicle's on the link (no truth)."""
    log = mavutil.mavlink_connection(str(path))
    counts: Counter = Counter()
    while (msg := log.recv_match()) is not None:
        if (msg.get_srcSystem() == 255) == gcs and msg.get_srcComponent() != TRUTH_COMPONENT_ID:
            counts[msg.get_type()] += 1
    log.close()
    return counts


def test_a_run_leaves_logs_mavutil_reads_that_agree_frame_for_frame(tmp_path):
    """summary.json's separation matches the truth logs'; the ground station's flight.tlog
    holds, type by type, every frame the vehicles' logs say they received from it and sent
    to it (loopback loses nothing), beside the frames only it logs (the search's figures)."""
    out = tmp_path / "out"
    run = run_plumefleet("run", "--drones", "3", "--speedup", "max", "--out", str(out),
                         "--rerun", "off", "--zenoh", "off", timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads((out / "summary.json").read_text())
    assert result["lockstep"] is True
    log = mavutil.mavlink_connection(str(out / "logs" / "vehicle-1.tlog"))
    states = 0
    while (msg := log.recv_match(type="SIM_STATE")) is not None:
        states += msg.get_srcComponent() == TRUTH_COMPONENT_ID
    log.close()
    assert abs(states - 25.0 * result["sim_time_s"]) <= 25  # 25 Hz of sim time, +-1 s
    separation = run_plumefleet("separation", str(out), "--json", timeout=120)
    assert separation.returncode == 0, separation.stderr
    truth = json.loads(separation.stdout)
    assert truth["time_base"] == "sim" and sorted(truth["vehicles"]) == ["1", "2", "3"]
    print(f"truth {truth['min_separation_m']} m at sim {truth['t_s']} s ({truth['phase']}), "
          f"GCS {result['min_separation_m']} m")  # fmt: skip
    assert truth["min_separation_m"] == pytest.approx(result["min_separation_m"], abs=0.1)
    flight = out / "flight.tlog"
    vehicles = [out / "logs" / f"vehicle-{n}.tlog" for n in (1, 2, 3)]
    sent, heard = message_types(flight, gcs=True), message_types(flight, gcs=False)
    received = sum((message_types(v, gcs=True) for v in vehicles), Counter())
    said = sum((message_types(v, gcs=False) for v in vehicles), Counter())
    log_only = {"NAMED_VALUE_FLOAT", "DEBUG_VECT", "STATUSTEXT"}  # gcs/flight_log.py
    assert set(received) == set(sent) - log_only
    for kind, n in received.items():  # the first wake-up heartbeats find no vehicle yet
        assert n == sent[kind] if kind != "HEARTBEAT" else 0.97 * sent[kind] <= n <= sent[kind]
    assert sent["DEBUG_VECT"] == result["iterations"]  # the global best at each iteration
    assert set(heard) == set(said) and {"LOCAL_POSITION_NED", "ATTITUDE"} <= set(heard)
    for kind, n in said.items():  # the last telemetry may come after the mission's end
        assert 0.98 * n - 3 <= heard[kind] <= n, kind
