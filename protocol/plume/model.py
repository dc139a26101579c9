"""The plume a scenario names: its ``[plume]`` section to a plume model."""

from __future__ import annotations

from dataclasses import fields

from protocol.plume.filament import FilamentPlume
from protocol.plume.gaussian import GaussianPlume

__all__ = ["Plume", "plume_from_section"]

Plume = GaussianPlume | FilamentPlume
"""Either model. Both offer ``concentration_at(points_ned, t_s)``, ``mean_concentration``,
``true_maximum``, ``steady_equivalent`` and the class attributes ``model`` and ``truth``."""


def plume_from_section(section: object) -> Plume:
    """The plume a scenario's ``[plume]`` section (:class:`protocol.scenario.PlumeSection`,
    same field names) describes: a :class:`GaussianPlume`, or for ``model = "filament"`` a
    :class:`FilamentPlume`."""
    if getattr(section, "model", "gaussian") == "filament":
        return FilamentPlume.from_section(section)
    return GaussianPlume(**{f.name: getattr(section, f.name) for f in fields(GaussianPlume)})
