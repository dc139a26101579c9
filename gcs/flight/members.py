"""The mission's record of each drone it flies, and what the flight phases share.

:class:`Particle` is one vehicle's part in the mission (its link, start, target, the phase that
owns its target, counters, when it was lost and taken back); :class:`MissionFailed` ends the
mission with a reason. Used by the flight phases (gcs/flight/), the search loop
(gcs/search/search_loop.py) and the mission (gcs/mission.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.link.vehicle_link import VehicleLink
from protocol.mavlink import mavlink as mav

__all__ = [
    "COLUMN_PHASES",
    "STEERED_PHASES",
    "MissionFailed",
    "Particle",
    "airborne",
]

# The vehicle phases whose target the sender sends (gcs/flight/targets.py); in every other
# phase (take-off climb, lost, landing, failsafe) the vehicle flies on its own and is only
# an obstacle to the others.
STEERED_PHASES = frozenset({"go to start", "search", "recovery", "landing spread"})
# The vehicle phases that keep the column above the vehicle clear: waiting on the ground to
# climb, and climbing (the others are kept out of it, gcs/flight/targets.py).
COLUMN_PHASES = frozenset({"climb wait", "climb"})
DEFAULT_TOP_SPEED_M_S = 10.0  # a vehicle that does not say (ArduCopter's WPNAV_SPEED max 20)


class MissionFailed(Exception):
    """The mission cannot go on; the message says why."""


@dataclass
class Particle:
    """One drone's part in the mission; ``lost_at_s`` / ``rejoined_at_s``: the sim times
    (GCS clock, s) it was dropped as lost and taken back into the swarm. ``phase``: which
    phase owns its target now (the sender sends ``target`` only in STEERED_PHASES).
    ``top_speed_m_s``: how fast it may fly (its WPNAV_SPEED), for its keep-out sphere when
    it is not heard. ``gcs_failsafe``: its GCS-loss action as set and read back at configure
    (summary.json ``gcs_failsafe``)."""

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
    phase: str = "connect"
    top_speed_m_s: float = DEFAULT_TOP_SPEED_M_S
    gcs_failsafe: dict = field(default_factory=dict)


def airborne(v: VehicleLink) -> bool:
    """Armed and not reported on the ground: in the air, or about to be."""
    return v.state.armed and v.state.landed_state != mav.MAV_LANDED_STATE_ON_GROUND
