"""The mission protocol and AUTO on a real sitl process, spoken to with pymavlink as a GCS would:
upload, download, clear, set current, refusals, an upload that stalls, and a whole AUTO flight."""

from __future__ import annotations

import math
import time

from mavclient import Gcs, SitlProcess, sitl_and_gcs

from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav

ORIGIN = (-35.363261, 149.165230, 584.0)  # the paper scenario's origin = home at boot
REL, REL_INT, ABS_INT = (
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_INT,
)
WP, TAKEOFF, LOITER_TIME = (
    mav.MAV_CMD_NAV_WAYPOINT,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_NAV_LOITER_TIME,
)
LAND, RTL = mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH


def latlon(n: float, e: float) -> tuple[int, int]:
    lat, lon, _ = geodetic_from_ned(ORIGIN, n, e, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def item(command, frame=REL_INT, params=(0.0, 0.0, 0.0, 0.0), ne=None, z=0.0):
    """(command, frame, params, x, y, z); ``ne`` is a NED offset from the origin, in metres."""
    x, y = latlon(*ne) if ne else (0, 0)
    return command, frame, params, x, y, z


HOME = item(WP, mav.MAV_FRAME_GLOBAL, ne=(0.0, 0.0), z=ORIGIN[2])


def send_item(gcs: Gcs, seq: int, it) -> None:
    command, frame, params, x, y, z = it
    gcs.conn.mav.mission_item_int_send(
        gcs.target, 1, seq, frame, command, 0, 1, *params, x, y, z, 0
    )


def upload(gcs: Gcs, items, timeout: float = 10.0):
    """The whole upload; returns the vehicle's MISSION_ACK and the seqs it requested."""
    gcs.conn.mav.mission_count_send(gcs.target, 1, len(items), 0)
    requested = []
    while True:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], timeout)
        assert msg is not None, f"upload stalled after requests {requested}"
        if msg.get_type() == "MISSION_ACK":
            return msg, requested
        requested.append(msg.seq)
        send_item(gcs, msg.seq, items[msg.seq])


def download(gcs: Gcs, legacy: bool = False):
    gcs.conn.mav.mission_request_list_send(gcs.target, 1, 0)
    count = gcs.recv("MISSION_COUNT", 5.0)
    assert count is not None
    out = []
    for seq in range(count.count):
        if legacy:
            gcs.conn.mav.mission_request_send(gcs.target, 1, seq, 0)
            reply = gcs.recv("MISSION_ITEM", 5.0, lambda m, s=seq: m.seq == s)
        else:
            gcs.conn.mav.mission_request_int_send(gcs.target, 1, seq, 0)
            reply = gcs.recv("MISSION_ITEM_INT", 5.0, lambda m, s=seq: m.seq == s)
        assert reply is not None, f"no item {seq}"
        out.append(reply)
    gcs.conn.mav.mission_ack_send(gcs.target, 1, mav.MAV_MISSION_ACCEPTED, 0)
    return out


def connect(gcs: Gcs) -> None:
    gcs.connect()
    assert gcs.recv("HOME_POSITION", 20.0) is not None, "home never set"


def mission_current(gcs: Gcs, condition=None, timeout: float = 5.0):
    return gcs.recv("MISSION_CURRENT", timeout, condition)


SURVEY = [
    HOME,
    item(TAKEOFF, REL_INT, z=10.0),
    item(WP, ABS_INT, (3.7, 5.0, 0.0, 0.0), ne=(20.0, 0.0), z=ORIGIN[2] + 12.0),
    item(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, (1.0, 3.0, -1.0, 0.0)),
    item(LOITER_TIME, REL, (4.0, 0.0, 0.0, 0.0), ne=(20.0, 20.0), z=15.0),
    item(RTL, mav.MAV_FRAME_MISSION),
]


