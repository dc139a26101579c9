"""The mission's source estimate: the fit of gcs/search/source_fit.py (thesis (3.6)) over
every sample the search kept (gcs/search/record.py), in a worker thread, reported as an event.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gcs.link.clock import MissionClock
from gcs.search.record import SearchRecord
from gcs.search.source_fit import SourceEstimate, average_by_location, fit_source
from protocol.plume import FilamentPlume, GaussianPlume
from protocol.scenario import Scenario

__all__ = ["SourceEstimation"]


class SourceEstimation:
    """The source fit after the search: ``plume`` is the scenario's (its steady equivalent
    is the fit's prior), ``record`` holds the samples."""

    def __init__(
        self,
        scenario: Scenario,
        clock: MissionClock,
        plume: GaussianPlume | FilamentPlume,
        record: SearchRecord,
        event: Callable[[str], None],
    ) -> None:
        self.scenario = scenario
        self.clock = clock
        self.plume = plume
        self.record = record
        self.event = event

    async def estimate_or_none(self) -> SourceEstimate | None:
        """The source estimate from what was sampled, or None (recorded as an event) when
        there is nothing to fit or the fit fails."""
        if not self.record.all_samples:
            self.event("no source estimate: no gas samples")
            return None
        try:
            return await self._estimate()
        except (ValueError, np.linalg.LinAlgError) as exc:
            self.event(f"no source estimate: {exc}")
            return None

    async def _estimate(self) -> SourceEstimate:
        """The source fit over a snapshot of the samples, in a worker thread: with unknowns
        it takes long enough (0.1-1 s) to starve the vehicles of heartbeats on the loop."""
        estimate = await self.clock.to_thread(self._fit_source, list(self.record.all_samples))
        q_sigma, e = estimate.q_sigma, self.scenario.estimate
        self.event(
            "source estimate: max at "
            + ", ".join(f"{x:.2f}" for x in estimate.max_position_ned)
            + f"; Q {estimate.q:.3g} "
            + ("(not fixed by the samples)" if q_sigma is None else f"+- {q_sigma:.2g}")
            + (f"; fitted {', '.join(e.unknown)} too" if e.unknown else "")
        )
        return estimate

    def _fit_source(self, samples: list) -> SourceEstimate:
        """gcs/search/source_fit.py on (sysid, sample) pairs, as the scenario's [estimate]
        and [sensor] say."""
        pts = np.array([x.position_ned for _, x in samples])
        vals = np.array([x.concentration for _, x in samples])
        s, e, sensor = self.scenario.search, self.scenario.estimate, self.scenario.sensor
        counts = None
        if e.average_cell_m > 0.0:  # an unsteady plume: fit the time-averaged field
            pts, vals, counts = average_by_location(pts, vals, e.average_cell_m)
        prior = self.plume.steady_equivalent(s.min_ned, s.max_ned)  # (3.6) for the mean field
        return fit_source(pts, vals, prior, s.min_ned, s.max_ned, unknown=e.unknown,
                          noise_rel=sensor.noise_rel, noise_abs=sensor.noise_abs,
                          counts=counts)  # fmt: skip
