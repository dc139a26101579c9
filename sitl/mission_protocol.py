"""The MAVLink mission protocol on the vehicle's side, as ArduPilot's MissionItemProtocol has it.

Upload: MISSION_COUNT (the stored mission is cut to that length at once, as ArduPilot does),
then MISSION_REQUEST_INT for each seq, re-sent after ``RESEND_S`` without an answer, until the
last MISSION_ITEM_INT (or legacy MISSION_ITEM) is acknowledged with MISSION_ACK ACCEPTED. A bad
item ends the upload with the matching MAV_MISSION_* result; an item out of turn is answered
INVALID_SEQUENCE and the upload goes on; ``UPLOAD_TIMEOUT_S`` without an item cancels it
(OPERATION_CANCELLED). Timeouts are in wall time, as a real autopilot's clock runs.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then MISSION_REQUEST_INT (or MISSION_REQUEST)
answered with MISSION_ITEM_INT (MISSION_ITEM); item 0 is home. Also MISSION_CLEAR_ALL,
MISSION_SET_CURRENT, MISSION_CURRENT, MISSION_ITEM_REACHED, MAV_CMD_MISSION_START and
MAV_CMD_DO_SET_MISSION_CURRENT. Only mission_type MISSION is stored: fence and rally lists are
empty (count 0, as ArduPilot answers with none) and uploads of them are UNSUPPORTED.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode
from sitl.autopilot import Refusal
from sitl.autopilot.mission import MAX_ITEMS, ItemRejected, MissionItem, MissionState, make_item

if TYPE_CHECKING:
    from sitl.vehicle_services import VehicleServices

__all__ = ["MISSION_HANDLERS", "MISSION_TARGETED", "MissionProtocol"]

log = logging.getLogger("plumefleet.sitl")

RESEND_S = 1.0  # ArduPilot: 1000 ms + the link's stream slowdown
UPLOAD_TIMEOUT_S = 8.0  # ArduPilot's upload_timeout_ms
MISSION = mav.MAV_MISSION_TYPE_MISSION
EMPTY_TYPES = (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY)
_DEGREES_IN_XY = (mav.MAV_CMD_DO_DIGICAM_CONFIGURE, mav.MAV_CMD_DO_DIGICAM_CONTROL)
_RESULTS = {
    "command": mav.MAV_MISSION_UNSUPPORTED,
    "frame": mav.MAV_MISSION_UNSUPPORTED_FRAME,
    "param1": mav.MAV_MISSION_INVALID_PARAM1,
    "param2": mav.MAV_MISSION_INVALID_PARAM2,
    "param3": mav.MAV_MISSION_INVALID_PARAM3,
    "param4": mav.MAV_MISSION_INVALID_PARAM4,
    "x": mav.MAV_MISSION_INVALID_PARAM5_X,
    "y": mav.MAV_MISSION_INVALID_PARAM6_Y,
    "z": mav.MAV_MISSION_INVALID_PARAM7,
}


@dataclass
class _Upload:
    """One upload under way: who sends it, the next seq expected, the last seq, wall times."""

    sysid: int
    compid: int
    next_seq: int
    last_seq: int
    received_s: float
    requested_s: float


class MissionProtocol:
    """The vehicle's mission endpoint: the AUTO mode's mission, kept in ``path`` (or memory)."""

    def __init__(self, vehicle: VehicleServices, path: Path | None) -> None:
        self.v = vehicle
        self.auto = vehicle.autopilot.mission_mode
        self.auto.origin = lambda: vehicle.origin
        self.mission = self.auto.mission
        self.mission.on_reached = self._send_reached
        self.upload: _Upload | None = None
        if path is not None:
            problem = self.mission.attach(path)
            if problem:
                log.warning(problem)

    # -- messages ---------------------------------------------------------------------------
    def _ack(self, msg, result: int, mission_type: int = MISSION) -> None:
        self.v.send(mav.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type
        ))  # fmt: skip

    def _request_next(self) -> None:
        up = self.upload
        up.requested_s = time.monotonic()
        self.v.send(mav.MAVLink_mission_request_int_message(
            up.sysid, up.compid, up.next_seq, MISSION
        ))  # fmt: skip

    def _send_reached(self, seq: int) -> None:
        self.v.send(mav.MAVLink_mission_item_reached_message(seq))

    def on_count(self, msg) -> None:
        """MISSION_COUNT: begin an upload of ``msg.count`` items."""
        if msg.mission_type != MISSION:
            self._ack(msg, mav.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.upload is not None and sender != (self.upload.sysid, self.upload.compid):
            self._ack(msg, mav.MAV_MISSION_DENIED)  # someone else is uploading
            return
        self.upload = None
        if msg.count > MAX_ITEMS:
            self.v.announce(4, f"Only {MAX_ITEMS} items are supported")
            self._ack(msg, mav.MAV_MISSION_NO_SPACE)
            return
        self.mission.truncate(msg.count)
        if msg.count == 0:
            self._complete(msg)
            return
        now = time.monotonic()
        self.upload = _Upload(*sender, 0, msg.count - 1, now, now)
        self._request_next()

    def on_item(self, msg) -> None:
        """MISSION_ITEM_INT or MISSION_ITEM: the next item of the upload."""
        if msg.mission_type != MISSION:
            self._ack(msg, mav.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        up = self.upload
        if up is None:
            self._ack(msg, mav.MAV_MISSION_ERROR)  # no upload under way
            return
        if msg.seq != up.next_seq:
            self._ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (up.sysid, up.compid):
            self._ack(msg, mav.MAV_MISSION_DENIED)
            return
        try:
            item = self._decode(msg)
        except ItemRejected as exc:
            self.v.announce(4, f"Mission item {msg.seq} refused: {exc}")
            self.upload = None
            self._ack(msg, _RESULTS[exc.field])
            return
        if not self.mission.put(msg.seq, item):
            self.upload = None
            self._ack(msg, mav.MAV_MISSION_ERROR)
            return
        up.received_s = time.monotonic()
        up.next_seq += 1
        if up.next_seq > up.last_seq:
            self.upload = None
            self._complete(msg)
        else:
            self._request_next()

    @staticmethod
    def _decode(msg) -> MissionItem:
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":  # floats: degrees, or raw for the camera commands
            limits = (2e9, 2e9) if msg.command in _DEGREES_IN_XY else (90.0, 180.0)  # int32
            if not abs(x) <= limits[0]:
                raise ItemRejected("x", "latitude out of range")
            if not abs(y) <= limits[1]:
                raise ItemRejected("y", "longitude out of range")
            if msg.command not in _DEGREES_IN_XY:
                x, y = x * 1e7, y * 1e7
        return make_item(msg.command, msg.frame, params, int(x), int(y), msg.z)

    def _save(self) -> None:
        try:
            self.mission.save()
        except OSError as exc:
            self.v.announce(3, f"Mission not saved: {exc.strerror}")

    def _complete(self, msg) -> None:
        self._save()
        self.v.announce(6, "Flight plan received")
        self._ack(msg, mav.MAV_MISSION_ACCEPTED)

    def on_request_list(self, msg) -> None:
        """MISSION_REQUEST_LIST: how many items there are (home included)."""
        if msg.mission_type in EMPTY_TYPES:
            count = 0
        elif msg.mission_type != MISSION:
            self._ack(msg, mav.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        elif self.upload is not None:
            self._ack(msg, mav.MAV_MISSION_DENIED)
            return
        else:
            count = len(self.mission)
        self.v.send(mav.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), count, msg.mission_type
        ))  # fmt: skip

    def on_request(self, msg) -> None:
        """MISSION_REQUEST_INT (answered by MISSION_ITEM_INT) or MISSION_REQUEST (MISSION_ITEM)."""
        if msg.mission_type != MISSION:
            self._ack(msg, mav.MAV_MISSION_ERROR, msg.mission_type)
            return
        if self.upload is not None:
            self._ack(msg, mav.MAV_MISSION_DENIED)
            return
        count = len(self.mission)
        if msg.seq != 0 and msg.seq >= count:  # home can always be read
            self.v.send(mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), count, MISSION
            ))  # fmt: skip
            self._ack(msg, mav.MAV_MISSION_ERROR)
            return
        self.v.send(self._item_message(msg, msg.get_type() == "MISSION_REQUEST"))

    def _item_message(self, msg, legacy: bool):
        seq = msg.seq
        if seq == 0:
            lat, lon, alt = geodetic_from_ned(self.v.origin, *self.v.autopilot.home_ned)
            item = MissionItem(mav.MAV_CMD_NAV_WAYPOINT, x=round(lat * 1e7), y=round(lon * 1e7),
                               z=round(alt * 100) / 100, relative_alt=False)  # fmt: skip
        else:
            item = self.mission.items[seq]
        x, y = item.x, item.y
        current = int(seq == self.mission.nav_index)
        args = (msg.get_srcSystem(), msg.get_srcComponent(), seq, item.frame, item.command,
                current, 1, *item.params)  # fmt: skip
        if not legacy:
            return mav.MAVLink_mission_item_int_message(*args, x, y, item.z, MISSION)
        if item.command not in _DEGREES_IN_XY:
            x, y = x * 1e-7, y * 1e-7
        return mav.MAVLink_mission_item_message(*args, x, y, item.z, MISSION)

    def on_clear_all(self, msg) -> None:
        """MISSION_CLEAR_ALL: refused (ERROR) while the mission runs or an upload is under way."""
        if msg.mission_type in EMPTY_TYPES:
            self._ack(msg, mav.MAV_MISSION_ACCEPTED, msg.mission_type)  # nothing to clear
            return
        if msg.mission_type not in (MISSION, mav.MAV_MISSION_TYPE_ALL):
            self._ack(msg, mav.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        ok = self.upload is None and self.mission.clear()
        if ok:
            self._save()
        else:
            self.v.announce(4, "Mission clear refused: mission running or being uploaded")
        self._ack(msg, mav.MAV_MISSION_ACCEPTED if ok else mav.MAV_MISSION_ERROR, msg.mission_type)

    def on_set_current(self, msg) -> None:
        """MISSION_SET_CURRENT: answered with MISSION_CURRENT (it has no ack)."""
        if self.mission.set_current(msg.seq):
            self.v.send(self.mission_current())
        else:
            self.v.announce(4, f"Mission set current refused: no item {msg.seq} to fly")

    # -- commands (called from sitl.commands; Refusal -> FAILED, ValueError -> DENIED) ---------
    def mission_start(self, first_item: float, last_item: float) -> None:
        """MAV_CMD_MISSION_START: AUTO, allowed to take off, mission started or resumed."""
        if first_item or last_item:
            raise ValueError("first/last item are not supported")  # ArduCopter: DENIED
        self.v.autopilot.set_mode(CopterMode.AUTO)
        self.auto.mission_start(self.v.autopilot)

    def set_current_command(self, seq: float, reset: float) -> None:
        """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item, param2 = 1 resets the mission."""
        if reset == 1.0 and self.mission.state is not MissionState.RUNNING:
            self.mission.reset()
        if not self.mission.set_current(int(seq)):
            raise Refusal(f"Mission set current refused: no item {int(seq)} to fly")

    # -- periodic ---------------------------------------------------------------------------
    def update(self) -> None:
        """Re-send a request that went unanswered; cancel an upload that stalled."""
        up = self.upload
        if up is None:
            return
        now = time.monotonic()
        if now - up.received_s > UPLOAD_TIMEOUT_S:
            self.upload = None
            self.v.announce(4, "Mission upload timeout")
            self.v.send(mav.MAVLink_mission_ack_message(
                up.sysid, up.compid, mav.MAV_MISSION_OPERATION_CANCELLED, MISSION
            ))  # fmt: skip
        elif now - up.requested_s > RESEND_S:
            self._request_next()

    def mission_current(self):
        """MISSION_CURRENT as ArduPilot fills it: seq, total (without home), state, mode."""
        m = self.mission
        if len(m) <= 1:
            state = mav.MISSION_STATE_NO_MISSION
        elif m.state is MissionState.RUNNING:
            state = mav.MISSION_STATE_ACTIVE
        elif m.state is MissionState.COMPLETE:
            state = mav.MISSION_STATE_COMPLETE
        elif m.nav_index is None:
            state = mav.MISSION_STATE_NOT_STARTED
        else:
            state = mav.MISSION_STATE_PAUSED
        in_auto = int(self.v.autopilot.mode is self.auto)
        return mav.MAVLink_mission_current_message(
            m.nav_index or 0, max(0, len(m) - 1), state, in_auto
        )


def _on(method: str):
    return lambda v, msg: getattr(v.missions, method)(msg)


MISSION_HANDLERS = {
    "MISSION_COUNT": _on("on_count"),
    "MISSION_ITEM_INT": _on("on_item"),
    "MISSION_ITEM": _on("on_item"),
    "MISSION_REQUEST_LIST": _on("on_request_list"),
    "MISSION_REQUEST_INT": _on("on_request"),
    "MISSION_REQUEST": _on("on_request"),
    "MISSION_CLEAR_ALL": _on("on_clear_all"),
    "MISSION_SET_CURRENT": _on("on_set_current"),
}
MISSION_TARGETED = set(MISSION_HANDLERS)
