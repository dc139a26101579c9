"""Failsafe actions and the GCS failsafe's choice of one, as ArduCopter makes them.

Read from ArduPilot master (2025-07): ArduCopter/events.cpp (``failsafe_gcs_check``,
``failsafe_gcs_on_event``, ``do_failsafe_action``, the ``set_mode_*_or_*`` fallbacks),
ArduCopter/Copter.h (``FailsafeAction``, ``FailsafeOption``), ArduCopter/defines.h
(``FS_GCS_*``), ArduCopter/Parameters.cpp (FS_GCS_ENABLE, FS_OPTIONS).

No vehicle here: :func:`gcs_failsafe_response` says what to do, :func:`mode_plan` which modes
to try in which order; :class:`~sitl.autopilot.autopilot.Autopilot` does it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from protocol.modes import CopterMode

__all__ = [
    "GCS_ACTIONS",
    "FailsafeAction",
    "FsOption",
    "GcsFailsafeResponse",
    "ModeAttempt",
    "gcs_failsafe_response",
    "mode_plan",
]


class FailsafeAction(enum.Enum):
    """ArduCopter's ``Copter::FailsafeAction`` (TERMINATE left out: no failsafe here asks
    for it)."""

    NONE = 0
    LAND = 1
    RTL = 2
    SMARTRTL = 3
    SMARTRTL_LAND = 4
    AUTO_DO_LAND_START = 6
    BRAKE_LAND = 7


class FsOption(enum.IntFlag):
    """FS_OPTIONS bits (ArduCopter's ``Copter::FailsafeOption``). The GCS failsafe reads
    GCS_CONTINUE_IF_AUTO, CONTINUE_IF_LANDING and GCS_CONTINUE_IF_PILOT_CONTROL; the RC bits
    have no RC to act on here, and there is no gripper to release."""

    RC_CONTINUE_IF_AUTO = 1
    GCS_CONTINUE_IF_AUTO = 2
    RC_CONTINUE_IF_GUIDED = 4
    CONTINUE_IF_LANDING = 8
    GCS_CONTINUE_IF_PILOT_CONTROL = 16
    RELEASE_GRIPPER = 32


GCS_ACTIONS: dict[int, FailsafeAction] = {
    0: FailsafeAction.NONE,
    1: FailsafeAction.RTL,
    2: FailsafeAction.RTL,  # FS_GCS_ENABLED_CONTINUE_MISSION, "removed in 4.0+": RTL, as master
    3: FailsafeAction.SMARTRTL,
    4: FailsafeAction.SMARTRTL_LAND,
    5: FailsafeAction.LAND,
    6: FailsafeAction.AUTO_DO_LAND_START,
    7: FailsafeAction.BRAKE_LAND,
}
"""FS_GCS_ENABLE value -> action (``failsafe_gcs_on_event``'s switch; anything else: RTL)."""


@dataclass(frozen=True, slots=True)
class GcsFailsafeResponse:
    """What the GCS failsafe does: ``disarm`` at once, or take ``action``; ``note`` is the
    STATUSTEXT's tail when ArduCopter's ``announce_failsafe`` has one ("Continuing ...")."""

    action: FailsafeAction
    note: str | None = None
    disarm: bool = False


def gcs_failsafe_response(
    fs_gcs_enable: int,
    fs_options: int,
    *,
    armed: bool,
    should_disarm: bool,
    landing: bool,
    battery_failsafe: bool,
    in_auto: bool,
    autopilot_mode: bool,
) -> GcsFailsafeResponse:
    """``failsafe_gcs_on_event``'s choice, in its order.

    Parameters
    ----------
    fs_gcs_enable, fs_options : the parameters.
    armed : the motors are armed (disarmed: the failsafe is only announced).
    should_disarm : ArduCopter's ``should_disarm_on_failsafe``: armed and on the ground (in
        AUTO: and the mission not started).
    landing : the mode is in its final descent (``is_landing``).
    battery_failsafe : the battery failsafe has run (here always a LAND-priority one).
    in_auto : the mode is AUTO.
    autopilot_mode : the mode flies itself (``is_autopilot``: GUIDED, AUTO, RTL, LAND).
    """
    action = GCS_ACTIONS.get(fs_gcs_enable, FailsafeAction.RTL)
    options = FsOption(fs_options)
    if not armed:
        return GcsFailsafeResponse(FailsafeAction.NONE)
    if should_disarm:
        return GcsFailsafeResponse(FailsafeAction.NONE, "disarming", disarm=True)
    if landing and battery_failsafe:
        return GcsFailsafeResponse(FailsafeAction.LAND, "continuing landing (battery)")
    if landing and FsOption.CONTINUE_IF_LANDING in options:
        return GcsFailsafeResponse(FailsafeAction.LAND, "continuing landing")
    if in_auto and FsOption.GCS_CONTINUE_IF_AUTO in options:
        return GcsFailsafeResponse(FailsafeAction.NONE, "continuing AUTO")
    if FsOption.GCS_CONTINUE_IF_PILOT_CONTROL in options and not autopilot_mode:
        return GcsFailsafeResponse(FailsafeAction.NONE, "continuing pilot control")
    return GcsFailsafeResponse(action)


@dataclass(frozen=True, slots=True)
class ModeAttempt:
    """One step of a failsafe's fallback chain: announce ``texts``, then try ``mode``."""

    mode: CopterMode
    texts: tuple[str, ...] = ()


_PLANS: dict[FailsafeAction, tuple[ModeAttempt, ...]] = {
    FailsafeAction.NONE: (),
    FailsafeAction.LAND: (ModeAttempt(CopterMode.LAND),),
    # set_mode_RTL_or_land_with_pause
    FailsafeAction.RTL: (ModeAttempt(CopterMode.RTL), ModeAttempt(CopterMode.LAND)),
    # set_mode_SmartRTL_or_RTL: no SmartRTL mode here, so ArduCopter's text for a build
    # without one, then RTL or LAND
    FailsafeAction.SMARTRTL: (
        ModeAttempt(CopterMode.RTL, ("SmartRTL Unavailable, Trying RTL Mode",)),
        ModeAttempt(CopterMode.LAND),
    ),
    # set_mode_SmartRTL_or_land_with_pause
    FailsafeAction.SMARTRTL_LAND: (
        ModeAttempt(CopterMode.LAND, ("SmartRTL Unavailable, Using Land Mode",)),
    ),
    # set_mode_auto_do_land_start_or_RTL: AUTO_RTL needs a return path or a DO_LAND_START
    # landing sequence, which this vehicle's AUTO does not fly, so always RTL or LAND
    FailsafeAction.AUTO_DO_LAND_START: (
        ModeAttempt(
            CopterMode.RTL,
            ("Mode change to AUTO RTL failed: DO_LAND_START is not flown here", "Trying RTL Mode"),
        ),
        ModeAttempt(CopterMode.LAND),
    ),
    # set_mode_brake_or_land_with_pause
    FailsafeAction.BRAKE_LAND: (
        ModeAttempt(CopterMode.BRAKE),
        ModeAttempt(CopterMode.LAND, ("Trying Land Mode",)),
    ),
}


def mode_plan(action: FailsafeAction) -> tuple[ModeAttempt, ...]:
    """The modes to try for ``action``, first to last (the first that can be entered is
    taken; the last, LAND, always can). ArduCopter's LAND "with pause" (4 s of hover before
    the descent) is flown here as a plain LAND."""
    return _PLANS[action]
