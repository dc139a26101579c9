"""The mission's record of each drone it flies, and what the phases that keep them flying share.

:class:`Particle` is one vehicle's part in the swarm (its link, start, target, counters, when it
was lost and taken back); :class:`MissionFailed` ends the mission with a reason. Both are used
by the link-keeping phases (gcs/link/takeoff.py, link_loss.py, take_back.py, landing.py), the
search loop (gcs/search/search_loop.py) and the mission (gcs/mission.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.link.vehicle_link import VehicleLink
from protocol.modes import CopterMode

__all__ = ["MissionFailed", "Particle", "flies_guided", "mode_name"]


class MissionFailed(Exception):
    """The mission cannot go on; the message says why."""


@dataclass
class Particle:
    """One drone's part in the search; ``lost_at_s`` / ``rejoined_at_s``: the sim times
    (GCS clock, s) it was dropped as lost and taken back into the swarm."""

    vehicle: VehicleLink
    start_ned: tuple[float, float, float]
    active: bool = True
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    samples: int = 0
    best_iterations: int = 0  # search iterations it held the swarm's global best
    lost_at_s: list[float] = field(default_factory=list)
    rejoined_at_s: list[float] = field(default_factory=list)
    take_back_after_s: float = -math.inf  # sim time before which no take-back is tried
    configured: bool = False  # streams, origin and params done (a late one's take-back does it)


def flies_guided(v: VehicleLink) -> bool:
    """The vehicle's last heartbeat says GUIDED and armed (it follows GUIDED targets)."""
    return v.state.armed and v.state.mode == CopterMode.GUIDED


def mode_name(number: int) -> str:
    try:
        return CopterMode(number).name
    except ValueError:
        return str(number)