def test_upload_download_round_trip_keeps_values_frames_and_home(tmp_path):
    sitl = SitlProcess(tmp_path, speedup=5.0)
    gcs = Gcs(sitl.port)
    try:
        connect(gcs)
        ack, requested = upload(gcs, SURVEY)
        assert ack.type == mav.MAV_MISSION_ACCEPTED
        assert requested == list(range(len(SURVEY)))
        assert gcs.statustext("Flight plan received")
        items = download(gcs)
        assert [m.command for m in items] == [it[0] for it in SURVEY]
        home = items[0]  # the vehicle's home, whatever item 0 was uploaded
        assert (home.frame, home.x, home.y) == (mav.MAV_FRAME_GLOBAL, *latlon(0.0, 0.0))
        assert abs(home.z - ORIGIN[2]) < 0.01
        takeoff, wp, speed, loiter, rtl = items[1:]
        assert (takeoff.frame, takeoff.z) == (REL, 10.0)  # ArduPilot reports the non-INT frame
        assert (wp.frame, wp.x, wp.y) == (mav.MAV_FRAME_GLOBAL, *latlon(20.0, 0.0))
        assert abs(wp.z - (ORIGIN[2] + 12.0)) < 0.01
        assert (wp.param1, wp.param2) == (3.0, 0.0)  # Copter keeps whole seconds, no radius
        assert (speed.param1, speed.param2, speed.param3) == (1.0, 3.0, -1.0)
        assert (loiter.frame, loiter.param1, loiter.z) == (REL, 4.0, 15.0)
        assert rtl.command == RTL
        legacy = download(gcs, legacy=True)
        assert (
            abs(legacy[2].x - wp.x * 1e-7) < 1e-5 and abs(legacy[2].y - wp.y * 1e-7) < 1e-5
        )  # float32
        current = mission_current(gcs)
        assert (current.total, current.mission_state) == (5, mav.MISSION_STATE_NOT_STARTED)
        assert current.mission_mode == 0
    finally:
        gcs.close()
        sitl.close()
    # ArduPilot keeps the mission in storage: so do we, beside the params file
    sitl = SitlProcess(tmp_path, speedup=5.0, port=sitl.port)
    gcs = Gcs(sitl.port)
    try:
        connect(gcs)
        assert [m.command for m in download(gcs)] == [it[0] for it in SURVEY]
    finally:
        gcs.close()
        sitl.close()


def test_set_current_clear_and_empty_fence_and_rally(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        connect(gcs)
        assert upload(gcs, SURVEY)[0].type == mav.MAV_MISSION_ACCEPTED
        gcs.conn.mav.mission_set_current_send(gcs.target, 1, 4)
        current = gcs.recv("MISSION_CURRENT", 5.0, lambda m: m.seq == 4)
        assert current is not None and current.mission_state == mav.MISSION_STATE_PAUSED
        assert download(gcs)[4].current == 1
        gcs.conn.mav.mission_set_current_send(gcs.target, 1, 99)
        assert gcs.statustext("no item 99")
        ack = gcs.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 2)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert mission_current(gcs, lambda m: m.seq == 2) is not None
        # On the ground, armed: AUTO needs the next navigation command to be a take-off
        assert gcs.set_mode(4).result == mav.MAV_RESULT_ACCEPTED
        assert gcs.arm().result == mav.MAV_RESULT_ACCEPTED
        assert gcs.set_mode(3).result == mav.MAV_RESULT_FAILED
        assert gcs.statustext("Missing Takeoff Cmd")
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_ACCEPTED
        gcs.conn.mav.mission_clear_all_send(gcs.target, 1, 0)
        ack = gcs.recv("MISSION_ACK", 5.0)
        assert ack.type == mav.MAV_MISSION_ACCEPTED
        assert download(gcs) == []
        assert mission_current(gcs).mission_state == mav.MISSION_STATE_NO_MISSION
        assert gcs.set_mode(3).result == mav.MAV_RESULT_FAILED  # nothing to fly
        assert gcs.command(mav.MAV_CMD_MISSION_START).result == mav.MAV_RESULT_FAILED
        ack = gcs.command(mav.MAV_CMD_MISSION_START, 1, 2)  # first/last item: not supported
        assert ack.result == mav.MAV_RESULT_DENIED
        for kind in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
            gcs.conn.mav.mission_request_list_send(gcs.target, 1, kind)
            count = gcs.recv("MISSION_COUNT", 5.0)
            assert (count.count, count.mission_type) == (0, kind)
            gcs.conn.mav.mission_count_send(gcs.target, 1, 1, kind)
            ack = gcs.recv("MISSION_ACK", 5.0)
            assert (ack.type, ack.mission_type) == (mav.MAV_MISSION_UNSUPPORTED, kind)


