"""The plume model both sides use: the vehicle's gas sensor samples it, the ground station
fits it (``--sensor model``, the source estimate) and draws it. Imports nothing from gcs/ or
sitl/.

- :mod:`protocol.plume.field`: the plume frame and the strongest point in a box (any model).
- :mod:`protocol.plume.gaussian`: the steady Gaussian plume (3.6), Pasquill-Gifford sigmas.
- :mod:`protocol.plume.filament`: the unsteady filament plume (Farrell et al. 2002), whose
  time-averaged field tends to a Gaussian plume.
- :mod:`protocol.plume.changing`: Gaussian plumes that change during the flight (a second
  source, a strength that changes, a wind that turns).
- :mod:`protocol.plume.model`: the plume a scenario's ``[plume]`` section names.
"""

from protocol.plume.changing import ChangingPlume
from protocol.plume.field import box_maximum, plume_frame
from protocol.plume.filament import FilamentPlume
from protocol.plume.gaussian import STABILITY_CLASSES, GaussianPlume, pasquill_gifford_sigmas
from protocol.plume.model import Plume, plume_from_section

__all__ = [
    "STABILITY_CLASSES",
    "ChangingPlume",
    "FilamentPlume",
    "GaussianPlume",
    "Plume",
    "box_maximum",
    "pasquill_gifford_sigmas",
    "plume_frame",
    "plume_from_section",
]
