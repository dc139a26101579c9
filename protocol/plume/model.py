"""The plume a scenario names: its ``[plume]`` section to a plume model."""

from __future__ import annotations

from dataclasses import fields

from protocol.plume.changing import ChangingPlume
from protocol.plume.filament import FilamentPlume
from protocol.plume.gaussian import GaussianPlume
from protocol.scenario import CHANGE_KEYS

__all__ = ["Plume", "plume_from_section"]

Plume = GaussianPlume | FilamentPlume | ChangingPlume
"""Any model. Each offers ``concentration_at(points_ned, t_s)``, ``mean_concentration``,
``true_maximum``, ``steady_equivalent`` and the class attributes ``model`` and ``truth``."""


def plume_from_section(section: object) -> Plume:
    """The plume a scenario's ``[plume]`` section (:class:`protocol.scenario.PlumeSection`,
    same field names) describes: a :class:`GaussianPlume`, for ``model = "filament"`` a
    :class:`FilamentPlume`, and a :class:`ChangingPlume` when any change key is set."""
    if getattr(section, "model", "gaussian") == "filament":
        return FilamentPlume.from_section(section)
    if any(getattr(section, key, None) is not None for key in CHANGE_KEYS):
        return ChangingPlume.from_section(section)
    return GaussianPlume(**{f.name: getattr(section, f.name) for f in fields(GaussianPlume)})
