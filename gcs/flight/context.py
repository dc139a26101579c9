"""What every flight phase may see and do: the narrow view of the mission a phase is given.

A phase (gcs/flight/takeoff.py, link_watch.py, recovery.py, landing.py and the search loop)
reads the scenario, the clock, the fleet's links and the mission's particles; it proposes
targets by setting a particle's ``target`` and ``phase`` (the sender, gcs/flight/targets.py,
is the only code that sends them) and reports through ``event``. It never holds the mission.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from gcs.flight.members import Particle
from gcs.link.clock import MissionClock
from gcs.link.fleet import Fleet
from protocol.scenario import Scenario

__all__ = ["FlightContext"]


@dataclass
class FlightContext:
    """The flight phases' shared view.

    Attributes
    ----------
    scenario, clock, fleet : what is flown, sim time, the vehicles' links.
    sensor : "vehicle" or "model" (which streams a vehicle is asked for).
    event : report one line (the event log, the bus, the view).
    particles : every vehicle the mission flies, in system id order (set at connect).
    swarm_phase : the phase the swarm's members are in ("take off", "go to start",
        "search", "landing spread", ...): a vehicle that rejoins takes it on.
    """

    scenario: Scenario
    clock: MissionClock
    fleet: Fleet
    sensor: str
    event: Callable[[str], None]
    particles: list[Particle] = field(default_factory=list)
    swarm_phase: str = "connect"

    def active(self) -> list[Particle]:
        """The swarm's members (not lost, not being taken back)."""
        return [p for p in self.particles if p.active]

    def enter(self, phase: str) -> None:
        """The swarm's members all enter ``phase``."""
        self.swarm_phase = phase
        for p in self.active():
            p.phase = phase

    def rejoin(self, p: Particle) -> None:
        """``p`` is a member of the swarm again, in the swarm's phase."""
        p.active = True
        p.phase = self.swarm_phase
        p.rejoined_at_s.append(round(self.clock.now(), 2))

    def drop(self, p: Particle, why: str) -> None:
        """``p`` leaves the swarm as lost (it flies on its own: an obstacle to the others)."""
        p.active = False
        p.phase = "lost"
        p.lost_at_s.append(round(self.clock.now(), 2))
        self.event(why)

    @property
    def guard_period_s(self) -> float:
        return 1.0 / self.scenario.mission.guard_rate_hz
