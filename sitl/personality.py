"""What a vehicle of each firmware is made of (sitl.profile.Firmware): its autopilot's rules,
its telemetry, its message handlers and its parameters. The plant, the flight controller, the
link and the clock are the same for all (sitl.vehicle)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from sitl.autopilot import Autopilot, ParamSpec, Px4Autopilot
from sitl.autopilot.px4_parameters import PX4_DEFAULTS, PX4_PARAMETERS
from sitl.commands import HANDLERS
from sitl.profile import Firmware
from sitl.px4_commands import PX4_HANDLERS
from sitl.px4_telemetry import Px4Telemetry
from sitl.telemetry import Telemetry

__all__ = ["PERSONALITIES", "Personality"]


@dataclass(frozen=True, slots=True)
class Personality:
    """One firmware's parts.

    Attributes
    ----------
    autopilot : the autopilot class (modes, arming, failsafes).
    telemetry : the telemetry class (heartbeat, version, rates from boot).
    handlers : message type -> handler (sitl.commands.handle_message).
    extra_params : the firmware's own parameters besides ours (sitl.autopilot.parameters).
    param_defaults : our parameters' values where the firmware's defaults differ.
    """

    autopilot: type[Autopilot]
    telemetry: type[Telemetry]
    handlers: dict[str, Callable]
    extra_params: dict[str, ParamSpec] = field(default_factory=dict)
    param_defaults: dict[str, float] = field(default_factory=dict)


PERSONALITIES = {
    Firmware.ARDUCOPTER: Personality(Autopilot, Telemetry, HANDLERS),
    Firmware.PX4: Personality(
        Px4Autopilot, Px4Telemetry, PX4_HANDLERS, PX4_PARAMETERS, PX4_DEFAULTS
    ),
}
