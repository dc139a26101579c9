"""A tiny fake autopilot for GCS failure tests: real MAVLink bytes on a real UDP socket.

``python tests/fake_vehicle.py --port P --sysid N [--refuse NAME ...] [--origin-after S]``
listens on 127.0.0.1:P (as ``sitl``'s ``udpin``), heart-beats at 1 Hz as an ArduCopter
would (QUADROTOR, ARDUPILOTMEGA) and answers:

- SET_MESSAGE_INTERVAL: ACCEPTED, or for a message named in ``--refuse`` FAILED after the
  STATUSTEXT ArduPilot sends for a message it has no ap_message for;
- REQUEST_MESSAGE GPS_GLOBAL_ORIGIN: ACCEPTED; the origin itself only ``--origin-after``
  wall seconds after start (an EKF origin not set yet), and never with ``--origin-after -1``;
- anything else: UNSUPPORTED, with no STATUSTEXT (PARAM_REQUEST_READ goes unanswered).
It prints ``interval ID`` on stdout for every SET_MESSAGE_INTERVAL. It never flies. Ends on
SIGTERM.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--sysid", type=int, default=1)
    parser.add_argument("--refuse", action="append", default=[], metavar="MESSAGE_NAME")
    parser.add_argument("--origin-after", type=float, default=0.0, metavar="S")
    args = parser.parse_args()
    refused = {getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in args.refuse}
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{args.port}", source_system=args.sysid,
                                      source_component=1)  # fmt: skip
    start = time.monotonic()
    origin_asked = False
    next_heartbeat = 0.0
    while True:
        now = time.monotonic()
        if now >= next_heartbeat:  # pymavlink's udpin sends nothing until a peer spoke
            conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                                    mav.MAV_STATE_STANDBY)  # fmt: skip
            next_heartbeat = now + 1.0
        ready = args.origin_after >= 0 and now - start >= args.origin_after
        if origin_asked and ready:
            conn.mav.gps_global_origin_send(473977420, 85455940, 488000, 0)
            origin_asked = False
        msg = conn.recv_match(blocking=True, timeout=0.05)
        if msg is None or msg.get_type() != "COMMAND_LONG":
            continue
        result = mav.MAV_RESULT_UNSUPPORTED
        if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            print(f"interval {int(msg.param1)}", flush=True)  # what the GCS asked for
            result = mav.MAV_RESULT_ACCEPTED
            if int(msg.param1) in refused:
                conn.mav.statustext_send(6, f"No ap_message for mavlink id ({int(msg.param1)})"
                                         .encode())  # fmt: skip
                result = mav.MAV_RESULT_FAILED
        elif (msg.command == mav.MAV_CMD_REQUEST_MESSAGE
              and int(msg.param1) == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN):  # fmt: skip
            result = mav.MAV_RESULT_ACCEPTED
            origin_asked = True
        conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                  msg.get_srcComponent())  # fmt: skip


if __name__ == "__main__":
    main()
