"""A real third-party ground station, MAVProxy, flies our vehicle through its own console."""

import queue
import shutil
import subprocess
import threading
import time

from mavclient import SitlProcess, stop_process


def test_mavproxy_fetches_params_switches_guided_arms_and_takes_off(tmp_path):
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy, "MAVProxy is part of the test install (see README)"
    sitl = SitlProcess(tmp_path, speedup=2.0)
    proc = subprocess.Popen(
        [mavproxy, f"--master=udpout:127.0.0.1:{sitl.port}", "--nodtr",
         "--default-modules=param,arm,mode,cmdlong,misc,ftp",
         f"--state-basedir={tmp_path / 'mavproxy'}"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()
    seen: list[str] = []
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()

    def expect(needle: str, timeout: float = 30.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            seen.append(line)
            if needle in line:
                return line
        raise AssertionError(f"MAVProxy never said {needle!r}; it said:\n{''.join(seen)}")

    def say(command: str) -> None:
        proc.stdin.write(command + "\n")
        proc.stdin.flush()

    try:
        expect("online system 1")
        expect("Received 36 parameters")
        say("mode GUIDED")
        expect("DO_SET_MODE: ACCEPTED")
        deadline = time.monotonic() + 30
        while True:  # pre-arm: the position estimate needs a few sim seconds after boot
            say("arm throttle")
            line = expect("COMPONENT_ARM_DISARM")
            if "ACCEPTED" in line or time.monotonic() > deadline:
                break
            time.sleep(1.0)
        assert "ACCEPTED" in line
        say("takeoff 10")
        expect("NAV_TAKEOFF: ACCEPTED")
        time.sleep(8.0)  # 16 s of sim time: the climb takes about 4
        say("status VFR_HUD")
        hud = expect("VFR_HUD {")
        altitude = float(hud.split("alt : ")[1].split(",")[0])
        assert abs(altitude - (584.0 + 10.0)) < 0.2, hud
        say("param show PSC_KP")
        assert "2.0" in expect("PSC_KP")
    finally:
        stop_process(proc)
        sitl.close()
