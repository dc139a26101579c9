"""The stored mission, as ArduPilot's AP_Mission keeps it: items, the current one, its state.

No MAVLink conversation here (that is :mod:`sitl.mission_protocol`); command and frame numbers
are MAVLink's, because a mission item is a MAVLink command. Item 0 is home: it is stored like
any item when uploaded but always read back as the vehicle's home (ArduPilot does the same).

What an item keeps follows ArduCopter's storage: a location (lat/lon in 1e-7 degrees, altitude
in whole centimetres, relative to home or AMSL) and only the parameters ArduCopter keeps for
that command, so a download returns what ArduCopter would return (e.g. NAV_WAYPOINT keeps its
hold time in whole seconds and drops the acceptance radius; Copter uses WPNAV_RADIUS).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path

from protocol.mavlink import mavlink as mav

__all__ = ["ItemRejected", "Mission", "MissionItem", "MissionState", "make_item"]

MAX_ITEMS = 700  # a limit of our own; ArduCopter's depends on its board's storage
LOCATION_ALT_MAX_M = 83000.0  # ArduPilot's 24-bit centimetre altitude

# Commands ArduPilot's AP_Mission accepts in a mission (others: MAV_MISSION_UNSUPPORTED).
_ACCEPTED_NAMES = (
    "NAV_WAYPOINT",
    "NAV_LOITER_UNLIM",
    "NAV_LOITER_TURNS",
    "NAV_LOITER_TIME",
    "NAV_RETURN_TO_LAUNCH",
    "NAV_LAND",
    "NAV_TAKEOFF",
    "NAV_CONTINUE_AND_CHANGE_ALT",
    "NAV_LOITER_TO_ALT",
    "NAV_SPLINE_WAYPOINT",
    "NAV_ALTITUDE_WAIT",
    "NAV_VTOL_TAKEOFF",
    "NAV_VTOL_LAND",
    "NAV_GUIDED_ENABLE",
    "NAV_DELAY",
    "NAV_PAYLOAD_PLACE",
    "NAV_SET_YAW_SPEED",
    "CONDITION_DELAY",
    "CONDITION_DISTANCE",
    "CONDITION_YAW",
    "DO_SET_MODE",
    "DO_JUMP",
    "DO_CHANGE_SPEED",
    "DO_SET_HOME",
    "DO_SET_RELAY",
    "DO_REPEAT_RELAY",
    "DO_SET_SERVO",
    "DO_REPEAT_SERVO",
    "DO_LAND_START",
    "DO_GO_AROUND",
    "DO_SET_ROI",
    "DO_DIGICAM_CONFIGURE",
    "DO_DIGICAM_CONTROL",
    "DO_MOUNT_CONTROL",
    "DO_SET_CAM_TRIGG_DIST",
    "DO_FENCE_ENABLE",
    "DO_PARACHUTE",
    "DO_INVERTED_FLIGHT",
    "DO_GRIPPER",
    "DO_GUIDED_LIMITS",
    "DO_AUTOTUNE_ENABLE",
    "DO_VTOL_TRANSITION",
    "DO_SET_REVERSE",
    "DO_ENGINE_CONTROL",
    "DO_WINCH",
    "DO_SET_RESUME_REPEAT_DIST",
)
ACCEPTED_COMMANDS = frozenset(getattr(mav, f"MAV_CMD_{name}") for name in _ACCEPTED_NAMES)
# Commands whose x, y, z are a location (AP_Mission::stored_in_location).
_LOCATION_NAMES = (
    "NAV_WAYPOINT",
    "NAV_LOITER_UNLIM",
    "NAV_LOITER_TURNS",
    "NAV_LOITER_TIME",
    "NAV_LAND",
    "NAV_TAKEOFF",
    "NAV_CONTINUE_AND_CHANGE_ALT",
    "NAV_LOITER_TO_ALT",
    "NAV_SPLINE_WAYPOINT",
    "NAV_GUIDED_ENABLE",
    "DO_SET_HOME",
    "DO_LAND_START",
    "DO_GO_AROUND",
    "DO_SET_ROI",
    "NAV_VTOL_TAKEOFF",
    "NAV_VTOL_LAND",
    "NAV_PAYLOAD_PLACE",
)
LOCATION_COMMANDS = frozenset(getattr(mav, f"MAV_CMD_{name}") for name in _LOCATION_NAMES)
_ABSOLUTE_FRAMES = {mav.MAV_FRAME_MISSION, mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT}
_RELATIVE_FRAMES = {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
# Parameters that may be NaN, by command (AP_Mission::sanity_check_params; 0-based).
_NAN_ALLOWED = {
    mav.MAV_CMD_NAV_WAYPOINT: {3},
    mav.MAV_CMD_NAV_LAND: {3},
    mav.MAV_CMD_NAV_TAKEOFF: {3},
    mav.MAV_CMD_NAV_VTOL_TAKEOFF: {3},
    mav.MAV_CMD_NAV_VTOL_LAND: {2, 3},
}


def is_nav(command: int) -> bool:
    """A navigation command (AP_Mission::is_nav_cmd); the rest are DO/CONDITION commands."""
    return command <= mav.MAV_CMD_NAV_LAST or command == mav.MAV_CMD_NAV_SET_YAW_SPEED


class ItemRejected(ValueError):
    """An item was refused; ``field`` names what was wrong: "command", "frame", "param1".."param4",
    "x", "y" or "z" (the protocol turns it into the MAV_MISSION_* result)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(reason)
        self.field = field


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored command.

    ``x``/``y``: latitude/longitude in 1e-7 degrees for location commands (raw otherwise);
    ``z``: metres, above home when ``relative_alt`` else AMSL; ``params``: param1..param4 as
    ArduCopter keeps them.
    """

    command: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: int = 0
    y: int = 0
    z: float = 0.0
    relative_alt: bool = True

    @property
    def has_location(self) -> bool:
        return self.command in LOCATION_COMMANDS

    @property
    def frame(self) -> int:
        """The frame ArduPilot reports on download (GLOBAL_RELATIVE_ALT or GLOBAL)."""
        if self.has_location and self.relative_alt:
            return mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        return mav.MAV_FRAME_GLOBAL


def _uint16(value: float) -> float:
    """ArduPilot stores these parameters in a uint16 (whole seconds, metres)."""
    return float(min(65535, max(0, int(value))))


def _kept_params(command: int, p: tuple[float, float, float, float]):
    """The parameters ArduCopter's AP_Mission keeps for ``command`` (what a download returns)."""
    if command in (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_TAKEOFF):
        return (_uint16(p[0]), 0.0, 0.0, 0.0)
    if command == mav.MAV_CMD_NAV_LOITER_TIME:
        return (_uint16(p[0]), 0.0, -1.0 if p[2] < 0 else 1.0, 1.0 if p[3] > 0 else 0.0)
    if command == mav.MAV_CMD_NAV_LAND:
        return (_uint16(p[0]), 0.0, 0.0, -1.0 if p[3] < 0 else 1.0)
    if command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return (0.0, 0.0, 0.0, 0.0)
    return p  # commands we do not fly: kept as sent


