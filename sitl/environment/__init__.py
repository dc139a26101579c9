"""The vehicle's surroundings: the pollution plume (the steady Gaussian (3.6) or the unsteady
filament model), the gas sensor, external disturbances."""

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
from sitl.environment.filament import FilamentPlume
from sitl.environment.plume import GaussianPlume, pasquill_gifford_sigmas, plume_from_section
from sitl.environment.sensor import GasSensor

__all__ = [
    "AXES",
    "ConstantDisturbance",
    "Disturbance",
    "DisturbanceError",
    "FilamentPlume",
    "GasSensor",
    "GaussianPlume",
    "GustDisturbance",
    "SquareWaveDisturbance",
    "parse_disturbance",
    "pasquill_gifford_sigmas",
    "plume_from_section",
    "total_wrench",
]
