"""The GCS's notion of sim time: vehicles run at ``speedup`` x wall time."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

__all__ = ["MissionClock"]


@dataclass
class MissionClock:
    """Sim seconds since the GCS started, assuming vehicles run at ``speedup``."""

    speedup: float = 1.0
    _wall0: float = field(default_factory=time.monotonic)

    def now(self) -> float:
        """Sim seconds since start."""
        return (time.monotonic() - self._wall0) * self.speedup

    def wall(self) -> float:
        """Wall seconds since start."""
        return time.monotonic() - self._wall0

    async def sleep(self, sim_seconds: float) -> float:
        """Sleep for ``sim_seconds`` of sim time; returns how many wall seconds later than
        asked the loop woke (the event loop's lateness)."""
        wall_s = max(0.0, sim_seconds) / self.speedup
        wake = time.monotonic() + wall_s
        await asyncio.sleep(wall_s)
        return time.monotonic() - wake
