"""The vehicle's parameters: definitions, checks and a file that survives restarts.

Names follow ArduCopter where ArduCopter has the setting (units as ArduCopter keeps them:
centidegrees, cm, cm/s), and so does each one's MAVLink wire type: the type its ``AP_Int8`` /
``AP_Int16`` / ``AP_Int32`` / ``AP_Float`` declaration gives it (ArduCopter/Parameters.h,
libraries/AP_Vehicle/AP_MultiCopter.h, AC_WPNav.h, AC_Fence.h, AP_BattMonitor_Params.h; see
:data:`PARAMETERS`). The thesis' gains (Tables 4.2-4.3) and the simulation's settings have names
of our own and are REAL32.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from protocol.mavlink import mavlink as mav
from sitl.control import ControllerGains

__all__ = ["PARAMETERS", "ParamError", "ParamSpec", "ParamStore"]

INT8, INT16, INT32 = mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_INT32
REAL32 = mav.MAV_PARAM_TYPE_REAL32


class ParamError(ValueError):
    """A parameter name or value was refused; the message says why."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: default, allowed range, MAVLink wire type (MAV_PARAM_TYPE_*), meaning,
    and for some a step its values must be whole multiples of."""

    default: float
    low: float
    high: float
    wire_type: int = REAL32
    doc: str = ""
    multiple_of: float = 0.0  # > 0: the value must be a whole multiple of this
    stock_default: float | None = None  # ArduCopter's default where ours differs from it

    @property
    def integer(self) -> bool:
        """True for the INT8/INT16/INT32 types."""
        return self.wire_type != REAL32


_G = ControllerGains()

# The wire types of the ArduCopter names, with where ArduPilot declares them:
#   SYSID_THISMAV, SYSID_MYGCS   AP_Int16  ArduCopter/Parameters.h (sysid_this_mav, sysid_my_gcs)
#   ANGLE_MAX                    AP_Int16  libraries/AP_Vehicle/AP_MultiCopter.h (angle_max)
#   WPNAV_SPEED, _UP, _DN        AP_Float  libraries/AC_WPNav/AC_WPNav.h (_wp_speed_*_cms)
#   WPNAV_RADIUS                 AP_Float  libraries/AC_WPNav/AC_WPNav.h (_wp_radius_cm)
#   LAND_SPEED                   AP_Int16  ArduCopter/Parameters.h (land_speed)
#   RTL_ALT                      AP_Int32  ArduCopter/Parameters.h (rtl_altitude)
#   FS_GCS_ENABLE                AP_Int8   ArduCopter/Parameters.h (failsafe_gcs)
#   FS_OPTIONS                   AP_Int32  ArduCopter/Parameters.h, ParametersG2 (fs_options)
#   FS_GCS_TIMEOUT               AP_Float  ArduCopter/Parameters.h, ParametersG2 (fs_gcs_timeout)
#   FENCE_ENABLE, FENCE_ACTION   AP_Int8   libraries/AC_Fence/AC_Fence.h (_enabled, _action)
#   FENCE_RADIUS, FENCE_ALT_MAX  AP_Float  libraries/AC_Fence/AC_Fence.h (_circle_radius, _alt_max)
#   SIM_RATE_HZ                  AP_Int16  libraries/SITL/SITL.h (loop_rate_hz)
#   BATT_CAPACITY                AP_Int32  libraries/AP_BattMonitor/AP_BattMonitor_Params.h
#   BATT_CRT_MAH                 AP_Float  (same file: _pack_capacity, _critical_capacity)
PARAMETERS: dict[str, ParamSpec] = {
    "SYSID_THISMAV": ParamSpec(1, 1, 255, INT16, "this vehicle's system id (set by --sysid)"),
    "SYSID_MYGCS": ParamSpec(255, 1, 255, INT16, "system id of the GCS whose heartbeats count"),
    "PSC_KP": ParamSpec(_G.kp, 0.01, 20.0, doc="PD position gain Kp (Table 4.2), 1/s^2"),
    "PSC_KD": ParamSpec(_G.kd, 0.01, 20.0, doc="PD position gain Kd (Table 4.2), 1/s"),
    "PSC_KI": ParamSpec(_G.ki, 0.0, 10.0, doc="optional position integral gain, 1/s^3"),
    "SYN_LAM_Z": ParamSpec(_G.lambda_z, 0.01, 1000.0, doc="lambda_1 of (2.46), Table 4.3"),
    "SYN_LAM_PHI": ParamSpec(_G.lambda_phi, 0.01, 1000.0, doc="lambda_2 (roll)"),
    "SYN_LAM_THE": ParamSpec(_G.lambda_theta, 0.01, 1000.0, doc="lambda_3 (pitch)"),
    "SYN_LAM_PSI": ParamSpec(_G.lambda_psi, 0.01, 1000.0, doc="lambda_4 (yaw)"),
    "SYN_K_Z": ParamSpec(_G.k_z, 0.01, 1000.0, doc="k_1 of (2.45)"),
    "SYN_K_PHI": ParamSpec(_G.k_phi, 0.01, 1000.0, doc="k_2 (roll)"),
    "SYN_K_THE": ParamSpec(_G.k_theta, 0.01, 1000.0, doc="k_3 (pitch)"),
    "SYN_K_PSI": ParamSpec(_G.k_psi, 0.01, 1000.0, doc="k_4 (yaw)"),
    "SYN_ETA_Z": ParamSpec(_G.eta_z, 0.0001, 1000.0, doc="eta_1 of (2.39)"),
    "SYN_ETA_PHI": ParamSpec(_G.eta_phi, 0.0001, 1000.0, doc="eta_2 (roll)"),
    "SYN_ETA_THE": ParamSpec(_G.eta_theta, 0.0001, 1000.0, doc="eta_3 (pitch)"),
    "SYN_ETA_PSI": ParamSpec(_G.eta_psi, 0.0001, 1000.0, doc="eta_4 (yaw)"),
    "ANGLE_MAX": ParamSpec(3000, 1000, 7000, INT16, "largest tilt, centidegrees"),
    "WPNAV_SPEED": ParamSpec(500, 50, 2000, REAL32, "horizontal approach speed, cm/s"),
    "WPNAV_SPEED_UP": ParamSpec(500, 10, 1000, REAL32, "climb rate, cm/s"),
    "WPNAV_SPEED_DN": ParamSpec(300, 10, 500, REAL32, "descent rate, cm/s"),
    "WPNAV_RADIUS": ParamSpec(200, 5, 1000, REAL32, "AUTO: a waypoint is reached within, cm"),
    "LAND_SPEED": ParamSpec(50, 30, 200, INT16, "final descent rate in LAND, cm/s"),
    "RTL_ALT": ParamSpec(1500, 200, 30000, INT32, "RTL return altitude, cm"),
    "FS_GCS_ENABLE": ParamSpec(
        5,
        0,
        7,
        INT8,
        "GCS failsafe action, ArduCopter's values: 0 off, 1 RTL, 2 RTL (ArduCopter 4.0+: "
        "'removed, see FS_OPTIONS' warned at arming), 3 SmartRTL or RTL (no SmartRTL here: "
        "RTL), 4 SmartRTL or LAND (here: LAND), 5 LAND, 6 AUTO's DO_LAND_START or RTL (no "
        "landing sequence flown here: RTL), 7 BRAKE, or LAND when braking is impossible (no "
        "position estimate); RTL falls back to LAND the same way. Our default is 5 (LAND); "
        "ArduCopter's, and so --stock-arducopter's, is 0",
        stock_default=0,
    ),
    "FS_OPTIONS": ParamSpec(
        16,
        0,
        63,
        INT32,
        "failsafe options bitmask, ArduCopter's: 1 continue AUTO on RC failsafe, 2 continue "
        "AUTO on GCS failsafe, 4 continue GUIDED on RC failsafe, 8 continue landing on any "
        "failsafe, 16 (the default) GCS failsafe only in modes that fly themselves (GUIDED, "
        "AUTO, RTL, LAND; not LOITER or BRAKE), 32 release gripper. The GCS failsafe reads 2, "
        "8 and 16; there is no RC failsafe or gripper here",
    ),
    "FS_GCS_TIMEOUT": ParamSpec(5.0, 2.0, 120.0, REAL32, "GCS heartbeat timeout, s"),
    "FENCE_ENABLE": ParamSpec(1, 0, 1, INT8, "geofence on/off"),
    "FENCE_ACTION": ParamSpec(1, 1, 2, INT8, "fence breach: 1 RTL, 2 LAND"),
    "FENCE_RADIUS": ParamSpec(300.0, 30.0, 10000.0, REAL32, "circular fence radius about home, m"),
    "FENCE_ALT_MAX": ParamSpec(120.0, 10.0, 1000.0, REAL32, "fence ceiling above home, m"),
    "BATT_CAPACITY": ParamSpec(5000, 100, 100000, INT32, "battery capacity, mAh"),
    "BATT_CRT_MAH": ParamSpec(500, 0, 100000, REAL32, "remaining mAh that triggers LAND"),
    "SIM_RATE_HZ": ParamSpec(
        1000,
        _G.rate_hz,
        8 * _G.rate_hz,
        INT16,
        multiple_of=_G.rate_hz,
        doc="physics (RK4) steps per sim second, as ArduPilot SITL's SIM_RATE_HZ: a whole "
        "multiple of the controller's rate; read at boot, a change applies at the next start",
    ),
    "SIM_PLUME_HZ": ParamSpec(5.0, 0.1, 50.0, doc="gas sensor report rate, Hz"),
    "SIM_NOISE_REL": ParamSpec(0.0, 0.0, 1.0, doc="gas sensor relative noise, one sigma"),
    "SIM_NOISE_ABS": ParamSpec(0.0, 0.0, 1.0, doc="gas sensor absolute noise, one sigma"),
    "SIM_GUST_SIGMA": ParamSpec(0.0, 0.0, 20.0, doc="random horizontal gust force, N"),
    "SIM_GUST_TAU": ParamSpec(2.0, 0.05, 60.0, doc="gust correlation time, s"),
    "SIM_GAS_FAULT": ParamSpec(
        0, 0, 4, INT8, "gas sensor failure: 0 none, 1 silent, 2 NaN, 3 negative, 4 stuck"
    ),
    "SIM_GAS_FAULT_T": ParamSpec(0.0, 0.0, 1e6, doc="sim time the gas sensor fails at, s"),
}

_NOT_PERSISTED = {"SYSID_THISMAV"}


class ParamStore:
    """Parameter values, checked on every set and written to ``path`` at once.

    The parameters are :data:`PARAMETERS` and ``extra`` (another autopilot's settings that
    ours lack: sitl.autopilot.px4_parameters). Values come from the defaults (ArduCopter's
    where ours differ, ``stock_default``, when ``stock``: the vehicle imitates stock
    ArduCopter), then ``overrides`` (what the command
    line and the scenario say), then the file. The file is JSON ``{"NAME": value}`` holding
    only what was set by PARAM_SET, so a user's change survives a restart while a value that
    merely came from an earlier run's scenario does not pin later runs. Values in it that are
    unknown or out of range are reported and ignored at load, so a hand-edited file never
    stops a vehicle from booting.
    """

    def __init__(
        self,
        path: Path | None,
        overrides: dict[str, float] | None = None,
        stock: bool = False,
        extra: dict[str, ParamSpec] | None = None,
    ) -> None:
        self.path = path
        self.specs = PARAMETERS | (extra or {})
        self.values = {name: float(_default(spec, stock)) for name, spec in self.specs.items()}
        self.load_problems: list[str] = []
        self._user_set: dict[str, float] = {}
        for name, value in (overrides or {}).items():
            self.values[name] = float(value)
        if path is not None and path.exists():
            self._load(path)

    def _load(self, path: Path) -> None:
        try:
            stored = json.loads(path.read_text("utf-8"))
            if not isinstance(stored, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as exc:
            self.load_problems.append(f"{path}: unreadable parameter file ({exc}); defaults used")
            return
        for name, value in stored.items():
            if name in _NOT_PERSISTED:
                self.load_problems.append(f"{path}: {name} is not stored in a file; ignored")
                continue
            try:
                self.values[name] = self._user_set[name] = self.check(name, value)
            except ParamError as exc:
                self.load_problems.append(f"{path}: {exc}; ignored")

    def check(self, name: str, value: object) -> float:
        """The value as it would be stored, or :class:`ParamError` with the reason.

        An integer parameter takes a fractional value as ArduPilot's ``AP_Param::set_float``
        does (0.01 towards the sign added, then truncated: 0.5 -> 0, 2.999 -> 3); the range is
        checked on the result."""
        spec = self.specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamError(f"{name}: value {value!r} is not a number")
        number = float(value)
        if not math.isfinite(number):
            raise ParamError(f"{name}: value {value!r} is not finite")
        if spec.integer:
            number = float(_ardupilot_int_cast(number))
        if not spec.low <= number <= spec.high:
            raise ParamError(f"{name}: {number:g} is outside [{spec.low:g}, {spec.high:g}]")
        if spec.multiple_of > 0.0 and number % spec.multiple_of != 0.0:
            raise ParamError(f"{name}: {number:g} is not a whole multiple of {spec.multiple_of:g}")
        return number

    def set(self, name: str, value: object) -> float:
        """Check, store and persist one value; returns the stored value."""
        number = self.check(name, value)
        self.values[name] = number
        if name not in _NOT_PERSISTED:
            self._user_set[name] = number
            self._save()
        return number

    def wire_type(self, name: str) -> int:
        """The MAV_PARAM_TYPE_* that PARAM_VALUE carries for ``name``."""
        return self.specs[name].wire_type

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def names(self) -> list[str]:
        """Parameter names in a stable order (the order of PARAM_VALUE.param_index)."""
        return list(self.specs)

    def _save(self) -> None:
        if self.path is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(self._user_set, indent=1, sort_keys=True), "utf-8")
        os.replace(tmp, self.path)

    def controller_gains(self) -> ControllerGains:
        """The flight controller's settings from the current values."""
        v = self.values
        return ControllerGains(
            kp=v["PSC_KP"], kd=v["PSC_KD"], ki=v["PSC_KI"],
            lambda_z=v["SYN_LAM_Z"], lambda_phi=v["SYN_LAM_PHI"],
            lambda_theta=v["SYN_LAM_THE"], lambda_psi=v["SYN_LAM_PSI"],
            k_z=v["SYN_K_Z"], k_phi=v["SYN_K_PHI"], k_theta=v["SYN_K_THE"], k_psi=v["SYN_K_PSI"],
            eta_z=v["SYN_ETA_Z"], eta_phi=v["SYN_ETA_PHI"], eta_theta=v["SYN_ETA_THE"],
            eta_psi=v["SYN_ETA_PSI"],
            tilt_max_rad=math.radians(v["ANGLE_MAX"] / 100.0),
            speed_xy_max=v["WPNAV_SPEED"] / 100.0,
            speed_up_max=v["WPNAV_SPEED_UP"] / 100.0,
            speed_down_max=v["WPNAV_SPEED_DN"] / 100.0,
        )  # fmt: skip


def _default(spec: ParamSpec, stock: bool) -> float:
    """The parameter's default: ArduCopter's if ``stock`` and it differs from ours."""
    return spec.stock_default if stock and spec.stock_default is not None else spec.default


def _ardupilot_int_cast(number: float) -> int:
    """Float to integer as AP_Param::set_float stores it (0.01 towards the sign, truncate)."""
    return int(number + (0.01 if number >= 0.0 else -0.01))
