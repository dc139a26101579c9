"""What the search has found and flown so far: the record a checkpoint saves and summary.json
reports (gcs/checkpoint.py, gcs/summary.py), kept apart from the phase that fills it
(gcs/search/search_loop.py) and the fit that reads it (gcs/search/source_estimate.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from gcs.link.vehicle_link import GasSample
from gcs.planners import Planner
from gcs.search.sensor_health import SensorHealth

__all__ = ["SearchRecord"]


@dataclass
class SearchRecord:
    """The search's state.

    Attributes
    ----------
    swarm : the planner ([planner] name, --planner); None before the search starts.
    health : --sensor vehicle: the gas sensors' judge; None otherwise.
    iteration : planner steps taken.
    history : the global best's value after each step.
    all_samples : every (sysid, sample) the source fit may use.
    fit_excluded_rows : samples.csv rows [first, end) of faulty sensors, not fitted.
    sensor_faults : sysid -> its latest sensor fault (summary.json).
    tick_late_s : wall seconds each search tick woke up late.
    converged : the stop rules said so.
    resumed_from : --resume: the iteration the checkpoint was written after.
    """

    swarm: Planner | None = None
    health: SensorHealth | None = None
    iteration: int = 0
    history: list[float] = field(default_factory=list)
    all_samples: list[tuple[int, GasSample]] = field(default_factory=list)
    fit_excluded_rows: list[list[int]] = field(default_factory=list)
    sensor_faults: dict[int, dict[str, Any]] = field(default_factory=dict)
    tick_late_s: list[float] = field(default_factory=list)
    converged: bool = False
    resumed_from: int | None = None
