"""PX4's commander on our vehicle: its modes, arming, take-off, offboard rules and failsafes.

Read from PX4-Autopilot main (2026-03), src/modules/commander: Commander.cpp
(``handle_command``: DO_SET_MODE, COMPONENT_ARM_DISARM, NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH; ``arm``, ``disarm``, ``handleAutoDisarm``, ``dataLinkCheck``,
``printRejectMode``, the switch to Hold when a take-off completes), UserModeIntention.cpp/.hpp,
HealthAndArmingChecks (modeCheck.cpp, offboardCheck.cpp, rcAndDataLinkCheck.cpp) and
failsafe/ (:mod:`sitl.autopilot.px4_failsafe`).

- Modes: the user's mode (:attr:`Px4Autopilot.user_mode`, PX4's user intention) and the mode
  flown (:attr:`~sitl.autopilot.autopilot.Autopilot.mode`, its navigation state), which a
  failsafe may override. Any mode may be chosen while disarmed; armed, only one that can run
  ("Switching to Offboard is currently not available"), but Land always. PX4 boots in Hold
  (AUTO.LOITER) without RC, and after disarming goes back to the last mode chosen that allows
  arming (not Takeoff).
- OFFBOARD can run while SET_POSITION_TARGET_* setpoints arrive: the last one within
  COM_OF_LOSS_T (PX4's offboard signal; its docs say "> 2 Hz"). Setpoints are taken in any
  mode (they keep the signal alive) but flown only in OFFBOARD.
- Arming is refused ("Arming denied: Resolve system health failures first") before the
  position estimate, in a mode that prevents arming or cannot run, and without a GCS when
  NAV_DLL_ACT is set. PX4 runs these checks on every arming from MAVLink, even one with the
  force magic (21196 forces only internal commands). It disarms by itself COM_DISARM_LAND
  after landing, and COM_SPOOLUP_TIME + COM_DISARM_PRFLT after arming without a take-off.
- The GCS connection is lost COM_DL_LOSS_T after its heartbeats stop counting (a
  MAV_TYPE_GCS heartbeat from any system counts for HEARTBEAT_TIMEOUT_US, 2.5 s:
  mavlink_receiver.cpp, msg/TelemetryStatus.msg).

Refusals are CRITICAL STATUSTEXTs, as PX4's ``mavlink_log_critical`` sends them (the command
answers are the MAVLink side's: sitl/px4_commands.py); the texts PX4 also sends as events end
with a tab, as PX4 sends them ("Armed by external command" and a tab). PX4 tells most reasons for a
failed arming check only in its events protocol, which this vehicle does not speak; what it
says over STATUSTEXT is "Arming denied: ..." after a "Preflight Fail: ..." where the check has
one (PX4 SIH says "Preflight Fail: heading estimate not stable" in its first seconds).

No fence, battery or position failsafes: this vehicle has none of PX4's (no geofence by
default, the battery lasts, the estimate never fails).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from protocol.px4_modes import (
    POSCTL_SLOW,
    Px4Main,
    Px4Mode,
    Px4Sub,
    px4_custom_mode,
    split_px4_mode,
)
from sitl.autopilot.autopilot import Autopilot, Refusal, absurd_target
from sitl.autopilot.modes import FlightMode
from sitl.autopilot.parameters import ParamStore
from sitl.autopilot.px4_failsafe import (
    Action,
    Failsafe,
    action_mode,
    gcs_loss_action,
    offboard_loss_action,
)
from sitl.autopilot.px4_flight_modes import Offboard, Takeoff, Unflown, px4_modes
from sitl.control import Setpoint
from sitl.simulation import Simulation

__all__ = ["ARMING_DENIED", "GCS_HEARTBEAT_TIMEOUT_S", "SPOOLUP_S", "Px4Autopilot"]

ARMING_DENIED = "Arming denied: Resolve system health failures first\t"
GCS_HEARTBEAT_TIMEOUT_S = 2.5  # TelemetryStatus.msg HEARTBEAT_TIMEOUT_US: a heartbeat counts
SPOOLUP_S = 1.0  # COM_SPOOLUP_TIME's default
CRITICAL, WARNING, INFO = 2, 4, 6  # MAV_SEVERITY of mavlink_log_critical, _warning, _info
_AUTO_SUBS = {Px4Sub.TAKEOFF, Px4Sub.LOITER, Px4Sub.MISSION, Px4Sub.RTL, Px4Sub.LAND,
              Px4Sub.FOLLOW_TARGET, Px4Sub.PRECLAND,
              *range(Px4Sub.EXTERNAL1, Px4Sub.EXTERNAL1 + 8)}  # fmt: skip
_SUBLESS_MAINS = {Px4Main.MANUAL, Px4Main.ALTCTL, Px4Main.ALTITUDE_CRUISE, Px4Main.ACRO,
                  Px4Main.STABILIZED, Px4Main.OFFBOARD}  # fmt: skip


class Px4Autopilot(Autopilot):
    """One vehicle's flight logic with PX4's rules (see the module docstring); the plant, the
    flight controller, the clock and the modes' hooks are :class:`Autopilot`'s.

    Parameters
    ----------
    sim, params, announce, position_ready_s : as :class:`Autopilot`'s; ``params`` holds PX4's
        settings too (sitl.autopilot.px4_parameters).
    """

    announces_modes = False  # PX4 sends no STATUSTEXT when its mode changes

    def __init__(
        self,
        sim: Simulation,
        params: ParamStore,
        announce: Callable[[int, str], None],
        position_ready_s: float = 3.0,
    ) -> None:
        super().__init__(sim, params, announce, position_ready_s)
        self.modes = px4_modes()
        self.user_mode: FlightMode = self.modes[Px4Mode.AUTO_LOITER]
        self.mode = self.user_mode
        self._mode_after_disarm = self.user_mode
        self.offboard_setpoint: Setpoint | None = None  # the last SET_POSITION_TARGET_*
        self._offboard_setpoint_s = -math.inf
        self.gcs_lost = True  # PX4 boots with vehicle_status.gcs_connection_lost set
        self.px4_failsafe = Failsafe()
        self._taken_off = False  # since arming (PX4's _have_taken_off_since_arming)
        self._armed_s = 0.0

    # -- state ------------------------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the mode flown."""
        return int(self.mode.custom_mode)

    @property
    def in_failsafe(self) -> bool:
        """A failsafe action flies the vehicle (PX4's vehicle_status.failsafe)."""
        return self.px4_failsafe.selected > Action.WARN

    @property
    def offboard_signal(self) -> bool:
        """A setpoint came within COM_OF_LOSS_T (one with a position needs the position
        estimate too: offboardCheck.cpp)."""
        sp = self.offboard_setpoint
        if sp is None or self.time_s - self._offboard_setpoint_s > self.params["COM_OF_LOSS_T"]:
            return False
        return self.position_ready or sp.position_ned is None

    def can_run(self, mode: FlightMode) -> bool:
        """PX4's ``modeCanRun``: the mode's requirements are met now."""
        if isinstance(mode, Unflown):
            return False
        if mode.requires_position and not self.position_ready:
            return False
        return self.offboard_signal or not isinstance(mode, Offboard)

    # -- commands ---------------------------------------------------------------------------
    def arming_failure(self) -> Refusal | None:
        """Why arming would be refused now (PX4's ``canArm`` of the mode flown), or None."""
        gcs_needed = self.params["NAV_DLL_ACT"] > 0 and self.gcs_lost
        mode = self.mode
        if self.position_ready and mode.allows_arming and self.can_run(mode) and not gcs_needed:
            return None
        return Refusal(ARMING_DENIED, CRITICAL)

    def arm(self, force: bool = False) -> None:
        """Arm, or raise the :class:`Refusal` of :meth:`arming_failure` (``force`` is not
        honoured: see the module docstring); home moves to where it arms (COM_HOME_EN)."""
        if self.armed:
            return
        failure = self.arming_failure()
        if failure is not None:
            preflight = self._preflight_failure()
            if preflight is not None:
                self.announce(*preflight)
            raise failure
        self.armed = True
        self._armed_s = self._landed_since_s = self.time_s
        self._taken_off = False
        self._set_home()
        self.px4_failsafe.reset()
        self.announce(INFO, "Armed by external command\t")

    def _preflight_failure(self) -> tuple[int, str] | None:
        """The "Preflight Fail: ..." STATUSTEXT (severity, text) PX4's checks send for a
        refused arming where they have one: its EKF2 in PX4 SITL's first seconds
        (estimatorCheck.cpp), no GCS with NAV_DLL_ACT set (rcAndDataLinkCheck.cpp)."""
        if not self.position_ready:
            return CRITICAL, "Preflight Fail: heading estimate not stable"
        if self.params["NAV_DLL_ACT"] > 0 and self.gcs_lost:
            return WARNING, "Preflight Fail: No connection to the GCS"
        return None

    def disarm(self, reason: str = "Disarmed by external command\t", force: bool = False) -> None:
        """Disarm (refused in the air unless ``force``); the user's mode becomes the last one
        chosen that allows arming."""
        if not self.armed:
            return
        if not self.landed and not force:
            raise Refusal("Disarming denied: not landed\t", CRITICAL)
        self.armed = False
        self.taking_off = self._taken_off = False
        self.px4_failsafe.reset()
        self.user_mode = self._mode_after_disarm
        self._fly(self.user_mode)
        self.announce(INFO, reason)

    def set_mode(self, number: int) -> None:
        """The mode PX4's DO_SET_MODE (main and sub mode) or SET_MODE (custom_mode) names, or
        :class:`Refusal`: "Unsupported main mode", "Unsupported auto mode", or one that cannot
        run while armed. AUTO with no sub mode is Mission; POSCTL's sub modes other than
        Position Slow are Position."""
        main, sub = split_px4_mode(number)
        if main == Px4Main.AUTO:
            sub = sub or Px4Sub.MISSION
            if sub not in _AUTO_SUBS:
                raise Refusal("Unsupported auto mode\t", CRITICAL)
        elif main == Px4Main.POSCTL:
            sub = POSCTL_SLOW if sub == POSCTL_SLOW else 0
        elif main in _SUBLESS_MAINS:
            sub = 0
        else:
            raise Refusal("Unsupported main mode\t", CRITICAL)
        mode = self.modes[px4_custom_mode(main, sub)]
        self._choose(mode, force=mode is self.modes[Px4Mode.AUTO_LAND])

    def takeoff(self, altitude_m: float, point_ne: tuple[float, float] | None = None) -> None:
        """NAV_TAKEOFF: AUTO.TAKEOFF to ``altitude_m`` above home (NaN: MIS_TAKEOFF_ALT above
        where it is) over ``point_ne`` (None: where it stands); accepted disarmed too (it
        climbs once armed). Refused only as a mode change is."""
        mode = self.modes[Px4Mode.AUTO_TAKEOFF]
        restart = self.mode is mode
        mode.altitude_m, mode.point_ne = altitude_m, point_ne
        try:
            self._choose(mode)
        except Refusal:
            mode.altitude_m, mode.point_ne = math.nan, None
            raise
        if restart:
            mode.start(self)

    def land(self) -> None:
        """NAV_LAND: Land where it is, always accepted."""
        self._choose(self.modes[Px4Mode.AUTO_LAND], force=True)
        self.announce(INFO, "Landing at current position\t")

    def return_to_launch(self) -> None:
        """NAV_RETURN_TO_LAUNCH: Return."""
        self._choose(self.modes[Px4Mode.AUTO_RTL])
        self.announce(INFO, "Returning to launch\t")

    def set_guided_target(self, target: Setpoint) -> None:
        """A SET_POSITION_TARGET_* setpoint: it keeps the offboard signal alive in any mode and
        is flown in OFFBOARD; refused only when absurd."""
        absurd = absurd_target(target)
        if absurd:
            raise Refusal(absurd)
        self.offboard_setpoint = target
        self._offboard_setpoint_s = self.time_s
        if isinstance(self.mode, Offboard):
            self.mode.set_target(self, target)

    def gcs_heartbeat(self) -> None:
        """A MAV_TYPE_GCS heartbeat arrived: the GCS connection is up again ("GCS connection
        regained" when it had been heard before); a failsafe it caused stays until the next
        mode change."""
        heard_before = self.last_gcs_heartbeat_s is not None
        self.last_gcs_heartbeat_s = self.time_s
        if self.gcs_lost:
            self.gcs_lost = False
            if heard_before:
                self.announce(INFO, "GCS connection regained\t")

    # -- the commander ----------------------------------------------------------------------
    def _choose(self, mode: FlightMode, force: bool = False) -> None:
        """PX4's ``UserModeIntention::change``: the user's mode becomes ``mode``, or
        :class:`Refusal` while armed when it cannot run (unless ``force``)."""
        if self.armed and not force and not self.can_run(mode):
            raise Refusal(f"Switching to {mode.name} is currently not available\t", CRITICAL)
        self.user_mode = mode
        if mode.allows_arming and not isinstance(mode, Takeoff):
            self._mode_after_disarm = mode
        self.px4_failsafe.mode_change_requested()
        if self.armed:
            self._select_mode()
        else:
            self._fly(mode)

    def _select_mode(self) -> None:
        """One commander tick while armed: the failsafe's action, and the mode it flies."""
        p = self.params
        link_loss = Action.NONE
        if self.gcs_lost and self.user_mode is not self.modes[Px4Mode.AUTO_LAND]:
            link_loss = gcs_loss_action(p["NAV_DLL_ACT"])
        offboard_loss = Action.NONE
        if isinstance(self.user_mode, Offboard) and not self.offboard_signal:
            offboard_loss = offboard_loss_action(p["COM_OBL_RC_ACT"], p["NAV_RCL_ACT"])
        selection = self.px4_failsafe.update(
            self.time_s, self.user_mode.custom_mode, link_loss, offboard_loss,
            p["COM_FAIL_ACT_T"],
        )  # fmt: skip
        for text in selection.texts:
            self.announce(CRITICAL, text)
        if selection.action in (Action.DISARM, Action.TERMINATE):
            self.disarm("Disarmed by failsafe\t", force=True)  # Terminate: motors off as well
            return
        flown = action_mode(selection.action)
        self._fly(self.modes[flown] if flown is not None else self.user_mode)

    def _fly(self, mode: FlightMode) -> None:
        """Make ``mode`` the mode flown; OFFBOARD starts from the last setpoint."""
        if mode is self.mode:
            return
        self._switch(mode)
        if isinstance(mode, Offboard) and self.offboard_setpoint is not None:
            mode.set_target(self, self.offboard_setpoint)

    # -- the checks of every tick (Autopilot._tick) -------------------------------------------
    def _vertical_speeds(self) -> tuple[float, float]:
        """Landing as :class:`Autopilot`'s (MPC_LAND_SPEED in the last 10 m); a take-off
        climbs at MPC_TKO_SPEED in its first MPC_LAND_ALT1 (10 m) above home
        (FlightTaskAuto.cpp)."""
        down, up = super()._vertical_speeds()
        if isinstance(self.mode, Takeoff) and self.position_ned[2] > self.home_ned[2] - 10.0:
            up = min(up, self.params["MPC_TKO_SPEED"])
        return down, up

    def _announce_position_estimate(self) -> None:
        """PX4's EKF2 says nothing over MAVLink when it has a position."""

    def _check_gcs_failsafe(self) -> None:
        """The GCS connection is lost COM_DL_LOSS_T after its heartbeat stopped counting
        (Commander::dataLinkCheck), armed or not."""
        last = self.last_gcs_heartbeat_s
        if self.gcs_lost or last is None:
            return
        if self.time_s - last > GCS_HEARTBEAT_TIMEOUT_S + self.params["COM_DL_LOSS_T"]:
            self.gcs_lost = True
            self.announce(INFO, "Connection to ground station lost\t")

    def _check_failsafes(self) -> None:
        self._select_mode()

    def _check_landed(self) -> None:
        """Take-offs and landings detected (Commander::landDetectorUpdate), Hold when a
        take-off completes, and the auto-disarms (Commander::handleAutoDisarm)."""
        if not self.armed:
            return
        if not self.landed:
            if self._landed_since_s is not None:
                self._landed_since_s = None
                self._taken_off = True
                self.announce(INFO, "Takeoff detected\t")
            takeoff = self.modes[Px4Mode.AUTO_TAKEOFF]
            if self.mode is takeoff and takeoff.completed:
                self._choose(self.modes[Px4Mode.AUTO_LOITER], force=True)
            return
        if self._landed_since_s is None:
            self._landed_since_s = self.time_s
            self.announce(INFO, "Landing detected\t")
        p = self.params
        if self._taken_off:
            if 0.0 < p["COM_DISARM_LAND"] <= self.time_s - self._landed_since_s:
                self.disarm("Disarmed by landing\t")
        elif 0.0 < p["COM_DISARM_PRFLT"] <= self.time_s - self._armed_s - SPOOLUP_S:
            self.disarm("Disarmed by auto preflight disarming\t")