def _first_item_refused(gcs: Gcs, bad) -> int:
    gcs.conn.mav.mission_count_send(gcs.target, 1, 2, 0)
    assert gcs.recv("MISSION_REQUEST_INT", 5.0, lambda m: m.seq == 0) is not None
    send_item(gcs, 0, HOME)
    assert gcs.recv("MISSION_REQUEST_INT", 5.0, lambda m: m.seq == 1) is not None
    send_item(gcs, 1, bad)
    return gcs.recv("MISSION_ACK", 5.0).type


def test_bad_items_get_arducopters_mission_results(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        connect(gcs)
        cases = [
            (item(WP, params=(math.nan, 0, 0, 0), ne=(5, 5), z=5), mav.MAV_MISSION_INVALID_PARAM1),
            (item(WP, params=(0, math.inf, 0, 0), ne=(5, 5), z=5), mav.MAV_MISSION_INVALID_PARAM2),
            (item(WP, ne=(5, 5), z=math.nan), mav.MAV_MISSION_INVALID_PARAM7),
            (item(WP, mav.MAV_FRAME_LOCAL_NED, ne=(5, 5), z=5), mav.MAV_MISSION_UNSUPPORTED_FRAME),
            (item(31000, mav.MAV_FRAME_MISSION), mav.MAV_MISSION_UNSUPPORTED),
            ((WP, REL_INT, (0, 0, 0, 0), 950_000_000, 0, 5.0), mav.MAV_MISSION_INVALID_PARAM5_X),
        ]
        for bad, result in cases:
            assert _first_item_refused(gcs, bad) == result, bad
        gcs.conn.mav.mission_count_send(gcs.target, 1, 10_000, 0)
        assert gcs.recv("MISSION_ACK", 5.0).type == mav.MAV_MISSION_NO_SPACE
        # an item out of turn is refused and the upload goes on
        gcs.conn.mav.mission_count_send(gcs.target, 1, 2, 0)
        assert gcs.recv("MISSION_REQUEST_INT", 5.0, lambda m: m.seq == 0) is not None
        send_item(gcs, 1, item(TAKEOFF, z=5.0))
        assert gcs.recv("MISSION_ACK", 5.0).type == mav.MAV_MISSION_INVALID_SEQUENCE
        assert gcs.recv("MISSION_REQUEST_INT", 5.0, lambda m: m.seq == 0) is not None  # resent
        send_item(gcs, 0, HOME)
        assert gcs.recv("MISSION_REQUEST_INT", 5.0, lambda m: m.seq == 1) is not None
        send_item(gcs, 1, item(TAKEOFF, z=5.0))
        assert gcs.recv("MISSION_ACK", 5.0).type == mav.MAV_MISSION_ACCEPTED
        # a legacy MISSION_ITEM (degrees as floats) is taken too
        gcs.conn.mav.mission_count_send(gcs.target, 1, 1, 0)
        assert gcs.recv("MISSION_REQUEST_INT", 5.0) is not None
        gcs.conn.mav.mission_item_send(gcs.target, 1, 0, 0, WP, 0, 1, 0, 0, 0, 0, 95.0, 0, 0)
        assert gcs.recv("MISSION_ACK", 5.0).type == mav.MAV_MISSION_INVALID_PARAM5_X


def test_a_stalled_upload_is_re_requested_then_cancelled(tmp_path):
    with sitl_and_gcs(tmp_path, speedup=5.0) as (_sitl, gcs):
        connect(gcs)
        gcs.conn.mav.mission_count_send(gcs.target, 1, 3, 0)
        assert gcs.recv("MISSION_REQUEST_INT", 5.0, lambda m: m.seq == 0) is not None
        send_item(gcs, 0, HOME)
        start = time.monotonic()
        requests = []
        ack = None
        while ack is None and time.monotonic() - start < 15.0:
            msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 1.0)
            if msg is not None and msg.get_type() == "MISSION_REQUEST_INT":
                requests.append((msg.seq, time.monotonic() - start))
            elif msg is not None:
                ack = msg
        assert ack is not None and ack.type == mav.MAV_MISSION_OPERATION_CANCELLED
        waited = time.monotonic() - start
        assert 7.0 < waited < 10.0, waited  # ArduPilot: 8 s without an item
        assert [seq for seq, _ in requests] == [1] * len(requests) and len(requests) >= 5
        assert gcs.statustext("Mission upload timeout")
        assert len(download(gcs)) == 1  # the mission was cut to the count, as ArduPilot does


