"""The vehicle's telemetry: which messages, how often (sim time), and how each is built."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav
from protocol.modes import CopterMode

__all__ = ["DEFAULT_RATES_HZ", "STREAM_GROUPS", "Telemetry", "landed_state"]

DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "VFR_HUD": 2.0,
    "SERVO_OUTPUT_RAW": 2.0,
    "SYSTEM_TIME": 1.0,
    "POSITION_TARGET_LOCAL_NED": 2.0,
    "NAMED_VALUE_FLOAT": 5.0,
    "GPS_GLOBAL_ORIGIN": 0.0,
    "HOME_POSITION": 0.2,
    "MISSION_CURRENT": 1.0,
}

# REQUEST_DATA_STREAM groups as ArduPilot maps them to messages.
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (
        "SYS_STATUS",
        "POSITION_TARGET_LOCAL_NED",
        "MISSION_CURRENT",
    ),
    mav.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mav.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),
    mav.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mav.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mav.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "SYSTEM_TIME", "EXTENDED_SYS_STATE"),
}
STREAM_GROUPS[mav.MAV_DATA_STREAM_ALL] = tuple(
    name for names in STREAM_GROUPS.values() for name in names
)

MSG_IDS = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
NAMES_BY_ID = {v: k for k, v in MSG_IDS.items()}
_GUIDED_FLAG = mav.MAV_MODE_FLAG_GUIDED_ENABLED


class _Stream:
    """One message's schedule in sim time: ``interval_s`` (0: off) and when it is next due.
    Setting either from outside makes its :class:`Telemetry` look at every stream again at
    the next :meth:`Telemetry.due` (which otherwise returns at once before ``next_due_s``)."""

    __slots__ = ("_interval_s", "_next_s", "_owner")

    def __init__(self, owner: Telemetry, interval_s: float) -> None:
        self._owner = owner
        self._interval_s = interval_s
        self._next_s = 0.0

    @property
    def interval_s(self) -> float:
        return self._interval_s

    @interval_s.setter
    def interval_s(self, value: float) -> None:
        self._interval_s = value
        self._owner.next_due_s = -math.inf

    @property
    def next_s(self) -> float:
        return self._next_s

    @next_s.setter
    def next_s(self, value: float) -> None:
        self._next_s = value
        self._owner.next_due_s = -math.inf


class Telemetry:
    """Message schedule in sim time and the builders (``vehicle`` is a :class:`Vehicle`).

    ``vehicle.profile`` decides which streams exist (no NAMED_VALUE_FLOAT without a gas sensor)
    and whether they run from boot (else only HEARTBEAT until asked, as ArduCopter's SRx_* = 0).
    HOME_POSITION, GPS_GLOBAL_ORIGIN and LOCAL_POSITION_NED are built only once the autopilot
    has home / its position estimate, as ArduPilot's senders return early before that; each
    time home is set, HOME_POSITION (and the first time GPS_GLOBAL_ORIGIN) goes out unasked.
    """

    rates_hz = DEFAULT_RATES_HZ  # each stream's rate from boot (when the profile streams)
    capabilities = (
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    )  # AUTOPILOT_VERSION.capabilities
    flight_sw_version = 0x04060000  # ArduCopter 4.6.0

    def __init__(self, vehicle: object) -> None:
        self.vehicle = vehicle
        profile = vehicle.profile
        names = [n for n in DEFAULT_RATES_HZ if profile.gas_sensor or n != "NAMED_VALUE_FLOAT"]
        self.default_hz = {
            n: self.rates_hz[n] if profile.streams_at_boot or n == "HEARTBEAT" else 0.0
            for n in names
        }
        self.next_due_s = -math.inf  # sim s: no stream is due before this
        self.streams = {
            n: _Stream(self, 1.0 / hz if hz else 0.0) for n, hz in self.default_hz.items()
        }
        self.builders: dict[str, Callable[[], object | None]] = {
            name: getattr(self, f"_build_{name.lower()}") for name in names
        }
        self.wall_epoch_us = int(time.time() * 1e6)
        self._home_announced = 0  # autopilot.home_updates already sent as HOME_POSITION

    def knows(self, msg_id: int) -> bool:
        """Whether this vehicle has the message at all (ArduPilot: has an ap_message for it)."""
        return NAMES_BY_ID.get(msg_id) in self.streams

    def set_interval(self, msg_id: int, interval_us: float) -> str | None:
        """SET_MESSAGE_INTERVAL semantics as ArduPilot's: -1 off, 0 default, else microseconds
        (below 1 ms counts as 1 ms, above 60 s as 60 s).

        Returns None on success or the reason it was refused (ArduPilot's text for a message
        it has no stream for)."""
        if not self.knows(msg_id):
            return f"No ap_message for mavlink id ({msg_id})"
        name = NAMES_BY_ID[msg_id]
        if not math.isfinite(interval_us):
            return f"Message interval refused: {interval_us} is not a number"
        if interval_us == -1:
            self.streams[name].interval_s = 0.0
        elif interval_us == 0:
            hz = self.default_hz[name]
            self.streams[name].interval_s = 1.0 / hz if hz else 0.0
        else:
            self.streams[name].interval_s = min(max(interval_us, 1000.0), 60e6) * 1e-6
        self.streams[name].next_s = self.vehicle.autopilot.time_s
        return None

    def set_group_rate(self, group: int, rate_hz: float, start: bool) -> None:
        """REQUEST_DATA_STREAM: a whole ArduPilot stream group at once."""
        for name in STREAM_GROUPS.get(group, ()):
            if name not in self.streams:
                continue
            self.streams[name].interval_s = 1.0 / rate_hz if start and rate_hz > 0 else 0.0
            self.streams[name].next_s = self.vehicle.autopilot.time_s

    def texts_out(self, chunks: list) -> list:
        """The STATUSTEXTs of one text to send now: all of them, at once."""
        return chunks

    def due(self, now_s: float) -> list[object]:
        """Messages due at sim time ``now_s`` (each stream keeps its own phase), and
        HOME_POSITION (GPS_GLOBAL_ORIGIN too the first time) whenever home has just been set."""
        out = []
        updates = self.vehicle.autopilot.home_updates
        if updates != self._home_announced:
            if self._home_announced == 0:
                out.append(self._build_gps_global_origin())
            out.append(self._build_home_position())
            self._home_announced = updates
        if now_s < self.next_due_s:
            return out
        self.next_due_s = math.inf
        next_due = math.inf
        for name, stream in self.streams.items():
            interval = stream._interval_s
            if not interval:
                continue
            next_s = stream._next_s
            if now_s >= next_s:
                next_s += interval
                if next_s <= now_s:  # fell behind (e.g. rate just raised)
                    next_s = now_s + interval
                stream._next_s = next_s
                msg = self.builders[name]()
                if msg is not None:
                    out.append(msg)
            next_due = min(next_due, next_s)
        # a builder that changed a schedule meanwhile left -inf here: keep it
        self.next_due_s = min(self.next_due_s, next_due)
        return out

    def build(self, msg_id: int) -> object | None:
        """One message now (REQUEST_MESSAGE), or None when there is nothing to send yet (e.g.
        HOME_POSITION before home is set) or no such message (see :meth:`knows`)."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        return self.builders[NAMES_BY_ID[msg_id]]() if self.knows(msg_id) else None

    # -- builders ---------------------------------------------------------------------------
    @property
    def _ms(self) -> int:
        return int(self.vehicle.autopilot.time_s * 1000.0) & 0xFFFFFFFF

    def _build_heartbeat(self):
        ap = self.vehicle.autopilot
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.mode.number == CopterMode.GUIDED:
            base |= _GUIDED_FLAG
        if ap.failsafe:
            status = mav.MAV_STATE_CRITICAL
        elif ap.armed:
            status = mav.MAV_STATE_ACTIVE
        else:
            status = mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(ap.mode.number),
            status, 3,
        )  # fmt: skip

    def _build_attitude(self):
        s = self.vehicle.autopilot.sim.plant.state
        return mav.MAVLink_attitude_message(self._ms, s[6], s[7], s[8], s[9], s[10], s[11])

    def _build_local_position_ned(self):
        if not self.vehicle.autopilot.position_ready:
            return None
        s = self.vehicle.autopilot.sim.plant.state
        return mav.MAVLink_local_position_ned_message(self._ms, *s[:6])

    def _build_global_position_int(self):
        ap = self.vehicle.autopilot
        s = ap.sim.plant.state
        lat, lon, alt = geodetic_from_ned(self.vehicle.origin, s[0], s[1], s[2])
        rel = ap.home_ned[2] - s[2]
        hdg = int(math.degrees(s[8]) % 360.0 * 100) % 36000
        return mav.MAVLink_global_position_int_message(
            self._ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(rel * 1000),
            int(s[3] * 100), int(s[4] * 100), int(s[5] * 100), hdg,
        )  # fmt: skip

    def _build_gps_global_origin(self):
        if not self.vehicle.autopilot.position_ready:
            return None
        lat, lon, alt = self.vehicle.origin
        return mav.MAVLink_gps_global_origin_message(
            int(lat * 1e7), int(lon * 1e7), int(alt * 1000), self.wall_epoch_us
        )

    def _build_home_position(self):
        ap = self.vehicle.autopilot
        if not ap.home_set:
            return None
        lat, lon, alt = geodetic_from_ned(self.vehicle.origin, *ap.home_ned)
        return mav.MAVLink_home_position_message(
            int(lat * 1e7), int(lon * 1e7), int(alt * 1000), *ap.home_ned,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.wall_epoch_us,
        )  # fmt: skip

    def _build_sys_status(self):
        ap = self.vehicle.autopilot
        present, enabled, health = sys_status_sensors(ap)
        link = self.vehicle.link_stats
        return mav.MAVLink_sys_status_message(
            present, enabled, health, 200, int(ap.battery_voltage * 1000),
            int(ap.battery_current_a * 100), int(ap.battery_remaining_pct),
            min(link["drop_rate_centipct"], 10000), min(link["errors"], 65535), 0, 0, 0, 0,
        )  # fmt: skip

    def _build_battery_status(self):
        ap = self.vehicle.autopilot
        cell = int(ap.battery_voltage * 1000 / 4)
        voltages = [cell] * 4 + [65535] * 6
        return mav.MAVLink_battery_status_message(
            0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
            int(ap.battery_current_a * 100), int(ap.mah_used), -1, int(ap.battery_remaining_pct),
        )  # fmt: skip

    def _build_extended_sys_state(self):
        return mav.MAVLink_extended_sys_state_message(
            mav.MAV_VTOL_STATE_UNDEFINED, landed_state(self.vehicle.autopilot)
        )

    def _build_vfr_hud(self):
        ap = self.vehicle.autopilot
        s = ap.sim.plant.state
        w_max = ap.sim.params.rotor_speed_max
        throttle = int(100 * sum(w * w for w in ap.sim.plant.rotor_speeds) / (4 * w_max * w_max))
        heading = int(math.degrees(s[8]) % 360.0)
        alt = geodetic_from_ned(self.vehicle.origin, *s[:3])[2]
        return mav.MAVLink_vfr_hud_message(
            math.hypot(s[3], s[4]), math.hypot(s[3], s[4]), heading, throttle, alt, -s[5]
        )

    def _build_servo_output_raw(self):
        """Rotor speeds in rad/s, one per servo channel (ArduPilot puts PWM here; a rotor
        speed is what the thesis' plots show)."""
        w = [int(min(x, 65535)) for x in self.vehicle.autopilot.sim.plant.rotor_speeds]
        us = int(self.vehicle.autopilot.time_s * 1e6) & 0xFFFFFFFF
        return mav.MAVLink_servo_output_raw_message(us, 0, *w, 0, 0, 0, 0)

    def _build_system_time(self):
        sim_us = int(self.vehicle.autopilot.time_s * 1e6)
        return mav.MAVLink_system_time_message(self.wall_epoch_us + sim_us, self._ms)

    def _build_position_target_local_ned(self):
        sp = self.vehicle.autopilot.setpoint
        if sp is None:
            return None
        mask = 0
        pos = sp.position_ned or (0.0, 0.0, 0.0)
        vel = sp.velocity_ned or (0.0, 0.0, 0.0)
        if sp.position_ned is None:
            mask |= 0b111
        if sp.velocity_ned is None:
            mask |= 0b111000
        mask |= 0b111000000  # no acceleration targets
        if sp.yaw_rad is None:
            mask |= 1024
        if sp.yaw_rate_rad_s is None:
            mask |= 2048
        return mav.MAVLink_position_target_local_ned_message(
            self._ms, mav.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, 0.0, 0.0, 0.0,
            sp.yaw_rad or 0.0, sp.yaw_rate_rad_s or 0.0,
        )  # fmt: skip

    def _build_named_value_float(self):
        """The gas sensor (only on a vehicle whose profile has one; none while it is silent)."""
        value = self.vehicle.read_gas()
        if value is None:
            return None
        return mav.MAVLink_named_value_float_message(self._ms, b"PLUME", value)

    def _build_mission_current(self):
        return self.vehicle.missions.mission_current()

    def autopilot_version(self):
        return mav.MAVLink_autopilot_version_message(
            self.capabilities, self.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            self.vehicle.system_id, [0] * 18,
        )  # fmt: skip


