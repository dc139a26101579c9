"""The stored mission (sitl.autopilot.mission) without a process: what ArduCopter keeps of each
item, which refusals name which field, where AUTO would begin, and the file it is kept in."""

import math

import pytest

from protocol.mavlink import mavlink as mav
from sitl.autopilot.mission import ItemRejected, Mission, MissionState, make_item

REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LAT, LON = -353632610, 1491652300


def _wp(hold_s=0.0):
    return make_item(mav.MAV_CMD_NAV_WAYPOINT, REL, (hold_s, 5.0, 0.0, 0.0), LAT, LON, 10.0)


def test_kept_parameters_and_frames_follow_arducopter():
    wp = _wp(3.7)
    assert wp.params == (3.0, 0.0, 0.0, 0.0)  # whole seconds; acceptance radius not kept
    assert (wp.frame, wp.relative_alt) == (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, True)
    loiter = make_item(mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_FRAME_GLOBAL, (4, 0, 0, 0), 1, 1, 9.0)
    assert loiter.params == (4.0, 0.0, 1.0, 0.0) and loiter.frame == mav.MAV_FRAME_GLOBAL
    land = make_item(mav.MAV_CMD_NAV_LAND, REL, (0, 0, 0, math.nan), 0, 0, 0.0)  # NaN p4 allowed
    assert land.params == (0.0, 0.0, 0.0, 1.0)
    speed = make_item(mav.MAV_CMD_DO_CHANGE_SPEED, 99, (1, 3, -1, 0), 0, 0, 0.0)  # no location
    assert speed.params == (1.0, 3.0, -1.0, 0.0)


@pytest.mark.parametrize(
    ("command", "frame", "params", "x", "z", "field"),
    [
        (mav.MAV_CMD_NAV_WAYPOINT, REL, (math.nan, 0, 0, 0), LAT, 5.0, "param1"),
        (mav.MAV_CMD_NAV_WAYPOINT, REL, (0, 0, math.inf, 0), LAT, 5.0, "param3"),
        (mav.MAV_CMD_DO_CHANGE_SPEED, REL, (0, 0, 0, math.nan), LAT, 5.0, "param4"),
        (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_LOCAL_NED, (0, 0, 0, 0), LAT, 5.0, "frame"),
        (mav.MAV_CMD_NAV_WAYPOINT, REL, (0, 0, 0, 0), 910_000_000, 5.0, "x"),
        (mav.MAV_CMD_NAV_WAYPOINT, REL, (0, 0, 0, 0), LAT, math.nan, "z"),
        (mav.MAV_CMD_NAV_WAYPOINT, REL, (0, 0, 0, 0), LAT, 90_000.0, "z"),
        (0, REL, (0, 0, 0, 0), 0, 0.0, "command"),
        (31337, REL, (0, 0, 0, 0), 0, 0.0, "command"),
    ],
)
def test_bad_items_name_the_field(command, frame, params, x, z, field):
    with pytest.raises(ItemRejected) as exc:
        make_item(command, frame, params, x, LON, z)
    assert exc.value.field == field


def test_where_auto_begins_set_current_and_clear():
    m = Mission()
    home, delay = _wp(), make_item(mav.MAV_CMD_NAV_DELAY, REL, (1, 0, 0, 0), 0, 0, 0.0)
    takeoff = make_item(mav.MAV_CMD_NAV_TAKEOFF, REL, (0, 0, 0, 0), 0, 0, 10.0)
    do = make_item(mav.MAV_CMD_DO_CHANGE_SPEED, REL, (1, 3, -1, 0), 0, 0, 0.0)
    for seq, item in enumerate([home, delay, takeoff, do, _wp()]):
        assert m.put(seq, item)
    assert not m.put(9, _wp())  # beyond the end
    assert m.starts_with_takeoff()  # NAV_DELAY is skipped, as ArduPilot skips it
    assert m.set_current(3) and m.nav_index == 4  # a DO item: the next NAV item
    assert not m.starts_with_takeoff()
    assert not m.set_current(5)
    m.state = MissionState.RUNNING
    assert not m.clear()  # refused while running
    m.state = MissionState.COMPLETE
    assert m.resume_index() == 1  # a finished mission starts again
    assert m.clear() and len(m) == 0 and not m.present


def test_the_file_survives_and_a_bad_one_is_reported(tmp_path):
    path = tmp_path / "m.mission.json"
    m = Mission()
    m.attach(path)
    m.put(0, _wp())
    m.put(1, _wp(2.0))
    m.save()
    again = Mission()
    assert again.attach(path) is None and again.items == m.items
    path.write_text("[{]")
    broken = Mission()
    assert "unreadable mission file" in broken.attach(path) and len(broken) == 0
