"""AUTO: fly the stored mission, as ArduCopter's ModeAuto does.

Flown: NAV_TAKEOFF, NAV_WAYPOINT (param1 hold time in whole seconds; reached within
the WPNAV_RADIUS parameter, default 2 m, since Copter does not keep param2), NAV_LOITER_TIME,
NAV_LAND (at the item's position, or where the vehicle is when lat/lon are 0) and
NAV_RETURN_TO_LAUNCH. Other navigation commands are skipped (ArduCopter flies some of them);
DO/CONDITION commands are reported reached at once, as ArduCopter reports commands it does not
act on. When the last item is done the vehicle holds where it stops (still in AUTO), or
disarms when it is on the ground, as ArduCopter's exit_mission does.

On the ground, armed: the mode is entered only if the next navigation command is a take-off
("Auto: Missing Takeoff Cmd"), and the take-off waits for MAV_CMD_MISSION_START (ArduCopter
waits for the pilot's throttle or that command: with no RC input the throttle is at zero).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from protocol.frames import ned_from_geodetic
from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode
from sitl.autopilot.mission import Mission, MissionItem, MissionState, is_nav
from sitl.autopilot.modes import FlightMode, Land, Rtl
from sitl.control import Setpoint

if TYPE_CHECKING:
    from sitl.autopilot.mode_host import ModeHost, Vector3

__all__ = ["Auto"]

TAKEOFF_DONE_M = 0.5  # take-off complete within this of its altitude ...
TAKEOFF_DONE_CLIMB_FRACTION = 0.1  # ... climbing at less than this fraction of WPNAV_SPEED_UP
TAKEOFF_MIN_CLIMB_M = 1.0  # ArduCopter climbs at least 1 m when taking off from the ground
FACE_WAYPOINT_MIN_M = 2.0  # WP_YAW_BEHAVIOR 2: face the next waypoint if it is this far

_TYPE_NAMES = {  # AP_Mission::Mission_Command::type()
    mav.MAV_CMD_NAV_TAKEOFF: "Takeoff",
    mav.MAV_CMD_NAV_WAYPOINT: "WP",
    mav.MAV_CMD_NAV_LOITER_TIME: "LoitTime",
    mav.MAV_CMD_NAV_LAND: "Land",
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
}


def _waypoint_radius_m(ap: ModeHost) -> float:
    """WPNAV_RADIUS (cm) in m: within it a waypoint counts as reached."""
    return ap.params["WPNAV_RADIUS"] / 100.0


class _Task:
    """One navigation command being flown: ``run`` gives the set point, ``done`` says when
    ArduCopter's verify would return true."""

    landing = False

    def run(self, ap: ModeHost) -> Setpoint | None:
        raise NotImplementedError

    def end_point(self, ap: ModeHost) -> Vector3:
        """Where the position target rests once the command is done (ArduCopter's loiter at
        mission end starts from there)."""
        return ap.stopping_point()

    def done(self, ap: ModeHost) -> bool:
        raise NotImplementedError


class _Takeoff(_Task):
    """Climb straight up to ``target_d`` (NED down, m); from the ground only once auto-armed."""

    def __init__(self, ap: ModeHost, target_d: float, auto: Auto) -> None:
        n, e, d = ap.position_ned
        floor = d - TAKEOFF_MIN_CLIMB_M if ap.landed else d  # never descend to take off
        self.target = (n, e, min(target_d, floor))
        self.yaw = ap.yaw
        self.auto = auto

    def run(self, ap: ModeHost) -> Setpoint | None:
        if ap.landed and self.auto.auto_armed:
            ap.taking_off = True
        return Setpoint.hold(self.target, self.yaw)

    def end_point(self, ap: ModeHost) -> Vector3:
        return self.target

    def done(self, ap: ModeHost) -> bool:
        """At the altitude and no longer climbing fast (AC_AutoTakeoff: the climb rate below a
        tenth of the maximum)."""
        climb_rate = -ap.velocity_ned[2]
        slow = climb_rate < TAKEOFF_DONE_CLIMB_FRACTION * ap.params["WPNAV_SPEED_UP"] / 100.0
        return not ap.landed and ap.position_ned[2] <= self.target[2] + TAKEOFF_DONE_M and slow


