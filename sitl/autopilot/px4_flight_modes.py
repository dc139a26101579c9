"""PX4's flight modes (its navigation states), one class each, on our mode hooks.

PX4's commander picks the navigation state; its navigator flies the AUTO ones
(src/modules/navigator: loiter.cpp, takeoff.cpp, land.cpp, rtl.cpp) and the offboard control
follows the GCS's setpoints. Each here is one of our flight modes (sitl.autopilot.modes) with
PX4's ``custom_mode`` (protocol/px4_modes.py, src/modules/commander/px4_custom_mode.h) and
``name`` (``mode_util::nav_state_names``, src/lib/modes/ui.hpp: "Hold", "Offboard", ...), and
the requirements the commander checks (src/modules/commander/ModeUtil/mode_requirements.cpp):
``allows_arming`` is False for the modes in ``mode_req_prevent_arming`` (Return, Land) and for
the ones not flown here; ``requires_position`` for the local and global position ones (Hold,
Takeoff, Return); OFFBOARD also needs the offboard signal (the autopilot checks it).

The modes that need sticks (Manual, Altitude, Position, Stabilized, Acro ...: no RC or joystick
here, as PX4 SITL has none with COM_RC_IN_MODE 1), a mission (PX4's missions are not flown
here), a target to follow, a precision-landing target or an external component are
:class:`Unflown`: PX4 allows any mode change while disarmed, so they can be chosen on the ground,
but they never arm and cannot be entered armed.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.modes import CopterMode
from protocol.px4_modes import Px4Main, Px4Mode, Px4Sub, px4_custom_mode
from sitl.autopilot.modes import Brake, FlightMode, Guided, Land, Rtl, Stabilize
from sitl.control import Setpoint

if TYPE_CHECKING:
    from sitl.autopilot.mode_host import ModeHost

__all__ = ["ALT_ACCEPTANCE_M", "NAV_ACC_RAD_M", "Hold", "Offboard", "Px4Land", "Px4Return",
           "Takeoff", "Unflown", "px4_modes"]  # fmt: skip

ALT_ACCEPTANCE_M = 0.8  # NAV_MC_ALT_RAD's default (navigator_params.c): take-off reached within
NAV_ACC_RAD_M = 10.0  # NAV_ACC_RAD's default (navigator_params.c): a waypoint reached within


class Hold(Brake):
    """AUTO.LOITER, "Hold": stop and hold where the vehicle stops. PX4's Loiter for a
    multicopter (loiter.cpp ``set_loiter_position``) holds the stopping point ahead of it
    (``setLoiterItemFromCurrentPositionWithBraking``): :class:`Brake`'s braking path is that.
    PX4 holds the altitude it has as Hold begins, this the altitude at which its climb or
    descent stops (so a take-off's Hold is at the take-off altitude, as PX4's ends up). On the
    ground it idles (NAV_CMD_IDLE). PX4 boots in it without RC; a vehicle may arm in it."""

    custom_mode = Px4Mode.AUTO_LOITER
    name = "Hold"
    allows_arming = True


class Takeoff(FlightMode):
    """AUTO.TAKEOFF, "Takeoff", as PX4's navigator flies a multicopter's (takeoff.cpp
    ``set_takeoff_position``, mission_block.cpp ``is_mission_item_reached_or_completed``).

    It climbs where it stands (or over the point NAV_TAKEOFF gave) to the altitude asked for,
    :attr:`altitude_m` above home, set by the autopilot before it starts (NaN, as a plain mode
    change: MIS_TAKEOFF_ALT above where it is, "Using default takeoff altitude: 2.5 m"), never
    down ("Already higher than takeoff altitude"), at MPC_TKO_SPEED in its first 10 m (the
    autopilot's climb limit, as FlightTaskAuto's). It is :attr:`completed` once within
    NAV_MC_ALT_RAD (:data:`ALT_ACCEPTANCE_M`) of that altitude, or half the climb above home
    when that is smaller; the commander then switches to Hold. Entered on the ground disarmed,
    it climbs as soon as the vehicle is armed.
    """

    number = CopterMode.GUIDED  # the ArduCopter mode that takes off (SYS_STATUS's bits)
    custom_mode = Px4Mode.AUTO_TAKEOFF
    name = "Takeoff"
    allows_arming = True
    requires_position = True

    def __init__(self) -> None:
        super().__init__()
        self.altitude_m = math.nan  # the next start's altitude above home (NaN: the default)
        self.point_ne: tuple[float, float] | None = None  # ... and where (None: here)
        self.completed = False
        self._acceptance_m = ALT_ACCEPTANCE_M

    def enter(self, ap: ModeHost) -> None:
        self.start(ap)

    def start(self, ap: ModeHost) -> None:
        """(Re)start the climb with :attr:`altitude_m` and :attr:`point_ne`, which go back to
        the defaults for the next start."""
        n, e, d = ap.position_ned
        if math.isnan(self.altitude_m):
            climb_m = ap.params["MIS_TAKEOFF_ALT"]
            target_d = d - climb_m
            ap.announce(6, f"Using default takeoff altitude: {climb_m:.1f} m\t")
        else:
            target_d = ap.home_ned[2] - self.altitude_m
        if target_d > d:
            target_d = d
            ap.announce(2, "Already higher than takeoff altitude\t")
        climb_above_home = ap.home_ned[2] - target_d
        self._acceptance_m = ALT_ACCEPTANCE_M
        if 0.0 < climb_above_home < ALT_ACCEPTANCE_M:
            self._acceptance_m = climb_above_home / 2.0
        self.hold_ned = (*(self.point_ne or (n, e)), target_d)
        self.hold_yaw = ap.yaw
        self.altitude_m, self.point_ne = math.nan, None
        self.completed = False

    def run(self, ap: ModeHost) -> Setpoint | None:
        if not ap.landed and ap.position_ned[2] < self.hold_ned[2] + self._acceptance_m:
            self.completed = True
        ap.taking_off = not self.completed
        return Setpoint.hold(self.hold_ned, self.hold_yaw)

    def exit(self, ap: ModeHost) -> None:
        ap.taking_off = False


class Offboard(Guided):
    """OFFBOARD, "Offboard": fly the GCS's SET_POSITION_TARGET_* setpoints (position, velocity
    and yaw as their type_mask says), as PX4's offboard control follows trajectory_setpoint
    (mavlink_receiver.cpp publishes one only in OFFBOARD). The autopilot enters it only while
    setpoints arrive (the offboard signal) and hands it the last one at once; it flies each
    until the next (no GUIDED-like 3 s velocity timeout: losing the signal is a failsafe),
    from the ground too (a setpoint above it takes it off)."""

    custom_mode = Px4Mode.OFFBOARD
    name = "Offboard"
    requires_position = False  # the offboard signal covers it (offboardCheck.cpp)

    def run(self, ap: ModeHost) -> Setpoint | None:
        if self.target is None:
            return super().run(ap)
        return self.target


class Px4Land(Land):
    """AUTO.LAND, "Land": descend where it is (land.cpp), touch down; the commander disarms
    COM_DISARM_LAND after the touchdown. Always enterable (the commander forces it)."""

    custom_mode = Px4Mode.AUTO_LAND
    name = "Land"


class Px4Return(Rtl):
    """AUTO.RTL, "Return": fly home at the return altitude, land there ("RTL: land at
    destination"), as PX4's RTL_TYPE 0 for a multicopter (rtl.cpp ``computeReturnAltitude``,
    rtl_direct.cpp). With RTL_CONE_ANG's default cone, within NAV_ACC_RAD (10 m) of home the
    return altitude is twice the distance from home, farther out RTL_RETURN_ALT (at least
    2 NAV_ACC_RAD); never lower than where the vehicle is, nor above RTL_RETURN_ALT (held in
    our RTL_ALT). RTL_DESCEND_ALT's stop on the way down (RTL_LAND_DELAY 0: none) is not
    flown, nor is "RTL: start return at ..." said (it names an AMSL altitude)."""

    custom_mode = Px4Mode.AUTO_RTL
    name = "Return"
    landing_text = "RTL: land at destination\t"

    def enter(self, ap: ModeHost) -> None:
        super().enter(ap)
        n, e, d = ap.position_ned
        home_n, home_e, home_d = ap.home_ned
        distance_m = math.hypot(n - home_n, e - home_e)
        highest_m = ap.params["RTL_ALT"] / 100.0
        up_m = max(highest_m, 2.0 * NAV_ACC_RAD_M)
        if distance_m <= NAV_ACC_RAD_M:
            up_m = 2.0 * distance_m
        here_m = home_d - d
        up_m = here_m if up_m < here_m else min(up_m, highest_m)  # PX4's constrain
        self.return_d = home_d - up_m


class Unflown(Stabilize):
    """A PX4 mode this vehicle does not fly (see the module docstring): motors off, no arming."""

    allows_arming = False

    def __init__(self, custom_mode: int, name: str) -> None:
        super().__init__()
        self.custom_mode = custom_mode
        self._name = name

    @property
    def name(self) -> str:
        return self._name


_UNFLOWN = (
    (Px4Mode.MANUAL, "Manual"), (Px4Mode.ALTCTL, "Altitude"), (Px4Mode.POSCTL, "Position"),
    (Px4Mode.POSITION_SLOW, "Position Slow"), (Px4Mode.ALTITUDE_CRUISE, "Altitude Cruise"),
    (Px4Mode.ACRO, "Acro"), (Px4Mode.STABILIZED, "Stabilized"), (Px4Mode.AUTO_MISSION, "Mission"),
    (Px4Mode.AUTO_FOLLOW_TARGET, "Follow Target"), (Px4Mode.AUTO_PRECLAND, "Precision Landing"),
    *((px4_custom_mode(Px4Main.AUTO, Px4Sub.EXTERNAL1 + i), f"External {i + 1}")
      for i in range(8)),
)  # fmt: skip


def px4_modes() -> dict[int, FlightMode]:
    """One vehicle's PX4 modes, by custom_mode: every mode DO_SET_MODE can name."""
    modes = [Hold(), Takeoff(), Offboard(), Px4Land(), Px4Return()]
    modes += [Unflown(custom_mode, name) for custom_mode, name in _UNFLOWN]
    return {int(mode.custom_mode): mode for mode in modes}
