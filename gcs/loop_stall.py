"""How long the ground station's event loop was kept from running (summary.json
``gcs_loop_stall_max_ms``).

The search loop's tick lateness (``gcs_tick_late_ms``) only measures its own naps; a loop
blocked between two of them (a synchronous write waiting seconds for a busy disk, as
samples.csv's fsync once did, gcs/disk_worker.py) sends no heartbeat and reads no datagram
for as long, yet did not show there. :class:`LoopStallMeter` naps PERIOD_WALL_S at a time
and keeps the largest amount by which a nap overran, and every overrun over HELD_S (for the
99th percentile: a busy machine's scheduler holds a process now and then, a blocking call
holds it every time): whatever held the loop, it shows.
"""

from __future__ import annotations

import asyncio
import math
import time

__all__ = ["LoopStallMeter"]

PERIOD_WALL_S = 0.05  # 20 wake-ups a wall second: nothing beside a mission's own traffic
HELD_S = 0.001  # an overrun this long is kept


class LoopStallMeter:
    """:meth:`run` until cancelled; :attr:`max_s` the longest overrun of a nap (wall s),
    :meth:`p99_s` the 99th percentile of all naps' overruns."""

    def __init__(self) -> None:
        self.max_s = 0.0
        self.naps = 0
        self.held_s: list[float] = []  # the overruns over HELD_S

    async def run(self) -> None:
        while True:
            start = time.monotonic()
            await asyncio.sleep(PERIOD_WALL_S)
            over_s = time.monotonic() - start - PERIOD_WALL_S
            self.naps += 1
            self.max_s = max(self.max_s, over_s)
            if over_s > HELD_S:
                self.held_s.append(over_s)

    def p99_s(self) -> float:
        """The 99th percentile of the naps' overruns (wall s; those under HELD_S count as 0)."""
        rank = math.ceil(0.99 * self.naps) - 1  # nearest rank, 0-based
        short = self.naps - len(self.held_s)
        if rank < short:
            return 0.0
        return sorted(self.held_s)[min(rank - short, len(self.held_s) - 1)]
