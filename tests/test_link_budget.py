"""The telemetry budget's arithmetic (gcs/link/link_budget.py), with numbers worked by hand.

MAVLink 2 frame = 10 header + payload + 2 checksum (+ 13 signature): HEARTBEAT 9 -> 21,
LOCAL_POSITION_NED 28 -> 40, ATTITUDE 28 -> 40, SET_POSITION_TARGET_LOCAL_NED 53 -> 65.
Per vehicle and vehicle second the load is: streams + heartbeats (the vehicle's 1 Hz and the
GCS's 2 Hz: 63) + targets x 65.
"""

import pytest

from gcs.link.link_budget import (
    StreamWish,
    TargetPacer,
    capacity_bytes_per_s,
    frame_bytes,
    link_load_bytes_per_s,
    plan_budget,
    plan_links,
)
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec

LPN = "LOCAL_POSITION_NED"
WISHES = {LPN: StreamWish(10.0, True), "ATTITUDE": StreamWish(10.0, False)}


def test_frame_sizes_are_real_mavlink2_frames():
    assert frame_bytes("HEARTBEAT") == 21
    assert frame_bytes(LPN) == 40
    assert frame_bytes("SET_POSITION_TARGET_LOCAL_NED") == 65
    assert frame_bytes("HEARTBEAT", signed=True) == 34
    # pymavlink's own packing agrees when the last field is not zero (nothing truncated)
    msg = mav.MAVLink_local_position_ned_message(1, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert len(msg.pack(new_codec(1, 1))) == 40
    signed = new_codec(1, 1, bytes(range(32)))
    target = mav.MAVLink_set_position_target_local_ned_message(
        1, 1, 1, 1, 1, 1.0, 2.0, 3.0, 0, 0, 0, 0, 0, 0, 1.0, 1.0
    )
    assert len(target.pack(signed)) == frame_bytes("SET_POSITION_TARGET_LOCAL_NED", True) == 78


def test_capacity_is_8n1_less_headroom():
    assert capacity_bytes_per_s(57600, 0.0) == 5760.0
    assert capacity_bytes_per_s(57600) == 4320.0  # 25 % kept free


def test_load_counts_streams_heartbeats_and_targets_in_wall_time():
    # 6 x (10 x 40 + 63 + 10 x 65) = 6 x 1113
    assert link_load_bytes_per_s({LPN: 10.0}, 10.0, 6, 1.0) == 6678.0
    assert link_load_bytes_per_s({LPN: 10.0}, 10.0, 6, 2.0) == 13356.0  # speedup 2


def test_a_plan_that_fits_keeps_every_rate():
    plan = plan_budget(WISHES, 10.0, 115200, 1)  # 1513 B/s of 8640
    assert plan.fits and plan.rates_hz == {LPN: 10.0, "ATTITUDE": 10.0}
    assert plan.guard_send_hz == 10.0 and plan.load_bytes_per_s == 1513.0


def test_optional_streams_shrink_first():
    # 6 x 1513 = 9078 > 8640; without ATTITUDE 6678; ATTITUDE gets 1962 / (6 x 40) = 8.175 Hz
    plan = plan_budget(WISHES, 10.0, 115200, 6)
    assert plan.fits
    assert plan.rates_hz[LPN] == 10.0 and plan.guard_send_hz == 10.0
    assert plan.rates_hz["ATTITUDE"] == pytest.approx(1962 / 240)
    assert plan.load_bytes_per_s == pytest.approx(8640.0)


def test_then_needed_streams_shrink_towards_their_floor():
    # 4 vehicles, 57600: no ATTITUDE 4 x 1113 = 4452 > 4320; per vehicle 1080 = 713 + 40 r
    plan = plan_budget(WISHES, 10.0, 57600, 4)
    assert plan.fits and plan.rates_hz["ATTITUDE"] == 0.0
    assert plan.rates_hz[LPN] == pytest.approx(367 / 40)
    assert plan.guard_send_hz == 10.0


def test_then_the_guard_sends_fewer_targets():
    # 6 vehicles, 57600: LPN at its floor 2 Hz: per vehicle 720 = 80 + 63 + 65 g
    plan = plan_budget(WISHES, 10.0, 57600, 6)
    assert plan.fits and plan.rates_hz == {LPN: 2.0, "ATTITUDE": 0.0}
    assert plan.guard_send_hz == pytest.approx(577 / 65)
    # at speedup 2 the same link gives each vehicle half: 360 = 143 + 65 g
    plan = plan_budget(WISHES, 10.0, 57600, 6, speedup=2.0)
    assert plan.guard_send_hz == pytest.approx(217 / 65)


def test_a_plan_that_cannot_fit_says_so_in_one_line():
    # floors: 6 x 5 x (80 + 63 + 65) = 6240 > 4320
    plan = plan_budget(WISHES, 10.0, 57600, 6, speedup=5.0)
    assert not plan.fits
    assert plan.rates_hz == {LPN: 2.0, "ATTITUDE": 0.0} and plan.guard_send_hz == 1.0
    assert plan.load_bytes_per_s == 6240.0
    assert "\n" not in plan.problem and "6240 B/s" in plan.problem and "4320" in plan.problem


def test_vehicles_on_one_link_share_it_and_quiet_streams_are_planned_off():
    radio, cable = object(), object()
    vehicles = [(1, radio, 57600), (2, radio, 57600), (3, cable, None)]
    plans = plan_links(vehicles, {LPN: StreamWish(10.0, True)}, 10.0, baud=None)
    assert set(plans) == {1, 2} and plans[1] is plans[2]  # no baud for the cable
    assert plans[1].rates_hz["NAMED_VALUE_FLOAT"] == 0.0
    # 2 x 1113 = 2226 <= 4320: fits untouched
    assert plans[1].rates_hz[LPN] == 10.0 and plans[1].load_bytes_per_s == 2226.0
    plans = plan_links(vehicles, {LPN: StreamWish(10.0, True)}, 10.0, baud=57600)
    assert plans[3].load_bytes_per_s == 1113.0  # [link] baud: every link, each its own


def test_target_pacer_limits_the_rate_and_skips_unchanged_targets():
    pacer = TargetPacer(4.0)  # at most one every 0.25 s
    a, b = (1.0, 2.0, -3.0, 0.0), (1.5, 2.0, -3.0, 0.0)
    assert pacer.due(0.0, a)
    assert not pacer.due(0.1, b)  # too soon
    assert pacer.due(0.3, b)
    assert not pacer.due(0.6, b)  # unchanged: refreshed only after 1 s
    assert not pacer.due(0.9, (1.54, 2.0, -3.0, 0.0))  # moved less than 5 cm
    assert pacer.due(1.31, b)  # refresh
    assert pacer.due(1.6, (1.56, 2.0, -3.0, 0.0))  # moved 6 cm