def make_item(
    command: int, frame: int, params: tuple[float, float, float, float], x: int, y: int, z: float
) -> MissionItem:
    """Check one item as AP_Mission::mavlink_int_to_mission_cmd does and return what is stored.

    ``x``, ``y`` are MISSION_ITEM_INT's integers (1e-7 degrees for locations). Raises
    :class:`ItemRejected` naming the first bad field.
    """
    nan_ok = _NAN_ALLOWED.get(command, set())
    for i, value in enumerate(params):
        if math.isinf(value) or (math.isnan(value) and i not in nan_ok):
            raise ItemRejected(f"param{i + 1}", f"param{i + 1} is not a finite number")
    if command == 0 or command not in ACCEPTED_COMMANDS:
        raise ItemRejected("command", f"command {command} is not supported")
    params = tuple(0.0 if math.isnan(v) else float(v) for v in params)
    if command not in LOCATION_COMMANDS:
        return MissionItem(command, _kept_params(command, params), x, y, z)
    if abs(x) > 900_000_000:
        raise ItemRejected("x", "latitude out of range")
    if abs(y) > 1_800_000_000:
        raise ItemRejected("y", "longitude out of range")
    if math.isnan(z) or abs(z) >= LOCATION_ALT_MAX_M:
        raise ItemRejected("z", "altitude is not a number or out of range")
    if frame in _ABSOLUTE_FRAMES:
        relative = False
    elif frame in _RELATIVE_FRAMES:
        relative = True
    else:
        raise ItemRejected("frame", f"frame {frame} is not supported")
    return MissionItem(command, _kept_params(command, params), x, y, round(z * 100) / 100, relative)


