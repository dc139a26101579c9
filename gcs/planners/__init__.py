"""Planners: the next targets for the swarm from its positions, velocities and gas readings.

Each planner is pure code with a seeded random generator behind one interface
(:mod:`gcs.planners.base`: an :class:`Observation` in, targets out); the mission asks it for
targets once per period, flies them through the separation guard and knows nothing else
about it. By name (``[planner] name``, ``plumefleet run --planner``):

- ``pso``: the thesis' particle swarm (3.7)-(3.8) with the Morse repulsion (3.4)-(3.5)
  (:mod:`gcs.planners.pso`);
- ``pso-gc``: the same with the global-best particle's own search (guaranteed convergence);
- ``gradient``: a least-squares quadratic over the swarm's readings, climbed in formation
  (:mod:`gcs.planners.gradient`);
- ``infotaxis``: a particle-filter estimate of the maximum, drones sent where the expected
  information gain is highest (:mod:`gcs.planners.infotaxis`).
"""

from __future__ import annotations

from collections.abc import Callable

from gcs.planners.base import Observation, Planner
from gcs.planners.gradient import GradientPlanner
from gcs.planners.infotaxis import InfotaxisPlanner
from gcs.planners.pso import PsoPlanner
from protocol.scenario import PLANNER_NAMES, Scenario

__all__ = ["PLANNERS", "Observation", "Planner", "make_planner"]


def _pso(s: Scenario, n: int, seed: int) -> Planner:
    return PsoPlanner(s.pso, s.search.min_ned, s.search.max_ned, n, seed, False)


def _pso_gc(s: Scenario, n: int, seed: int) -> Planner:
    return PsoPlanner(s.pso, s.search.min_ned, s.search.max_ned, n, seed, True)


def _gradient(s: Scenario, n: int, seed: int) -> Planner:
    p = s.planner
    return GradientPlanner(
        s.search.min_ned,
        s.search.max_ned,
        n,
        seed,
        step_m=s.pso.velocity_max,
        formation_m=p.formation_m,
        separation_m=s.mission.separation_m,
        window=p.window,
        fit_radius_m=p.fit_radius_m,
        settle_m=p.settle_m,
    )


def _infotaxis(s: Scenario, n: int, seed: int) -> Planner:
    p = s.planner
    return InfotaxisPlanner(
        s.search.min_ned,
        s.search.max_ned,
        n,
        seed,
        step_m=s.pso.velocity_max,
        separation_m=s.mission.separation_m,
        noise_rel=s.sensor.noise_rel,
        noise_abs=s.sensor.noise_abs,
        model_rel=p.model_rel,
        settle_m=p.settle_m,
        formation_m=p.formation_m,
    )


PLANNERS: dict[str, Callable[[Scenario, int, int], Planner]] = {
    "pso": _pso,
    "pso-gc": _pso_gc,
    "gradient": _gradient,
    "infotaxis": _infotaxis,
}
assert tuple(PLANNERS) == PLANNER_NAMES, "protocol/scenario.py PLANNER_NAMES is out of step"


def make_planner(name: str, scenario: Scenario, n: int, seed: int) -> Planner:
    """The planner ``name`` for ``n`` drones over the scenario's search box, seeded; its
    settings come from the scenario's ``[pso]``, ``[planner]``, ``[sensor]`` and
    ``[mission] separation_m``. KeyError names the known planners."""
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise KeyError(f"unknown planner {name!r} (known: {', '.join(PLANNERS)})") from None
    return factory(scenario, n, seed)
