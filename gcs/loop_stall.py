"""How long the ground station's event loop was kept from running (summary.json
``gcs_loop_stall_max_ms``).

The search loop's tick lateness (``gcs_tick_late_ms``) only measures its own naps; a loop
blocked between two of them (a synchronous write waiting seconds for a busy disk, as
samples.csv's fsync once did, gcs/disk_worker.py) sends no heartbeat and reads no datagram
for as long, yet did not show there. :class:`LoopStallMeter` naps PERIOD_WALL_S at a time
and keeps the largest amount by which a nap overran: whatever held the loop, it shows.
"""

from __future__ import annotations

import asyncio
import time

__all__ = ["LoopStallMeter"]

PERIOD_WALL_S = 0.05  # 20 wake-ups a wall second: nothing beside a mission's own traffic


class LoopStallMeter:
    """:meth:`run` until cancelled; :attr:`max_s` the longest overrun of a nap (wall s)."""

    def __init__(self) -> None:
        self.max_s = 0.0

    async def run(self) -> None:
        while True:
            start = time.monotonic()
            await asyncio.sleep(PERIOD_WALL_S)
            self.max_s = max(self.max_s, time.monotonic() - start - PERIOD_WALL_S)
