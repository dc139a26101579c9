"""Which autopilot the simulated vehicle imitates: our own default, stock ArduCopter, or stock PX4.

``--stock-arducopter`` makes the vehicle meet a ground station exactly where stock ArduCopter
SITL would trip it up: no gas sensor (NAMED_VALUE_FLOAT is not a stream it knows), a long wait
for the position estimate, no telemetry streams until asked (its SRx_* defaults are 0), an
EKF origin of its own where it boots (so every vehicle's LOCAL_POSITION_NED starts at 0, 0),
and ArduCopter's parameter defaults where ours differ (FS_GCS_ENABLE 0: no GCS failsafe).

``--stock-px4`` swaps the autopilot's personality for PX4's (:data:`Firmware.PX4`: its
commander, navigator modes, failsafes, parameters and MAVLink answers, sitl/autopilot/px4_*.py
and sitl/px4_*.py), with the same plant and flight controller underneath; like stock PX4 SITL
it has no gas sensor, streams its telemetry from boot (the "normal" MAVLink mode) and keeps an
EKF origin of its own where it boots.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["DEFAULT", "STOCK_ARDUCOPTER", "STOCK_PX4", "Firmware", "Profile"]


class Firmware(enum.Enum):
    """Whose rules the autopilot follows and whose MAVLink it speaks."""

    ARDUCOPTER = "ArduCopter"  # ours and --stock-arducopter: ArduCopter's modes in GUIDED
    PX4 = "PX4"  # --stock-px4: PX4's navigation states, OFFBOARD, bytewise parameters


@dataclass(frozen=True, slots=True)
class Profile:
    """How the vehicle presents itself.

    Attributes
    ----------
    name : for logs.
    position_ready_s : sim seconds after boot before the position estimate (and so the EKF
        origin and home) is ready; arming is refused until then.
    gas_sensor : whether the PLUME NAMED_VALUE_FLOAT stream exists at all.
    streams_at_boot : True: our default telemetry rates from boot; False: only HEARTBEAT until
        a client asks (SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM), as ArduCopter with SRx_* = 0.
    own_origin : True: the EKF origin is where the vehicle boots, not the scenario's origin.
    not_ready_retry : True: arming refused only for the wait answers TEMPORARILY_REJECTED (a hint
        to retry); False: FAILED, as ArduCopter answers every refused arming.
    stock_params : True: parameters default to ArduCopter's where ours differ
        (sitl.autopilot.parameters, ``ParamSpec.stock_default``).
    firmware : whose autopilot rules and MAVLink dialect the vehicle follows.
    """

    name: str
    position_ready_s: float
    gas_sensor: bool
    streams_at_boot: bool
    own_origin: bool
    not_ready_retry: bool
    stock_params: bool
    firmware: Firmware = Firmware.ARDUCOPTER


DEFAULT = Profile("plumefleet", 3.0, True, True, False, True, False)
STOCK_ARDUCOPTER = Profile("stock ArduCopter", 25.0, False, False, True, False, True)
# PX4 SIH passes its pre-flight checks 4-5 s after it boots (its EKF2 aligns, the GNSS checks)
STOCK_PX4 = Profile("stock PX4", 5.0, False, True, True, False, False, Firmware.PX4)
