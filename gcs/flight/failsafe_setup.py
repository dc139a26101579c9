"""A formation-safe GCS failsafe on every vehicle, set at configure and read back.

A vehicle that stops hearing the GCS for FS_GCS_TIMEOUT runs the action FS_GCS_ENABLE names
(ArduCopter/Parameters.cpp; events.cpp ``failsafe_gcs_on_event``). Stock ArduCopter ships it
off (0); LAND (5) comes straight down through whoever is below; 7 ("Brake or Land") stops
the vehicle where it is and holds, so a stalled ground station leaves the formation standing
still. The GCS sets the scenario's ``[mission] gcs_failsafe`` (default "brake", 7) with
``gcs_failsafe_timeout_s`` and reads both back: what the vehicle holds afterwards is what
summary.json reports. With any action it also sets FS_OPTIONS bit 3 ("continue if landing",
8): a vehicle already landing on its own spot (the final action) lands rather than stopping
in the air. A vehicle that refuses or lacks the parameters is flown all the same, with a
warning.

PX4 names it otherwise (src/modules/commander/commander_params.c, navigator_params.c):
NAV_DLL_ACT (0 off, 1 Hold, 2 Return, 3 Land) after COM_DL_LOSS_T seconds (an INT32)
without the GCS's heartbeat; and a vehicle in OFFBOARD that stops hearing setpoints leaves
after COM_OF_LOSS_T for COM_OBL_RC_ACT (3 Return, 4 Land, 5 Hold, ...). "brake" is Hold
for both (it stops where it is and waits: AUTO.LOITER), "land" Land, "rtl" Return.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from gcs.link.vehicle_link import CommandFailed, VehicleLink
from protocol.mavlink import mavlink as mav
from protocol.scenario import GCS_FAILSAFE_ACTIONS, MissionSection

__all__ = ["set_gcs_failsafe", "set_px4_link_loss"]

ACTION_NAMES = {value: name for name, value in GCS_FAILSAFE_ACTIONS.items() if value is not None}
CONTINUE_LANDING = 8  # FS_OPTIONS bit 3 (ArduCopter/Parameters.cpp, FS_OPTIONS)
# the scenario's action -> PX4's (NAV_DLL_ACT, COM_OBL_RC_ACT; None: left as it is)
PX4_ACTIONS = {"brake": (1, 5), "land": (3, 4), "rtl": (2, 3), "off": (0, None)}
PX4_ACTION_NAMES = {1: "hold", 2: "rtl", 3: "land", 0: "off"}


async def set_gcs_failsafe(
    v: VehicleLink, mission: MissionSection, warn: Callable[[str], None]
) -> dict[str, Any]:
    """Set ``v``'s FS_GCS_ENABLE and FS_GCS_TIMEOUT as ``mission`` asks and read them back.

    Returns summary.json's ``gcs_failsafe`` entry: ``{"FS_GCS_ENABLE": value read back,
    "FS_GCS_TIMEOUT": value read back, "action": "brake" | "land" | "rtl" | "off" | the
    number, "timeout_s": ...}``, with ``"warning"`` saying what failed; ``warn`` hears it.
    A PX4 vehicle's entry names PX4's parameters (:func:`set_px4_link_loss`)."""
    if v.dialect.name == "PX4":
        return await set_px4_link_loss(v, mission, warn)
    wanted = GCS_FAILSAFE_ACTIONS[mission.gcs_failsafe]
    report: dict[str, Any] = {"asked": mission.gcs_failsafe}
    try:
        if wanted is not None:
            await v.set_param("FS_GCS_TIMEOUT", mission.gcs_failsafe_timeout_s,
                              mav.MAV_PARAM_TYPE_REAL32, timeout_wall_s=1.0)  # fmt: skip
            await v.set_param("FS_GCS_ENABLE", wanted, mav.MAV_PARAM_TYPE_INT8,
                              timeout_wall_s=1.0)  # fmt: skip
        enable = await v.read_param("FS_GCS_ENABLE", timeout_wall_s=1.0)
        timeout_s = await v.read_param("FS_GCS_TIMEOUT", timeout_wall_s=1.0)
    except CommandFailed as exc:
        report["warning"] = f"{exc}: its GCS failsafe is not known; flown without it"
        warn(report["warning"])  # (the reason names the vehicle)
        return report
    if wanted is not None:
        report["FS_OPTIONS"] = await _continue_landing(v, warn)
    report.update({"FS_GCS_ENABLE": int(enable), "FS_GCS_TIMEOUT": timeout_s,
                   "action": ACTION_NAMES.get(int(enable), int(enable)),
                   "timeout_s": timeout_s})  # fmt: skip
    if wanted is not None and (
        int(enable) != wanted or not math.isclose(timeout_s, mission.gcs_failsafe_timeout_s)
    ):
        report["warning"] = (f"asked FS_GCS_ENABLE {wanted}, FS_GCS_TIMEOUT "
                             f"{mission.gcs_failsafe_timeout_s:g}; it holds {int(enable)}, "
                             f"{timeout_s:g}")  # fmt: skip
        warn(f"vehicle {v.sysid}: GCS failsafe not as asked: {report['warning']}")
    return report


async def set_px4_link_loss(
    v: VehicleLink, mission: MissionSection, warn: Callable[[str], None]
) -> dict[str, Any]:
    """PX4's NAV_DLL_ACT, COM_DL_LOSS_T (whole seconds, at least PX4's 5) and COM_OBL_RC_ACT
    as ``mission`` asks, read back; summary.json's ``gcs_failsafe`` entry with ``action``
    "hold" | "land" | "rtl" | "off" (or the number)."""
    report: dict[str, Any] = {"asked": mission.gcs_failsafe}
    wanted = PX4_ACTIONS.get(mission.gcs_failsafe)
    timeout = max(5, math.ceil(mission.gcs_failsafe_timeout_s))
    int32 = mav.MAV_PARAM_TYPE_INT32
    try:
        if wanted is not None:
            link_loss, offboard_loss = wanted
            await v.set_param("COM_DL_LOSS_T", timeout, int32, timeout_wall_s=1.0)
            await v.set_param("NAV_DLL_ACT", link_loss, int32, timeout_wall_s=1.0)
            if offboard_loss is not None:
                await v.set_param("COM_OBL_RC_ACT", offboard_loss, int32, timeout_wall_s=1.0)
        action = int(await v.read_param("NAV_DLL_ACT", timeout_wall_s=1.0))
        timeout_s = await v.read_param("COM_DL_LOSS_T", timeout_wall_s=1.0)
        offboard = int(await v.read_param("COM_OBL_RC_ACT", timeout_wall_s=1.0))
    except CommandFailed as exc:
        report["warning"] = f"{exc}: its link-loss action is not known; flown without it"
        warn(report["warning"])
        return report
    report.update({"NAV_DLL_ACT": action, "COM_DL_LOSS_T": timeout_s,
                   "COM_OBL_RC_ACT": offboard, "action": PX4_ACTION_NAMES.get(action, action),
                   "timeout_s": timeout_s})  # fmt: skip
    off_as_asked = wanted is None or wanted[1] is None or offboard == wanted[1]
    if wanted is not None and (
        action != wanted[0] or int(timeout_s) != timeout or not off_as_asked
    ):
        report["warning"] = (f"asked NAV_DLL_ACT {wanted[0]}, COM_DL_LOSS_T {timeout}, "
                             f"COM_OBL_RC_ACT {wanted[1]}; it holds {action}, {timeout_s:g}, "
                             f"{offboard}")  # fmt: skip
        warn(f"vehicle {v.sysid}: link-loss action not as asked: {report['warning']}")
    return report


async def _continue_landing(v: VehicleLink, warn: Callable[[str], None]) -> int | None:
    """Set FS_OPTIONS bit 3 on ``v`` (its other bits kept) and return the value read back;
    None, with a warning, when it has no FS_OPTIONS."""
    try:
        options = int(await v.read_param("FS_OPTIONS", timeout_wall_s=1.0))
        if not options & CONTINUE_LANDING:
            await v.set_param("FS_OPTIONS", options | CONTINUE_LANDING,
                              mav.MAV_PARAM_TYPE_INT32, timeout_wall_s=1.0)  # fmt: skip
            options = int(await v.read_param("FS_OPTIONS", timeout_wall_s=1.0))
    except CommandFailed as exc:
        warn(f"{exc}: a GCS failsafe in its final landing may stop it")
        return None
    return options
