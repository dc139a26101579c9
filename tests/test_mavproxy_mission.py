"""MAVProxy's wp module against our vehicle: `wp load` of a QGC WPL 110 file, `wp list`, then
`mode AUTO` flies it (taken off in GUIDED first: ArduCopter's AUTO on the ground waits for the
throttle or MAV_CMD_MISSION_START, which MAVProxy's `mode AUTO` does not send)."""

from mavclient import MavproxyConsole, SitlProcess

from protocol.frames import geodetic_from_ned

ORIGIN = (-35.363261, 149.165230, 584.0)


def _wpl(rows) -> str:
    """QGC WPL 110: seq current frame command p1 p2 p3 p4 x y z autocontinue, tab-separated."""
    lines = ["QGC WPL 110"]
    for seq, (current, frame, command, lat, lon, alt) in enumerate(rows):
        fields = [seq, current, frame, command, 0, 0, 0, 0, f"{lat:.8f}", f"{lon:.8f}", alt, 1]
        lines.append("\t".join(str(f) for f in fields))
    return "\n".join(lines) + "\n"


def test_mavproxy_loads_lists_and_flies_a_mission_in_auto(tmp_path):
    wp1 = geodetic_from_ned(ORIGIN, 20.0, 0.0, 0.0)
    wp2 = geodetic_from_ned(ORIGIN, 20.0, 15.0, 0.0)
    plan = tmp_path / "plan.txt"
    plan.write_text(_wpl([
        (1, 0, 16, ORIGIN[0], ORIGIN[1], ORIGIN[2]),  # home
        (0, 3, 22, 0.0, 0.0, 10.0),  # take-off to 10 m above home
        (0, 3, 16, wp1[0], wp1[1], 10.0),
        (0, 3, 16, wp2[0], wp2[1], 12.0),
        (0, 3, 21, 0.0, 0.0, 0.0),  # land where it is
    ]))  # fmt: skip
    # MAVProxy can go quiet for a wall second or two while it fetches parameters on a busy
    # machine: at speedup 5 that is past the default 5 sim s of FS_GCS_TIMEOUT.
    (tmp_path / "params-1.json").write_text('{"FS_GCS_TIMEOUT": 30.0}')
    sitl = SitlProcess(tmp_path, speedup=5.0)
    console = MavproxyConsole(sitl.port, tmp_path / "mavproxy", "param,arm,mode,cmdlong,misc,wp")
    expect, say = console.expect, console.say
    try:
        expect("online system 1")
        say(f"wp load {plan}")
        expect("Loaded 5 waypoint")
        expect("Flight plan received")
        say("wp list")
        expect("Requesting 5 waypoints")
        listed = [expect(f"{cmd} {frame} ") for cmd, frame in ((16, 0), (22, 3), (16, 3), (16, 3))]
        assert "584.0" in listed[0]  # item 0 is the vehicle's home, AMSL
        assert "10.000000" in listed[1]
        assert f"{wp2[0]:.6f}" in listed[3] and "12.000000" in listed[3]
        assert expect("21 3 ").split()[4] == "0.000000"
        say("mode GUIDED")
        expect("DO_SET_MODE: ACCEPTED")
        assert "ACCEPTED" in console.arm()
        say("takeoff 10")
        expect("NAV_TAKEOFF: ACCEPTED")
        say("mode AUTO")
        expect("DO_SET_MODE: ACCEPTED")
        expect("Mission: 1 Takeoff")
        expect("Reached command #2")
        expect("Reached command #3")
        expect("Mission: 4 Land")
        expect("Disarming motors", timeout=40.0)
    finally:
        console.close()
        sitl.close()