class _Waypoint(_Task):
    """Fly to ``target``, then hold ``hold_s`` there (NAV_WAYPOINT and NAV_LOITER_TIME)."""

    def __init__(self, ap: ModeHost, target: Vector3, hold_s: float) -> None:
        self.target = target
        self.hold_s = hold_s
        self.reached_at_s: float | None = None
        n, e, _ = ap.position_ned
        far = math.hypot(target[0] - n, target[1] - e) > FACE_WAYPOINT_MIN_M
        self.yaw = math.atan2(target[1] - e, target[0] - n) if far else ap.yaw

    def run(self, ap: ModeHost) -> Setpoint | None:
        return Setpoint.hold(self.target, self.yaw)

    def end_point(self, ap: ModeHost) -> Vector3:
        return self.target  # the track ends at the waypoint, not where the radius was crossed

    def done(self, ap: ModeHost) -> bool:
        if self.reached_at_s is None:
            if math.dist(ap.position_ned, self.target) > _waypoint_radius_m(ap):
                return False
            self.reached_at_s = ap.time_s
        return ap.time_s - self.reached_at_s >= self.hold_s


class _Land(_Task):
    """Fly to ``target_ne`` at the current altitude (if given), then LAND's descent there."""

    def __init__(self, ap: ModeHost, target_ne: tuple[float, float] | None) -> None:
        self.land = Land()
        self.yaw = ap.yaw
        self.target_ne = target_ne
        if target_ne is None:
            self.land.enter(ap)
        self.fly_d = ap.position_ned[2]

    @property
    def landing(self) -> bool:
        return self.target_ne is None

    def run(self, ap: ModeHost) -> Setpoint | None:
        if self.target_ne is not None:
            n, e, _ = ap.position_ned
            if math.hypot(self.target_ne[0] - n, self.target_ne[1] - e) > _waypoint_radius_m(ap):
                return Setpoint.hold((*self.target_ne, self.fly_d), self.yaw)
            self.land.hold_ned, self.land.hold_yaw = (*self.target_ne, self.fly_d), self.yaw
            self.target_ne = None
        return self.land.run(ap)

    def done(self, ap: ModeHost) -> bool:
        return self.landing and ap.landed


class _Rtl(_Task):
    """The RTL mode's climb, return and landing, flown from inside AUTO."""

    def __init__(self, ap: ModeHost) -> None:
        self.rtl = Rtl()
        self.rtl.enter(ap)

    @property
    def landing(self) -> bool:
        return self.rtl.landing

    def run(self, ap: ModeHost) -> Setpoint | None:
        return self.rtl.run(ap)

    def done(self, ap: ModeHost) -> bool:
        return self.rtl.landing and ap.landed


