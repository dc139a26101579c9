"""Which autopilot the simulated vehicle imitates: our own default, or stock ArduCopter.

``--stock-arducopter`` makes the vehicle meet a ground station exactly where stock ArduCopter
SITL would trip it up: no gas sensor (NAMED_VALUE_FLOAT is not a stream it knows), a long wait
for the position estimate, no telemetry streams until asked (its SRx_* defaults are 0), an
EKF origin of its own where it boots (so every vehicle's LOCAL_POSITION_NED starts at 0, 0),
and ArduCopter's parameter defaults where ours differ (FS_GCS_ENABLE 0: no GCS failsafe).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT", "STOCK_ARDUCOPTER", "Profile"]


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
    """

    name: str
    position_ready_s: float
    gas_sensor: bool
    streams_at_boot: bool
    own_origin: bool
    not_ready_retry: bool
    stock_params: bool


DEFAULT = Profile("plumefleet", 3.0, True, True, False, True, False)
STOCK_ARDUCOPTER = Profile("stock ArduCopter", 25.0, False, False, True, False, True)
