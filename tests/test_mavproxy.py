"""A real third-party ground station, MAVProxy, flies our vehicle through its own console."""

import time

from mavclient import MavproxyConsole, SitlProcess

from sitl.autopilot import PARAMETERS


def test_mavproxy_fetches_params_switches_guided_arms_and_takes_off(tmp_path):
    sitl = SitlProcess(tmp_path, speedup=2.0)
    console = MavproxyConsole(sitl.port, tmp_path / "mavproxy", "param,arm,mode,cmdlong,misc,ftp")
    try:
        console.expect("online system 1")
        console.expect(f"Received {len(PARAMETERS)} parameters")
        console.say("mode GUIDED")
        console.expect("DO_SET_MODE: ACCEPTED")
        assert "ACCEPTED" in console.arm()
        console.say("takeoff 10")
        console.expect("NAV_TAKEOFF: ACCEPTED")
        time.sleep(8.0)  # 16 s of sim time: the climb takes about 4
        console.say("status VFR_HUD")
        hud = console.expect("VFR_HUD {")
        altitude = float(hud.split("alt : ")[1].split(",")[0])
        assert abs(altitude - (584.0 + 10.0)) < 0.2, hud
        console.say("param show PSC_KP")
        assert "2.0" in console.expect("PSC_KP")
    finally:
        console.close()
        sitl.close()