class Auto(FlightMode):
    """Fly :attr:`mission`; ``origin()`` gives the vehicle's (lat deg, lon deg, alt m AMSL)
    origin that the items' global positions are converted against (set by the vehicle)."""

    number = CopterMode.AUTO
    requires_position = True
    is_autopilot = True

    def __init__(self) -> None:
        super().__init__()
        self.mission = Mission()
        self.origin: Callable[[], Vector3] = lambda: (0.0, 0.0, 0.0)
        self.auto_armed = False  # ArduCopter's ap.auto_armed: may take off from the ground
        self._waiting_to_start = False
        self._task: _Task | None = None
        self._index: int | None = None  # the navigation command being flown
        self._after = 0  # where the search for the next command resumes
        self._version = -1

    def entry_refusal(self, ap: ModeHost) -> str | None:
        if not self.mission.present:
            return "no mission"
        if ap.armed and ap.landed and not self.mission.starts_with_takeoff():
            return "Missing Takeoff Cmd"  # ArduCopter: "Auto: Missing Takeoff Cmd"
        return None

    def enter(self, ap: ModeHost) -> None:
        super().enter(ap)
        self._waiting_to_start = True
        self.auto_armed = ap.flying
        self._task = None

    def exit(self, ap: ModeHost) -> None:
        if self.mission.state is MissionState.RUNNING:
            self.mission.state = MissionState.STOPPED
        self._task = None

    def mission_start(self, ap: ModeHost) -> None:
        """MAV_CMD_MISSION_START, once in AUTO: allowed to take off; starts or resumes the
        mission unless it is running."""
        self.auto_armed = True
        if self.mission.state is not MissionState.RUNNING:
            self._waiting_to_start = False
            self._start_or_resume(ap)

    @property
    def landing(self) -> bool:
        return self._task is not None and self._task.landing

    def run(self, ap: ModeHost) -> Setpoint | None:
        m = self.mission
        if self._waiting_to_start:
            self._waiting_to_start = False
            self._start_or_resume(ap)
        elif m.state is MissionState.RUNNING:
            # MISSION_SET_CURRENT jumps; an upload restarts a waypoint being flown (ArduCopter)
            restart = m.version != self._version and isinstance(self._task, _Waypoint)
            restart |= self._index is not None and self._index >= len(m)  # cut off by an upload
            self._version = m.version
            if m.nav_index != self._index or restart:
                self.hold_ned, self.hold_yaw = ap.stopping_point(), ap.yaw
                self._start_at(ap, m.nav_index if m.nav_index is not None else len(m))
            elif self._task is not None and self._task.done(ap):
                self._complete(ap)
        target = self._task.run(ap) if self._task else Setpoint.hold(self.hold_ned, self.hold_yaw)
        if not ap.armed or (ap.landed and not ap.taking_off):
            return None
        return target

    # -- the mission's progress -----------------------------------------------------------
    def _start_or_resume(self, ap: ModeHost) -> None:
        start = self.mission.resume_index()
        self.mission.state = MissionState.RUNNING
        self._start_at(ap, start if start is not None else len(self.mission))

    def _start_at(self, ap: ModeHost, index: int) -> None:
        """Start the first navigation command at or after ``index`` that can be flown."""
        m = self.mission
        self._version = m.version
        task = None
        while task is None:
            index = self._pass_do_items(ap, index)
            if index >= len(m):
                self._finish(ap)
                return
            task = self._make_task(ap, index, m.items[index])
            if task is None:
                index += 1
        self._task, self._index, m.nav_index = task, index, index
        self._after = self._pass_do_items(ap, index + 1)

    def _pass_do_items(self, ap: ModeHost, index: int) -> int:
        """Report DO/CONDITION items from ``index`` on as done; returns the next NAV index."""
        m = self.mission
        while index < len(m) and not is_nav(m.items[index].command):
            ap.announce(4, f"Skipping invalid cmd #{m.items[index].command}")
            m.on_reached(index)
            index += 1
        return index

    def _complete(self, ap: ModeHost) -> None:
        index = self._index
        if self.mission.items[index].command == mav.MAV_CMD_NAV_WAYPOINT:
            ap.announce(6, f"Reached command #{index}")
        self.mission.on_reached(index)
        self.hold_ned, self.hold_yaw = self._task.end_point(ap), ap.yaw
        self._start_at(ap, self._after)

    def _finish(self, ap: ModeHost) -> None:
        """exit_mission: hold at ``hold_ned`` (where the last command left the target, or the
        stopping point), or disarm if the vehicle is on the ground."""
        m = self.mission
        m.state = MissionState.COMPLETE
        self._task, self._index = None, m.nav_index
        if ap.armed and ap.landed:
            ap.disarm("Disarming motors")
            m.reset()  # ArduCopter resets the mission at disarm

    def _make_task(self, ap: ModeHost, index: int, item: MissionItem) -> _Task | None:
        command = item.command
        if command not in _TYPE_NAMES:
            ap.announce(4, f"Mission: {index} cmd {command} not flown here, skipped")
            return None
        ap.announce(6, f"Mission: {index} {_TYPE_NAMES[command]}")
        here = ap.position_ned
        if command == mav.MAV_CMD_NAV_TAKEOFF:
            return _Takeoff(ap, self._location(ap, item, here, alt_default=False)[2], self)
        if command in (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME):
            return _Waypoint(ap, self._location(ap, item, here), item.params[0])
        if command == mav.MAV_CMD_NAV_LAND:
            at_here = item.x == 0 and item.y == 0
            return _Land(ap, None if at_here else self._location(ap, item, here)[:2])
        return _Rtl(ap)

    def _location(
        self, ap: ModeHost, item: MissionItem, default: Vector3, alt_default: bool = True
    ) -> Vector3:
        """The item's position in the vehicle's NED frame; lat/lon 0 (and, for waypoints, an
        altitude of 0) take ``default``'s, as ArduCopter's loc_from_cmd does."""
        origin = self.origin()
        if item.x == 0 and item.y == 0:
            n, e = default[0], default[1]
        else:
            n, e, _ = ned_from_geodetic(origin, item.x * 1e-7, item.y * 1e-7, origin[2])
        if alt_default and item.z == 0.0:
            d = default[2]
        elif item.relative_alt:
            d = ap.home_ned[2] - item.z
        else:
            d = origin[2] - item.z
        return n, e, d
