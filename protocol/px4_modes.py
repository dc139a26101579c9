"""PX4's flight modes on the wire: HEARTBEAT.custom_mode as main mode and sub mode.

PX4 packs its mode into custom_mode as a union (src/modules/commander/px4_custom_mode.h):
byte 0 and 1 reserved, byte 2 the main mode, byte 3 the sub mode (AUTO's, POSCTL's), so
AUTO.MISSION is 0x04040000. A ground station commands one with MAV_CMD_DO_SET_MODE, param1
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 the main mode, param3 the sub mode
(mavlink_receiver / commander ``handle_command_do_set_mode``). POSCTL has sub modes of its own
(``PX4_CUSTOM_SUB_MODE_POSCTL``: 2 is Position Slow).
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "POSCTL_SLOW",
    "Px4Main",
    "Px4Mode",
    "Px4Sub",
    "px4_custom_mode",
    "px4_mode_name",
    "split_px4_mode",
]


class Px4Main(IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    TERMINATION = 10
    ALTITUDE_CRUISE = 11


class Px4Sub(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_* (the sub modes of AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10
    EXTERNAL1 = 11  # ... EXTERNAL8 = 18: modes registered by external components


POSCTL_SLOW = 2  # PX4_CUSTOM_SUB_MODE_POSCTL_SLOW: POSCTL's sub mode "Position Slow"


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a main mode and (for AUTO, POSCTL) a sub mode."""
    return (int(main) << 16) | (int(sub) << 24)


def split_px4_mode(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class Px4Mode(IntEnum):
    """The custom_mode values of the modes this project commands or meets."""

    MANUAL = px4_custom_mode(Px4Main.MANUAL)
    ALTCTL = px4_custom_mode(Px4Main.ALTCTL)
    POSCTL = px4_custom_mode(Px4Main.POSCTL)
    POSITION_SLOW = px4_custom_mode(Px4Main.POSCTL, POSCTL_SLOW)
    ACRO = px4_custom_mode(Px4Main.ACRO)
    OFFBOARD = px4_custom_mode(Px4Main.OFFBOARD)
    STABILIZED = px4_custom_mode(Px4Main.STABILIZED)
    ALTITUDE_CRUISE = px4_custom_mode(Px4Main.ALTITUDE_CRUISE)
    AUTO_READY = px4_custom_mode(Px4Main.AUTO, Px4Sub.READY)
    AUTO_TAKEOFF = px4_custom_mode(Px4Main.AUTO, Px4Sub.TAKEOFF)
    AUTO_LOITER = px4_custom_mode(Px4Main.AUTO, Px4Sub.LOITER)
    AUTO_MISSION = px4_custom_mode(Px4Main.AUTO, Px4Sub.MISSION)
    AUTO_RTL = px4_custom_mode(Px4Main.AUTO, Px4Sub.RTL)
    AUTO_LAND = px4_custom_mode(Px4Main.AUTO, Px4Sub.LAND)
    AUTO_FOLLOW_TARGET = px4_custom_mode(Px4Main.AUTO, Px4Sub.FOLLOW_TARGET)
    AUTO_PRECLAND = px4_custom_mode(Px4Main.AUTO, Px4Sub.PRECLAND)


def px4_mode_name(custom_mode: int) -> str:
    """``OFFBOARD``, ``AUTO.LOITER``, ...: as QGroundControl names them (the number if
    unknown)."""
    main, sub = split_px4_mode(custom_mode)
    try:
        main_name = Px4Main(main).name
    except ValueError:
        return str(custom_mode)
    if main != Px4Main.AUTO:
        return main_name
    try:
        return f"AUTO.{Px4Sub(sub).name}"
    except ValueError:
        return f"AUTO.{sub}"