class Flight:
    """Collects what a GCS sees during an AUTO flight."""

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self.pos = None  # last LOCAL_POSITION_NED
        self.track: list[tuple[float, tuple[float, float, float]]] = []  # t_s, ned
        self.reached: list[tuple[int, float, tuple[float, float, float]]] = []  # seq, t_s, ned
        self.currents: list[int] = []
        self.acks: list[tuple[int, int]] = []  # command, result
        self.armed = True

    def watch(self, until, timeout: float):
        kinds = ["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "MISSION_CURRENT", "HEARTBEAT"]
        kinds.append("COMMAND_ACK")
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.gcs.recv(kinds, 0.5)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.pos = msg
                self.track.append((msg.time_boot_ms / 1000.0, (msg.x, msg.y, msg.z)))
            elif kind == "MISSION_ITEM_REACHED":
                t, ned = self.track[-1] if self.track else (math.nan, (math.nan,) * 3)
                self.reached.append((msg.seq, t, ned))
            elif kind == "MISSION_CURRENT" and (not self.currents or self.currents[-1] != msg.seq):
                self.currents.append(msg.seq)
            elif kind == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))
            elif kind == "HEARTBEAT" and msg.get_srcSystem() == self.gcs.target:
                self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if until(self):
                return True
        return False


