"""How each autopilot is flown: its modes, its take-off, its setpoints and its parameters.

The ground station learns what it flies from the vehicle's HEARTBEAT (``autopilot``):
MAV_AUTOPILOT_ARDUPILOTMEGA (ArduCopter, and our sitl) or MAV_AUTOPILOT_PX4. Everything
that differs between the two is here, as data; the mission's phases ask the vehicle's
dialect (gcs/link/vehicle_link.py) and never look at mode numbers themselves.

================  ==============================  =========================================
                  ArduCopter (and our sitl)       PX4
================  ==============================  =========================================
follows targets   GUIDED (custom_mode 4)          OFFBOARD (main mode 6), entered only
                                                  while setpoints stream at > 2 Hz, left
                                                  when they stop for COM_OF_LOSS_T
mode command      DO_SET_MODE(1, mode)            DO_SET_MODE(1, main, sub)
take-off          NAV_TAKEOFF, param7 m above     NAV_TAKEOFF, param7 m above mean sea
                  home, in GUIDED                 level; AUTO.TAKEOFF, then AUTO.LOITER
setpoints         on change: GUIDED holds the     streamed: the last one resent every
                  last one                        SETPOINT_PERIOD_S of sim time
GCS-loss action   FS_GCS_ENABLE, FS_GCS_TIMEOUT   NAV_DLL_ACT, COM_DL_LOSS_T; offboard
                                                  loss COM_OBL_RC_ACT
top speed         WPNAV_SPEED (cm/s)              MPC_XY_VEL_MAX (m/s)
================  ==============================  =========================================

Sources: ArduCopter mode.h and GCS_Mavlink.cpp; PX4 px4_custom_mode.h, commander
(``handle_command_do_set_mode``, offboard checks), navigator (takeoff), the offboard
flight task and mavlink_receiver.cpp (SET_POSITION_TARGET_LOCAL_NED).
"""

from __future__ import annotations

from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode
from protocol.px4_modes import Px4Main, Px4Mode, px4_mode_name, split_px4_mode

__all__ = [
    "ARDUCOPTER",
    "PX4",
    "SETPOINT_PERIOD_S",
    "ArduCopterDialect",
    "Dialect",
    "Px4Dialect",
    "dialect_for",
]

SETPOINT_PERIOD_S = 0.2  # PX4: setpoints resent at 5 Hz of sim time (OFFBOARD needs > 2 Hz)


class Dialect:
    """One autopilot's way of being flown (the table in the module docstring).

    Attributes
    ----------
    name : summary.json's ``autopilot``.
    guided_name : the name of the mode that follows targets.
    streams_setpoints : the last target is resent every SETPOINT_PERIOD_S (PX4's OFFBOARD
        leaves without a stream).
    takeoff_amsl : NAV_TAKEOFF's param7 is an altitude above mean sea level (PX4), not
        metres above home (ArduCopter).
    guided_before_takeoff : the mode that follows targets is entered before arming
        (ArduCopter's GUIDED take-off); else once the take-off has begun (PX4's OFFBOARD,
        entered from AUTO.TAKEOFF).
    top_speed : (parameter, factor to m/s) of the horizontal speed limit.
    """

    name: str
    guided_name: str
    streams_setpoints: bool
    takeoff_amsl: bool
    guided_before_takeoff: bool
    top_speed: tuple[str, float]

    def follows_targets(self, custom_mode: int) -> bool:
        """The mode follows SET_POSITION_TARGET_LOCAL_NED (GUIDED, OFFBOARD)."""
        raise NotImplementedError

    def lands_on_its_own(self, custom_mode: int) -> bool:
        """The mode brings the vehicle down by itself (LAND, RTL)."""
        raise NotImplementedError

    def guided_command(self) -> tuple[float, ...]:
        """DO_SET_MODE's params for the mode that follows targets."""
        raise NotImplementedError

    def mode_name(self, custom_mode: int) -> str:
        """GUIDED, BRAKE, OFFBOARD, AUTO.LOITER, ... (the number when unknown)."""
        raise NotImplementedError


class ArduCopterDialect(Dialect):
    """ArduCopter's (and our sitl's): GUIDED, metres above home, targets on change."""

    name = "ArduPilot"
    guided_name = "GUIDED"
    streams_setpoints = False
    takeoff_amsl = False
    guided_before_takeoff = True
    top_speed = ("WPNAV_SPEED", 0.01)

    def follows_targets(self, custom_mode: int) -> bool:
        return custom_mode == CopterMode.GUIDED

    def lands_on_its_own(self, custom_mode: int) -> bool:
        return custom_mode in (CopterMode.LAND, CopterMode.RTL)

    def guided_command(self) -> tuple[float, ...]:
        return (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)

    def mode_name(self, custom_mode: int) -> str:
        try:
            return CopterMode(custom_mode).name
        except ValueError:
            return str(custom_mode)


class Px4Dialect(Dialect):
    """PX4's: OFFBOARD under a setpoint stream, AMSL take-off, main and sub modes."""

    name = "PX4"
    guided_name = "OFFBOARD"
    streams_setpoints = True
    takeoff_amsl = True
    guided_before_takeoff = False
    top_speed = ("MPC_XY_VEL_MAX", 1.0)

    def follows_targets(self, custom_mode: int) -> bool:
        return split_px4_mode(custom_mode)[0] == Px4Main.OFFBOARD

    def lands_on_its_own(self, custom_mode: int) -> bool:
        return custom_mode in (Px4Mode.AUTO_LAND, Px4Mode.AUTO_RTL)

    def guided_command(self) -> tuple[float, ...]:
        return (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4Main.OFFBOARD, 0)

    def mode_name(self, custom_mode: int) -> str:
        return px4_mode_name(custom_mode)


ARDUCOPTER = ArduCopterDialect()
PX4 = Px4Dialect()


def dialect_for(autopilot: int | None) -> Dialect:
    """The dialect of a HEARTBEAT.autopilot (ArduCopter's for anything not PX4: our sitl and
    the MAVLink vehicles that imitate ArduPilot)."""
    return PX4 if autopilot == mav.MAV_AUTOPILOT_PX4 else ARDUCOPTER
