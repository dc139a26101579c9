"""What a Dask worker runs for one case of a sweep: its scenario loaded, the search flown on
the fleet model or as a real mission, and the outcome with its own wall time."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from plumefleet.sweep.fleet_model import fly_fleet_model
from plumefleet.sweep.grid import SweepCase, case_scenario
from plumefleet.sweep.mission_run import MissionRunError, fly_mission
from protocol.scenario import ScenarioError

__all__ = ["CaseOutcome", "run_case"]


@dataclass(frozen=True, slots=True)
class CaseOutcome:
    """One case's end: its ``figures`` (None when it failed, for ``reason``) and the wall
    seconds it took on its worker."""

    case: SweepCase
    figures: dict[str, Any] | None
    reason: str | None
    wall_s: float


def run_case(case: SweepCase) -> CaseOutcome:
    """Fly ``case``. A scenario that does not load or a mission that ends without a summary
    is a failed case (its reason said), not an error of the worker; a bug still raises."""
    start = time.monotonic()
    try:
        scenario = case_scenario(case)
        fly = fly_mission if case.kind == "mission" else fly_fleet_model
        figures, reason = fly(scenario, case.planner, case.seed), None
    except (ScenarioError, MissionRunError) as exc:
        figures, reason = None, str(exc)
    return CaseOutcome(case, figures, reason, time.monotonic() - start)
