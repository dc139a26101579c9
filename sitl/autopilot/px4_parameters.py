"""PX4's parameters: the names, types, units and defaults a PX4 ground station reads and sets.

PX4 keeps every parameter as INT32 or FLOAT (src/lib/parameters; the names, defaults and ranges
below from src/modules/commander/commander_params.c, navigator/mission_params.c,
navigator/rtl_params.c, mc_pos_control/multicopter_position_control_limits_params.c and
multicopter_takeoff_land_params.c, mavlink/mavlink_params.c; PX4-Autopilot main 2026-03).
A PX4 vehicle's parameters are

- PX4's own settings that ours lack (:data:`PX4_PARAMETERS`): the link-loss and offboard-loss
  actions and timeouts, the auto-disarm times, the default take-off altitude and climb rate;
- PX4's names for settings we keep under ArduCopter's (:data:`PX4_ALIASES`: MPC_XY_VEL_MAX is
  WPNAV_SPEED in m/s, ...), with PX4's defaults (:data:`PX4_DEFAULTS`);
- our own names (the thesis' gains, the simulation's settings), as every profile has them.

ArduCopter's names (FS_GCS_ENABLE, WPNAV_SPEED, ...) are unknown to it, as to a real PX4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.autopilot.parameters import INT32, PARAMETERS, REAL32, ParamError, ParamSpec, ParamStore

__all__ = ["PX4_ALIASES", "PX4_DEFAULTS", "PX4_PARAMETERS", "Alias", "Px4Params"]

PX4_PARAMETERS: dict[str, ParamSpec] = {
    "NAV_DLL_ACT": ParamSpec(
        0, 0, 6, INT32,
        "GCS connection loss action after COM_DL_LOSS_T: 0 disabled, 1 Hold, 2 Return, 3 Land, "
        "5 Terminate, 6 Disarm",
    ),
    "NAV_RCL_ACT": ParamSpec(
        2, 1, 6, INT32,
        "manual control loss action: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm; taken "
        "here for COM_OBL_RC_ACT's stick fallbacks (no sticks here)",
    ),
    "COM_DL_LOSS_T": ParamSpec(10, 5, 300, INT32, "GCS connection loss time threshold, s"),
    "COM_OBL_RC_ACT": ParamSpec(
        0, 0, 7, INT32,
        "offboard loss action after COM_OF_LOSS_T: 0 Position, 1 Altitude, 2 Stabilized (all "
        "three: NAV_RCL_ACT's without sticks), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm",
    ),
    "COM_OF_LOSS_T": ParamSpec(1.0, 0.0, 60.0, REAL32, "offboard setpoint loss timeout, s"),
    "COM_FAIL_ACT_T": ParamSpec(
        5.0, 0.0, 25.0, REAL32, "Hold this long before a Return or Land failsafe, s"
    ),
    "COM_DISARM_LAND": ParamSpec(
        2.0, -1.0, 600.0, REAL32, "auto disarm this long after landing, s (<= 0: never)"
    ),
    "COM_DISARM_PRFLT": ParamSpec(
        10.0, -1.0, 600.0, REAL32,
        "auto disarm when not taken off this long after arming (plus COM_SPOOLUP_TIME's 1 s), "
        "s (< 0: never)",
    ),
    "MPC_TKO_SPEED": ParamSpec(
        1.5, 1.0, 5.0, REAL32, "climb rate of a take-off in its first 10 m (MPC_LAND_ALT1), m/s"
    ),
    "MIS_TAKEOFF_ALT": ParamSpec(
        2.5, 0.0, 1000.0, REAL32, "take-off altitude above where it stands when none is given, m"
    ),
}  # fmt: skip


@dataclass(frozen=True, slots=True)
class Alias:
    """A PX4 name for one of our settings: ``internal`` = PX4 value * ``scale``, on the wire
    as ``wire_type`` (INT32 or REAL32)."""

    internal: str
    scale: float
    wire_type: int


PX4_ALIASES: dict[str, Alias] = {
    "MAV_SYS_ID": Alias("SYSID_THISMAV", 1.0, INT32),
    "MPC_XY_VEL_MAX": Alias("WPNAV_SPEED", 100.0, REAL32),  # m/s, the horizontal speed limit
    "MPC_Z_VEL_MAX_UP": Alias("WPNAV_SPEED_UP", 100.0, REAL32),  # m/s
    "MPC_Z_VEL_MAX_DN": Alias("WPNAV_SPEED_DN", 100.0, REAL32),  # m/s
    "MPC_LAND_SPEED": Alias("LAND_SPEED", 100.0, REAL32),  # m/s, the final descent
    "MPC_TILTMAX_AIR": Alias("ANGLE_MAX", 100.0, REAL32),  # degrees
    "RTL_RETURN_ALT": Alias("RTL_ALT", 100.0, REAL32),  # m above home
}

PX4_DEFAULTS: dict[str, float] = {
    "WPNAV_SPEED": 1200.0,  # MPC_XY_VEL_MAX 12 m/s
    "WPNAV_SPEED_UP": 300.0,  # MPC_Z_VEL_MAX_UP 3 m/s
    "WPNAV_SPEED_DN": 150.0,  # MPC_Z_VEL_MAX_DN 1.5 m/s
    "LAND_SPEED": 70.0,  # MPC_LAND_SPEED 0.7 m/s
    "ANGLE_MAX": 4500.0,  # MPC_TILTMAX_AIR 45 degrees
    "RTL_ALT": 6000.0,  # RTL_RETURN_ALT 60 m
    "FENCE_ENABLE": 0.0,  # no geofence by default (GF_MAX_HOR_DIST, GF_MAX_VER_DIST 0)
}
"""Our settings' values for PX4's defaults (given to :class:`ParamStore` as overrides)."""

_OWN_PREFIXES = ("PSC_", "SYN_", "SIM_")  # names of our own (parameters.py): every profile's


class Px4Params:
    """``store`` as a PX4 ground station sees it: PX4's names in alphabetical order (PX4's
    parameter index), values in PX4's units, INT32 or REAL32 (our own integer settings
    too)."""

    def __init__(self, store: ParamStore) -> None:
        self.store = store
        own = [name for name in PARAMETERS if name.startswith(_OWN_PREFIXES)]
        self._names = sorted([*PX4_PARAMETERS, *PX4_ALIASES, *own])
        self._index = {name: i for i, name in enumerate(self._names)}

    def names(self) -> list[str]:
        """Every name, in index order."""
        return self._names

    def index(self, name: str) -> int:
        """PARAM_VALUE.param_index of ``name``."""
        return self._index[name]

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def wire_type(self, name: str) -> int:
        """MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32."""
        alias = PX4_ALIASES.get(name)
        if alias is not None:
            return alias.wire_type
        return INT32 if self.store.specs[name].integer else REAL32

    def __getitem__(self, name: str) -> float:
        alias = PX4_ALIASES.get(name)
        if alias is None:
            return self.store[name]
        return self.store[alias.internal] / alias.scale

    def set(self, name: str, value: float) -> float:
        """Check, store and persist one value (ParamError with the reason in PX4's units);
        returns the value stored, in PX4's units."""
        alias = PX4_ALIASES.get(name)
        if alias is None:
            return self.store.set(name, value)
        spec = self.store.specs[alias.internal]
        low, high = spec.low / alias.scale, spec.high / alias.scale
        if not math.isfinite(value):
            raise ParamError(f"{name}: value {value!r} is not finite")
        if not low <= value <= high:
            raise ParamError(f"{name}: {value:g} is outside [{low:g}, {high:g}]")
        return self.store.set(alias.internal, value * alias.scale) / alias.scale