class MissionState(Enum):
    """AP_Mission's mission_state."""

    STOPPED = "stopped"
    RUNNING = "running"
    COMPLETE = "complete"


class Mission:
    """The items (index 0 is home), which navigation command is current, and the state.

    :meth:`attach` names a JSON file the items are kept in (none: in memory only).
    ``on_reached(seq)`` is called when an item completes (the protocol sends
    MISSION_ITEM_REACHED). ``version`` changes with every change of the items, so a running
    AUTO mode notices an upload.
    """

    def __init__(self) -> None:
        self.items: list[MissionItem] = []
        self.state = MissionState.STOPPED
        self.nav_index: int | None = None
        self.version = 0
        self.path: Path | None = None
        self.on_reached: Callable[[int], None] = lambda seq: None

    # -- the items ------------------------------------------------------------------------
    def __len__(self) -> int:
        """AP_Mission::num_commands: the items including home (0 when none was ever loaded)."""
        return len(self.items)

    @property
    def present(self) -> bool:
        """There is something to fly (more than home)."""
        return len(self.items) > 1

    def truncate(self, count: int) -> None:
        """Drop the items from ``count`` on (an upload of ``count`` items begins)."""
        if len(self.items) > count:
            del self.items[count:]
            self._changed()

    def put(self, seq: int, item: MissionItem) -> bool:
        """Replace item ``seq``, or append it when ``seq`` is the next free index."""
        if seq < len(self.items):
            self.items[seq] = item
        elif seq == len(self.items) and seq < MAX_ITEMS:
            self.items.append(item)
        else:
            return False
        self._changed()
        return True

    def clear(self) -> bool:
        """Remove every item; refused (False) while the mission runs, as ArduPilot refuses."""
        if self.state is MissionState.RUNNING:
            return False
        self.items.clear()
        self.nav_index = None
        self._changed()
        return True

    def save(self) -> None:
        """Write the items to ``path`` (a completed upload or a clear)."""
        if self.path is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps([asdict(item) for item in self.items]), "utf-8")
        os.replace(tmp, self.path)

    def attach(self, path: Path) -> str | None:
        """Keep the items in ``path`` from now on, loading what it holds; returns why the
        file could not be read (the mission is then empty), or None."""
        self.path = path
        if not path.exists():
            return None
        try:
            rows = json.loads(path.read_text("utf-8"))
            self.items = [MissionItem(**{**row, "params": tuple(row["params"])}) for row in rows]
        except (OSError, ValueError, TypeError, KeyError) as exc:
            self.items = []
            return f"{path}: unreadable mission file ({exc}); mission empty"
        self._changed()
        return None

    def _changed(self) -> None:
        self.version += 1

    # -- navigation -----------------------------------------------------------------------
    def next_nav(self, start: int) -> int | None:
        """Index of the first navigation command at or after ``start`` (None: none left)."""
        for i in range(max(1, start), len(self.items)):
            if is_nav(self.items[i].command):
                return i
        return None

    def resume_index(self) -> int | None:
        """Where AUTO would begin (MIS_RESTART = 0: resume, or the first item after a finish)."""
        if self.state is MissionState.COMPLETE or self.nav_index is None:
            return self.next_nav(1)
        return self.nav_index

    def starts_with_takeoff(self) -> bool:
        """AP_Mission::starts_with_takeoff_cmd: the next navigation command (NAV_DELAY skipped)
        is a take-off."""
        index = self.resume_index()
        while index is not None:
            command = self.items[index].command
            if command == mav.MAV_CMD_NAV_TAKEOFF:
                return True
            if command != mav.MAV_CMD_NAV_DELAY:
                return False
            index = self.next_nav(index + 1)
        return False

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: make ``seq`` (0 means 1) the next command flown; False when it
        does not exist. A running mission jumps there; a stopped one will resume there."""
        if seq >= len(self.items) or len(self.items) <= 1:
            return False
        index = self.next_nav(max(1, seq))
        if index is None:
            return False
        self.nav_index = index
        if self.state is not MissionState.RUNNING:
            self.state = MissionState.STOPPED
        return True

    def reset(self) -> None:
        """Back to the first command (ArduPilot does this at disarm and for a reset request)."""
        self.nav_index = None
