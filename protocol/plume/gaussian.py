"""The Gaussian plume (3.6), placed in the NED mission frame.

Plume frame (ERRATA.md "Frames"; :func:`protocol.plume.field.plume_frame`): origin at the base
of the stack, x downwind, y crosswind (y = z x x, to the left looking downwind), z up; the
stack's outlet is at (0, 0, H). The mission frame is NED: the stack's base sits at
``source_ned`` and the wind blows toward ``wind_to_deg`` (degrees clockwise from north).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.plume.field import box_maximum, plume_frame

__all__ = ["STABILITY_CLASSES", "GaussianPlume", "pasquill_gifford_sigmas"]

# Briggs (1973) open-country fits to the Pasquill-Gifford curves, as tabulated in D. B. Turner,
# "Workbook of Atmospheric Dispersion Estimates", 2nd ed. (1994), valid for 100 m < x < 10 km
# (used below 100 m as the usual extrapolation). For each class:
# sigma_y = ay * x * (1 + by x)^-1/2 ;  sigma_z = az * x * (1 + bz x)^pz
STABILITY_CLASSES: dict[str, tuple[float, float, float, float, float]] = {
    #     ay    by      az     bz      pz
    "A": (0.22, 1e-4, 0.20, 0.0, 0.0),
    "B": (0.16, 1e-4, 0.12, 0.0, 0.0),
    "C": (0.11, 1e-4, 0.08, 2e-4, -0.5),
    "D": (0.08, 1e-4, 0.06, 1.5e-3, -0.5),
    "E": (0.06, 1e-4, 0.03, 3e-4, -1.0),
    "F": (0.04, 1e-4, 0.016, 3e-4, -1.0),
}


def pasquill_gifford_sigmas(stability_class: str, x_m: float) -> tuple[float, float]:
    """(sigma_y, sigma_z) in m at downwind distance ``x_m`` > 0 for a Pasquill class A-F.

    Briggs' open-country formulas (see ``STABILITY_CLASSES``)."""
    ay, by, az, bz, pz = STABILITY_CLASSES[stability_class]
    return ay * x_m / math.sqrt(1.0 + by * x_m), az * x_m * (1.0 + bz * x_m) ** pz