_ALWAYS_OK = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)  # fmt: skip
_POSITION_CONTROL = (
    mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)
_POSITION_MODES = (
    CopterMode.GUIDED, CopterMode.AUTO, CopterMode.LOITER, CopterMode.RTL, CopterMode.LAND,
    CopterMode.BRAKE,
)  # fmt: skip


def landed_state(ap) -> int:
    """The MAV_LANDED_STATE of autopilot ``ap``: ON_GROUND while the plant rests on the ground
    (its ground contact), else TAKEOFF during a take-off, LANDING in LAND, IN_AIR otherwise."""
    if ap.landed:
        return mav.MAV_LANDED_STATE_ON_GROUND
    if ap.taking_off:
        return mav.MAV_LANDED_STATE_TAKEOFF
    if ap.mode.number == CopterMode.LAND:
        return mav.MAV_LANDED_STATE_LANDING
    return mav.MAV_LANDED_STATE_IN_AIR


def sys_status_sensors(ap) -> tuple[int, int, int]:
    """SYS_STATUS (present, enabled, health) bits as ArduCopter fills them (GCS::
    update_sensor_status_flags, GCS_Copter::update_vehicle_sensor_status_flags).

    IMU, compass, baro, AHRS, the attitude loops and the motor outputs are always present,
    enabled and healthy; GPS is present and enabled, healthy once the position estimate is
    ready; the position controllers are enabled and healthy while armed in a position mode;
    the battery is healthy until its failsafe; the geofence is present when FENCE_ENABLE and
    healthy while not breached; PREARM_CHECK is present and enabled, and healthy while armed
    or exactly when ``ap.arming_failure()`` is None (so a client that waits for it and arms at
    once is accepted; MAVSDK's is_armable reads this bit).
    """
    present = enabled = health = _ALWAYS_OK
    gps = mav.MAV_SYS_STATUS_SENSOR_GPS
    present, enabled = present | gps, enabled | gps
    if ap.position_ready:
        health |= gps
    present |= _POSITION_CONTROL
    if ap.armed and ap.mode.number in _POSITION_MODES:
        enabled |= _POSITION_CONTROL
        health |= _POSITION_CONTROL
    battery = mav.MAV_SYS_STATUS_SENSOR_BATTERY
    present, enabled = present | battery, enabled | battery
    if "battery" not in ap.failsafe:
        health |= battery
    fence = mav.MAV_SYS_STATUS_GEOFENCE
    if ap.params["FENCE_ENABLE"]:
        present, enabled = present | fence, enabled | fence
        if "fence" not in ap.failsafe:
            health |= fence
    prearm = mav.MAV_SYS_STATUS_PREARM_CHECK
    present, enabled = present | prearm, enabled | prearm
    if ap.armed or ap.arming_failure() is None:
        health |= prearm
    return present, enabled, health
