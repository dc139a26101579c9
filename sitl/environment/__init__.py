"""What the vehicle alone has of its surroundings: its gas sensor and the external disturbances
on its airframe. The plume the sensor samples is shared with the ground station and lives in
:mod:`protocol.plume`."""

from sitl.environment.disturbance import (
    AXES,
    ConstantDisturbance,
    Disturbance,
    DisturbanceError,
    GustDisturbance,
    SquareWaveDisturbance,
    parse_disturbance,
    total_wrench,
)
from sitl.environment.sensor import GasSensor

__all__ = [
    "AXES",
    "ConstantDisturbance",
    "Disturbance",
    "DisturbanceError",
    "GasSensor",
    "GustDisturbance",
    "SquareWaveDisturbance",
    "parse_disturbance",
    "total_wrench",
]