@dataclass(frozen=True, slots=True)
class GaussianPlume:
    """A steady Gaussian plume from an elevated point source.

    Attributes
    ----------
    q : source strength Q (mass per time; the concentration comes out in Q's mass unit per m^3).
    wind_speed : U in m/s, at the source height.
    stack_height : H in m.
    sigma_y, sigma_z : constant dispersion coefficients in m (the thesis' Table 4.6), used when
        ``stability_class`` is None.
    stability_class : "A".."F" for sigmas growing with downwind distance (Briggs open country).
    initial_sigma_y, initial_sigma_z : a finite source's spread at the outlet, m, added in
        quadrature to the class sigmas so the field stays bounded at the stack (DESIGN.md).
    source_ned : base of the stack in the mission frame, m.
    wind_to_deg : direction the wind blows toward, degrees clockwise from north.
    reflection : add the ground-reflection (image source) term that (3.6) omits.

    The field is steady, so the methods every plume offers (``concentration_at`` at a sim
    time, ``mean_concentration``, ``true_maximum``, ``steady_equivalent``; see
    :class:`protocol.plume.filament.FilamentPlume`) all give this one field.
    """

    model = "gaussian"  # the scenario's [plume] model (a class attribute, not a field)
    truth = "steady field"  # what true_maximum is the maximum of (summary.json true_max_of)

    q: float = 20.0
    wind_speed: float = 3.0
    stack_height: float = 20.0
    sigma_y: float = 30.0
    sigma_z: float = 20.0
    stability_class: str | None = None
    initial_sigma_y: float = 1.0
    initial_sigma_z: float = 1.0
    source_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_to_deg: float = 0.0
    reflection: bool = False

    def __post_init__(self) -> None:
        for name in ("q", "wind_speed", "sigma_y", "sigma_z", "initial_sigma_y", "initial_sigma_z"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"plume {name} must be a positive number, got {value!r}")
        if not math.isfinite(self.stack_height) or self.stack_height < 0.0:
            raise ValueError(f"plume stack_height must be >= 0, got {self.stack_height!r}")
        if self.stability_class is not None and self.stability_class not in STABILITY_CLASSES:
            raise ValueError(
                f"plume stability_class must be one of {', '.join(STABILITY_CLASSES)}, "
                f"got {self.stability_class!r}"
            )

    def to_plume_frame(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """NED mission-frame point (m) to plume-frame (x downwind, y crosswind, z up) in m."""
        rn, re, rd = n - self.source_ned[0], e - self.source_ned[1], d - self.source_ned[2]
        w = math.radians(self.wind_to_deg)
        cw, sw = math.cos(w), math.sin(w)
        return rn * cw + re * sw, rn * sw - re * cw, -rd

    def sigmas(self, x_m: float) -> tuple[float, float]:
        """(sigma_y, sigma_z) in m at downwind distance ``x_m``."""
        if self.stability_class is None:
            return self.sigma_y, self.sigma_z
        sy, sz = pasquill_gifford_sigmas(self.stability_class, x_m)
        return math.hypot(sy, self.initial_sigma_y), math.hypot(sz, self.initial_sigma_z)

    def concentration_plume_frame(self, x: float, y: float, z: float) -> float:
        """Eq. (3.6) at a plume-frame point (m): ``Q/(2 pi sy sz U) exp(-y^2/2sy^2)
        [exp(-(z-H)^2/2sz^2) (+ exp(-(z+H)^2/2sz^2) with reflection)]``; 0 upwind (x <= 0)."""
        if x <= 0.0:
            return 0.0
        sy, sz = self.sigmas(x)
        vertical = math.exp(-((z - self.stack_height) ** 2) / (2.0 * sz * sz))
        if self.reflection:
            vertical += math.exp(-((z + self.stack_height) ** 2) / (2.0 * sz * sz))
        lateral = math.exp(-(y * y) / (2.0 * sy * sy))
        return self.q / (2.0 * math.pi * sy * sz * self.wind_speed) * lateral * vertical

    def concentration(self, n: float, e: float, d: float) -> float:
        """Concentration at a NED mission-frame point (m), in Q's unit per m^3 of air."""
        return self.concentration_plume_frame(*self.to_plume_frame(n, e, d))

    def concentration_grid(self, points_ned: np.ndarray) -> np.ndarray:
        """:meth:`concentration` for an (..., 3) array of NED points, vectorised (numpy)."""
        x, y, z = plume_frame(points_ned, self.source_ned, self.wind_to_deg)
        downwind = x > 0.0
        if self.stability_class is None:
            sy = np.full_like(x, self.sigma_y)
            sz = np.full_like(x, self.sigma_z)
        else:
            ay, by, az, bz, pz = STABILITY_CLASSES[self.stability_class]
            xp = np.where(downwind, x, 1.0)
            sy = np.hypot(ay * xp / np.sqrt(1.0 + by * xp), self.initial_sigma_y)
            sz = np.hypot(az * xp * (1.0 + bz * xp) ** pz, self.initial_sigma_z)
        vertical = np.exp(-((z - self.stack_height) ** 2) / (2.0 * sz * sz))
        if self.reflection:
            vertical = vertical + np.exp(-((z + self.stack_height) ** 2) / (2.0 * sz * sz))
        c = self.q / (2.0 * np.pi * sy * sz * self.wind_speed)
        c = c * np.exp(-(y * y) / (2.0 * sy * sy)) * vertical
        return np.where(downwind, c, 0.0)

    def concentration_at(self, points_ned: np.ndarray, t_s: float) -> np.ndarray:
        """The field at (..., 3) NED points (m) at sim time ``t_s`` (s): steady, so
        :meth:`concentration_grid` whatever the time."""
        del t_s
        return self.concentration_grid(points_ned)

    def mean_concentration(self, points_ned: np.ndarray) -> np.ndarray:
        """The time-averaged field: for a steady plume, :meth:`concentration_grid`."""
        return self.concentration_grid(points_ned)

    def steady_equivalent(
        self, min_ned: tuple[float, float, float], max_ned: tuple[float, float, float]
    ) -> GaussianPlume:
        """The Gaussian plume (3.6) that describes the time-averaged field in the box: itself."""
        del min_ned, max_ned
        return self

    def true_maximum(
        self, min_ned: tuple[float, float, float], max_ned: tuple[float, float, float]
    ) -> tuple[tuple[float, float, float], float]:
        """The strongest point of the field inside the box [min_ned, max_ned] and its value
        (:func:`box_maximum`); for constant sigmas in a plane of fixed downwind distance it
        is (y 0, z H)."""
        return box_maximum(self.concentration_grid, min_ned, max_ned)
