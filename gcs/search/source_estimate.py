"""The mission's source estimate: the fit of gcs/search/source_fit.py (thesis (3.6)) over
every sample kept, in a worker thread, reported as an event.

:class:`SourceEstimation` is a part of :class:`gcs.mission.Mission` (a mixin over its
``scenario``, ``plume``, ``clock``, ``all_samples`` and ``event``).
"""

from __future__ import annotations

import numpy as np

from gcs.search.source_fit import SourceEstimate, average_by_location, fit_source

__all__ = ["SourceEstimation"]


class SourceEstimation:
    """The source fit after the search (mixed into :class:`gcs.mission.Mission`)."""

    async def _estimate_or_none(self):
        """The source estimate from what was sampled, or None (recorded as an event) when
        there is nothing to fit or the fit fails."""
        if not self.all_samples:
            self.event("no source estimate: no gas samples")
            return None
        try:
            return await self._estimate()
        except (ValueError, np.linalg.LinAlgError) as exc:
            self.event(f"no source estimate: {exc}")
            return None

    async def _estimate(self):
        """The source fit over a snapshot of the samples, in a worker thread: with unknowns
        it takes long enough (0.1-1 s) to starve the vehicles of heartbeats on the loop."""
        estimate = await self.clock.to_thread(self._fit_source, list(self.all_samples))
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
