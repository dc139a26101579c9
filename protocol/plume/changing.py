"""A Gaussian plume that changes during the flight: a second source, a source whose strength
changes, a wind that turns (the scenario's ``[plume]`` change keys, protocol/scenario.py
:data:`~protocol.scenario.CHANGE_KEYS`).

Each component is the steady plume (3.6) of :class:`protocol.plume.gaussian.GaussianPlume`;
at sim time t the field is their sum (a second stack at ``second_source_ned`` with strength
``second_q``, the first's wind, height and spread), with

- the first source's strength going from ``q`` to ``q_after`` linearly over ``q_change_s``
  from ``q_change_at_s`` (a step when ``q_change_s`` is 0), and
- the wind's direction (``wind_to_deg``) turning by ``wind_turn_deg`` (clockwise positive)
  linearly over ``wind_turn_s`` from ``wind_turn_at_s``, for both sources.

Each change takes the whole field at once: the plume is taken to be carried by the wind in
less time than the change lasts (a few seconds across the search box at 3-4 m/s; the
filament model, protocol/plume/filament.py, is the one that carries its puffs). The answer a
search must find is the maximum of the field after its last change (:attr:`truth`): with two
sources, the stronger one's; after a turn, where the turned plume peaks.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.plume.field import box_maximum
from protocol.plume.gaussian import GaussianPlume
from protocol.scenario import CHANGE_KEYS, change_problems

__all__ = ["ChangingPlume"]


def _ramp(t_s: float, start_s: float | None, duration_s: float | None) -> float:
    """How far a change that starts at ``start_s`` and lasts ``duration_s`` is at ``t_s``:
    0 before, 1 after (None: it never starts)."""
    if start_s is None or t_s < start_s:
        return 0.0
    if not duration_s:
        return 1.0
    return min(1.0, (t_s - start_s) / duration_s)


@dataclass(frozen=True, slots=True)
class ChangingPlume:
    """The first source ``base`` and the changes (module docstring; :data:`CHANGE_KEYS`, in
    the units of the scenario: m, mass per s, s, degrees)."""

    model = "gaussian"  # the scenario's [plume] model: Gaussian plumes, changing
    truth = "field after its last change"  # what true_maximum is of (summary.json true_max_of)

    base: GaussianPlume
    second_source_ned: tuple[float, float, float] | None = None
    second_q: float | None = None
    q_after: float | None = None
    q_change_at_s: float | None = None
    q_change_s: float | None = None
    wind_turn_deg: float | None = None
    wind_turn_at_s: float | None = None
    wind_turn_s: float | None = None

    def __post_init__(self) -> None:
        problems = change_problems(self)
        if problems:
            name, why = next(iter(problems.items()))
            raise ValueError(f"plume {name} {why}")

    @classmethod
    def from_section(cls, section: Any) -> ChangingPlume:
        """From a scenario's ``[plume]`` section (the base's keys and :data:`CHANGE_KEYS`)."""
        base = GaussianPlume(**{f.name: getattr(section, f.name)
                                for f in dataclasses.fields(GaussianPlume)})  # fmt: skip
        change = {k: getattr(section, k) for k in CHANGE_KEYS}
        if change["second_source_ned"] is not None:
            change["second_source_ned"] = tuple(change["second_source_ned"])
        return cls(base, **change)

    def components(self, t_s: float) -> list[GaussianPlume]:
        """The steady plumes whose sum is the field at sim time ``t_s`` (math.inf: after
        every change)."""
        b = self.base
        q = b.q
        if self.q_after is not None:
            q += (self.q_after - b.q) * _ramp(t_s, self.q_change_at_s, self.q_change_s)
        wind = b.wind_to_deg + (self.wind_turn_deg or 0.0) * _ramp(
            t_s, self.wind_turn_at_s, self.wind_turn_s
        )
        first = dataclasses.replace(b, q=q, wind_to_deg=wind)
        if self.second_source_ned is None:
            return [first]
        return [first, dataclasses.replace(first, q=self.second_q,
                                           source_ned=self.second_source_ned)]  # fmt: skip

    def _field(self, points_ned: np.ndarray, t_s: float) -> np.ndarray:
        parts = self.components(t_s)
        total = parts[0].concentration_grid(points_ned)
        for part in parts[1:]:
            total = total + part.concentration_grid(points_ned)
        return total

    def concentration_at(self, points_ned: np.ndarray, t_s: float) -> np.ndarray:
        """The field at (..., 3) NED points (m) at sim time ``t_s`` (s)."""
        return self._field(points_ned, t_s)

    def mean_concentration(self, points_ned: np.ndarray) -> np.ndarray:
        """The field after its last change (what the truth is of, and what the view draws)."""
        return self._field(points_ned, math.inf)

    def steady_equivalent(
        self, min_ned: tuple[float, float, float], max_ned: tuple[float, float, float]
    ) -> GaussianPlume:
        """The source fit's prior, (3.6): after the last change, the component whose own
        maximum in the box is the stronger (the fit describes one source)."""
        parts = self.components(math.inf)
        return max(parts, key=lambda p: p.true_maximum(min_ned, max_ned)[1])

    def true_maximum(
        self, min_ned: tuple[float, float, float], max_ned: tuple[float, float, float]
    ) -> tuple[tuple[float, float, float], float]:
        """The strongest point of the field after its last change inside the box, and its
        value (:func:`protocol.plume.field.box_maximum`)."""
        return box_maximum(self.mean_concentration, min_ned, max_ned)
