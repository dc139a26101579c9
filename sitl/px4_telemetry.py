"""The vehicle's telemetry as stock PX4 sends it: its HEARTBEAT, AUTOPILOT_VERSION and rates.

- HEARTBEAT (src/modules/mavlink/streams/HEARTBEAT.hpp): autopilot MAV_AUTOPILOT_PX4,
  custom_mode the navigation state's (px4_custom_mode.h), base_mode CUSTOM_MODE_ENABLED,
  SAFETY_ARMED when armed, and the control mode's flags (ModeUtil/control_mode.cpp): AUTO,
  GUIDED and STABILIZE in the AUTO modes, STABILIZE in OFFBOARD (position, velocity and
  attitude controlled), MANUAL_INPUT (and STABILIZE but in Acro) in the stick modes.
  system_status ACTIVE armed (CRITICAL in a failsafe), STANDBY disarmed when it could arm
  (pre_flight_checks_pass), else UNINIT.
- AUTOPILOT_VERSION (mavlink_main.cpp ``send_autopilot_capabilities``): PX4's capabilities,
  PARAM_ENCODE_BYTEWISE among them, less those this vehicle does not have (MAVLink FTP,
  SET_ATTITUDE_TARGET, FLIGHT_TERMINATION, fence and rally lists); a PX4 main version.
- Rates from boot: those of PX4's "normal" MAVLink mode (mavlink_main.cpp
  ``configure_streams_to_default``, MAVLINK_MODE_NORMAL) for the streams this vehicle has
  (SYSTEM_TIME is not among them; GPS_GLOBAL_ORIGIN goes when set or asked for, MISSION_CURRENT
  at 1 Hz, as PX4 SIH sends them). PX4 SITL's start-up script raises seven streams to 50 Hz on
  its GCS port 18570 (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink); a ground station asks
  for what it needs with SET_MESSAGE_INTERVAL.
- STATUSTEXT (streams/STATUSTEXT.hpp) only while a GCS is heard on the link (a MAV_TYPE_GCS
  heartbeat within HEARTBEAT_TIMEOUT_US, 2.5 s); texts wait meanwhile, and those older than
  5 s when it is heard again are dropped.
"""

from __future__ import annotations

from protocol.mavlink import mavlink as mav
from protocol.px4_modes import Px4Main, split_px4_mode
from sitl.autopilot.px4_autopilot import GCS_HEARTBEAT_TIMEOUT_S
from sitl.telemetry import Telemetry

__all__ = ["PX4_RATES_HZ", "STALE_TEXT_S", "Px4Telemetry", "px4_base_mode"]

STALE_TEXT_S = 5.0  # STATUSTEXT.hpp: a text that waited longer is not sent

PX4_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 15.0,
    "LOCAL_POSITION_NED": 1.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "VFR_HUD": 4.0,
    "SERVO_OUTPUT_RAW": 1.0,
    "SYSTEM_TIME": 0.0,
    "POSITION_TARGET_LOCAL_NED": 1.5,
    "NAMED_VALUE_FLOAT": 1.0,
    "GPS_GLOBAL_ORIGIN": 0.0,
    "HOME_POSITION": 0.5,
    "MISSION_CURRENT": 1.0,
}

_AUTO = (
    mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
    | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
)  # fmt: skip
_STICKS = mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
_FLAGS = {
    Px4Main.AUTO: _AUTO,
    Px4Main.OFFBOARD: mav.MAV_MODE_FLAG_STABILIZE_ENABLED,
    Px4Main.ACRO: mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
}


def px4_base_mode(custom_mode: int, armed: bool) -> int:
    """HEARTBEAT.base_mode PX4 sends in the mode ``custom_mode``."""
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _FLAGS.get(split_px4_mode(custom_mode)[0],
                                                              _STICKS)  # fmt: skip
    return base | mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else base


class Px4Telemetry(Telemetry):
    """:class:`~sitl.telemetry.Telemetry` with PX4's heartbeat, version and rates (the
    autopilot is a :class:`~sitl.autopilot.px4_autopilot.Px4Autopilot`)."""

    rates_hz = PX4_RATES_HZ
    capabilities = (
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )
    flight_sw_version = 0x01110000  # v1.17.0, FIRMWARE_VERSION_TYPE_DEV (main)

    def __init__(self, vehicle: object) -> None:
        super().__init__(vehicle)
        self._waiting: list[tuple[float, object]] = []  # (sim s, STATUSTEXT) until a GCS is heard

    def _gcs_heard(self) -> bool:
        last = self.vehicle.autopilot.last_gcs_heartbeat_s
        return last is not None and self.vehicle.autopilot.time_s - last <= GCS_HEARTBEAT_TIMEOUT_S

    def texts_out(self, chunks: list) -> list:
        """The STATUSTEXTs to send now: none while no GCS is heard (they wait)."""
        if self._gcs_heard():
            return chunks
        now_s = self.vehicle.autopilot.time_s
        fresh = [(t_s, chunk) for t_s, chunk in self._waiting if now_s - t_s <= STALE_TEXT_S]
        self._waiting = fresh + [(now_s, chunk) for chunk in chunks]
        return []

    def due(self, now_s: float) -> list[object]:
        """As :meth:`Telemetry.due`, and the STATUSTEXTs that waited for a GCS once one is
        heard (those not stale)."""
        out = super().due(now_s)
        if self._waiting and self._gcs_heard():
            out = [chunk for t_s, chunk in self._waiting if now_s - t_s <= STALE_TEXT_S] + out
            self._waiting = []
        return out

    def _build_heartbeat(self):
        ap = self.vehicle.autopilot
        if ap.armed:
            status = mav.MAV_STATE_CRITICAL if ap.in_failsafe else mav.MAV_STATE_ACTIVE
        elif ap.arming_failure() is None:
            status = mav.MAV_STATE_STANDBY
        else:
            status = mav.MAV_STATE_UNINIT
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, px4_base_mode(ap.custom_mode, ap.armed),
            ap.custom_mode, status, 3,
        )  # fmt: skip
