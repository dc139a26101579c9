"""An independent observer of ArduCopter SITL vehicles, run as a child process by
tests/test_stock_arducopter_stall.py:

    python tests/arducopter_observer.py OUT.jsonl tcp:127.0.0.1:5762 [tcp:127.0.0.1:5772 ...]

It connects to each vehicle's second MAVLink port (SERIAL1, tcp 5762 + 10 I), a link the
ground station does not use, asks on that link only (ArduPilot's message intervals are per
link) for GLOBAL_POSITION_INT (the EKF's estimate) and SIM_STATE (the simulator's truth:
its ``lat_int``/``lon_int``, degE7, and ``alt``, m AMSL; libraries/SITL/SITL.cpp
``sim_state_send``),
and writes one JSON object a line to OUT.jsonl, each stamped with the wall clock
(``time.time()``, s) when it arrived:

- ``{"t", "sysid", "kind": "hb", "mode": custom_mode, "armed": bool}`` for each HEARTBEAT;
- ``{"t", "sysid", "kind": "gpi" | "sim", "lat": deg, "lon": deg, "alt": m AMSL}``.

It speaks as system 254, never 255 (ArduCopter's MAV_GCS_SYSID default, whose traffic holds
the GCS failsafe off), and sends no heartbeat, so the vehicles' GCS-loss failsafe sees only
the ground station. It prints ``observing URL: KIND`` as each kind first arrives, retries a
refused connection until SIGTERM, and ends quietly (exit 0) on SIGTERM or when every link
has closed.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from typing import IO

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

OBSERVER_SYSID = 254
INTERVAL_US = 50_000  # 20 Hz of the vehicle's (sim) time
WANTED = {"GLOBAL_POSITION_INT": 33, "SIM_STATE": 108}
REQUEST_AGAIN_WALL_S = 2.0  # until positions flow


class Recorder:
    """One JSON line a message, from any thread."""

    def __init__(self, out: IO[str]) -> None:
        self.out = out
        self.lock = threading.Lock()

    def write(self, record: dict) -> None:
        with self.lock:
            self.out.write(json.dumps(record) + "\n")
            self.out.flush()


def connect(url: str, stop: threading.Event):
    """A pymavlink connection to ``url``, retried while refused; None once stopped."""
    while not stop.is_set():
        try:
            return mavutil.mavlink_connection(url, source_system=OBSERVER_SYSID,
                                              source_component=191)  # fmt: skip
        except OSError:
            stop.wait(0.5)
    return None


def request_streams(conn, target: int) -> None:
    for msg_id in WANTED.values():
        conn.mav.command_long_send(target, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                   0, msg_id, INTERVAL_US, 0, 0, 0, 0, 0)  # fmt: skip


def observe(url: str, rec: Recorder, stop: threading.Event) -> None:
    """Record one vehicle's heartbeats and positions until ``stop`` or its link closes."""
    conn = connect(url, stop)
    if conn is None:
        return
    target, asked, flowing = None, 0.0, set()  # flowing: the WANTED kinds heard
    try:
        while not stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.2)
            now = time.time()
            if (
                target is not None
                and len(flowing) < len(WANTED)
                and now - asked > REQUEST_AGAIN_WALL_S
            ):
                request_streams(conn, target)
                asked = now
            if msg is None:
                continue
            kind, src = msg.get_type(), msg.get_srcSystem()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and src != OBSERVER_SYSID:
                if msg.type == mavutil.mavlink.MAV_TYPE_GCS:
                    continue  # the ground station's, routed here by the vehicle
                target = src if target is None else target
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                rec.write({"t": now, "sysid": src, "kind": "hb", "mode": msg.custom_mode,
                           "armed": armed})  # fmt: skip
                continue
            if src != target or kind not in WANTED:
                continue
            if kind not in flowing:
                flowing.add(kind)
                print(f"observing {url}: {kind}", flush=True)
            if kind == "GLOBAL_POSITION_INT" and (msg.lat, msg.lon) != (0, 0):  # 0: no origin yet
                rec.write({"t": now, "sysid": src, "kind": "gpi", "lat": msg.lat * 1e-7,
                           "lon": msg.lon * 1e-7, "alt": msg.alt * 1e-3})  # fmt: skip
            elif kind == "SIM_STATE":
                rec.write({"t": now, "sysid": src, "kind": "sim", "lat": msg.lat_int * 1e-7,
                           "lon": msg.lon_int * 1e-7, "alt": msg.alt})  # fmt: skip
    except (OSError, ConnectionError):
        pass  # the vehicle went away: its record ends here
    finally:
        conn.close()


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: arducopter_observer.py OUT.jsonl URL [URL ...]", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with open(argv[0], "w") as out:
        rec = Recorder(out)
        threads = [threading.Thread(target=observe, args=(url, rec, stop), daemon=True)
                   for url in argv[1:]]  # fmt: skip
        for t in threads:
            t.start()
        while not stop.is_set() and any(t.is_alive() for t in threads):
            stop.wait(0.2)
        stop.set()
        for t in threads:
            t.join(timeout=5.0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