def test_auto_flies_takeoff_waypoints_loiter_and_lands(tmp_path):
    wp1, wp2, loiter = (25.0, 0.0, -10.0), (25.0, 20.0, -15.0), (0.0, 20.0, -15.0)
    plan = [
        HOME,
        item(TAKEOFF, REL_INT, z=10.0),
        item(WP, REL_INT, ne=wp1[:2], z=10.0),
        item(WP, ABS_INT, (2.0, 0, 0, 0), ne=wp2[:2], z=ORIGIN[2] + 15.0),
        item(LOITER_TIME, REL_INT, (3.0, 0, 0, 0), ne=loiter[:2], z=15.0),
        item(LAND, REL_INT),  # lat/lon 0: where it is
    ]
    with sitl_and_gcs(tmp_path, speedup=8.0) as (_sitl, gcs):
        connect(gcs)
        assert upload(gcs, plan)[0].type == mav.MAV_MISSION_ACCEPTED
        assert gcs.set_mode(4).result == mav.MAV_RESULT_ACCEPTED
        assert gcs.arm().result == mav.MAV_RESULT_ACCEPTED
        # AUTO entered on the ground waits for the start (ArduCopter: throttle at zero)
        assert gcs.set_mode(3).result == mav.MAV_RESULT_ACCEPTED
        flight = Flight(gcs)
        flight.watch(lambda f: False, 0.6)  # about 5 s of sim time
        assert flight.pos is not None and flight.pos.z > -0.1 and not flight.reached
        ack = gcs.command(mav.MAV_CMD_MISSION_START, 0, 0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert flight.watch(lambda f: not f.armed, 35.0), (flight.reached, flight.currents)
        assert [seq for seq, _, _ in flight.reached] == [1, 2, 3, 4, 5]
        flown = [seq for seq in flight.currents if seq]  # 0 again once disarmed (reset)
        assert flown == [1, 2, 3, 4, 5], flight.currents
        at = {seq: (t, ned) for seq, t, ned in flight.reached}
        assert abs(at[1][1][2] - (-10.0)) < 0.7  # take-off altitude above home
        for seq, target in ((2, wp1), (3, wp2), (4, loiter)):
            assert math.dist(at[seq][1], target) < 2.0 + 0.8, (seq, at[seq])  # WPNAV_RADIUS
        # the loiter holds 3 s (sim) from its arrival within the radius, waypoint 3 holds 2 s
        for seq, target, hold_s in ((4, loiter, 3.0), (3, wp2, 2.0)):
            arrived = next(t for t, ned in flight.track if math.dist(ned, target) <= 2.0)
            assert hold_s - 0.3 < at[seq][0] - arrived < hold_s + 1.0, (seq, arrived, at[seq])
        assert abs(at[5][1][0] - loiter[0]) < 1.0 and abs(at[5][1][1] - loiter[1]) < 1.0
        assert at[5][1][2] > -0.3  # on the ground
        assert gcs.statustext("Reached command #2") and gcs.statustext("Mission: 4 LoitTime")
        current = mission_current(gcs)
        assert current.mission_state in (mav.MISSION_STATE_COMPLETE, mav.MISSION_STATE_NOT_STARTED)


def test_auto_entered_in_flight_flies_to_rtl_and_gcs_failsafe_applies_in_auto(tmp_path):
    plan = [
        HOME,
        item(TAKEOFF, REL_INT, z=8.0),  # already there: done at once
        item(WP, REL_INT, ne=(12.0, 0.0), z=8.0),
        item(RTL, mav.MAV_FRAME_MISSION),
    ]
    with sitl_and_gcs(tmp_path, speedup=8.0) as (_sitl, gcs):
        connect(gcs)
        assert upload(gcs, plan)[0].type == mav.MAV_MISSION_ACCEPTED
        assert gcs.takeoff(8.0) is not None
        flight = Flight(gcs)
        auto = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0, 0, 0, 0, 0)  # as MAVSDK starts one
        gcs.conn.mav.command_long_send(gcs.target, 1, mav.MAV_CMD_DO_SET_MODE, 0, *auto)
        assert flight.watch(lambda f: not f.armed, 30.0), flight.reached
        assert (mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_ACCEPTED) in flight.acks
        assert [seq for seq, _, _ in flight.reached] == [1, 2, 3]
        home_distance = math.hypot(*flight.reached[-1][2][:2])
        assert home_distance < 1.5 and flight.reached[-1][2][2] > -0.3  # landed at home
        # FS_GCS_ENABLE 5 (LAND) also applies in AUTO, as ArduCopter applies it
        assert gcs.set_mode(4).result == mav.MAV_RESULT_ACCEPTED
        assert gcs.takeoff(6.0) is not None
        assert gcs.set_mode(3).result == mav.MAV_RESULT_ACCEPTED
        gcs.silent = True
        land = gcs.recv("HEARTBEAT", 15.0, lambda m: m.custom_mode == 9)
        assert land is not None, gcs.statustexts[-5:]
        assert gcs.statustext("GCS failsafe: LAND")
