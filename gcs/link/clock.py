"""The GCS's sim time, read from the vehicles' own clocks (free-running: ``run
--free-running``, ``gcs``) or set by the lockstep barrier (``run``'s default, ``gcs
--lockstep``).

Both clocks offer one interface to the mission and the links: ``now()`` (sim s),
``sleep(sim_s)``, and a second time base, ``wall()``, with ``wait_for`` and ``pause`` on it,
for the timeouts that guard against a link or a machine being slow (acknowledgements,
heartbeat silence). Free-running that base is the wall clock; in lockstep wall time must
decide nothing (two runs would differ), so there it is sim time too, and ``speedup`` (sim
seconds per second of ``wall()``) is 1.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import statistics
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = ["LockstepClock", "MissionClock"]

T = TypeVar("T")

REBOOT_BACK_S = 1.0  # a vehicle clock this far behind its last reading restarted
STALE_WALL_S = 1.0  # a vehicle not heard for this long (wall s) no longer sets the time
CARRY_WALL_S = 0.3  # a vehicle's clock is carried forward at most this long past a reading
#                     (a starved vehicle must not push the mission's time ahead of itself)
CACHE_WALL_S = 0.005  # the median is worked out again at most this often without a reading
MIN_NAP_WALL_S = 0.001  # free-running sleep re-checks the vehicles' clocks this often at most


@dataclass
class _VehicleClock:
    """One vehicle's clock as last heard: its time ``t_s`` (time_boot_ms, s) received at GCS
    wall time ``wall_s``; ``offset_s`` maps it to mission sim time; first reading for the
    measured rate; the largest lag behind the fleet's clock seen."""

    offset_s: float
    t_s: float
    wall_s: float
    first_t_s: float
    first_wall_s: float
    max_lag_s: float = 0.0


class MissionClock:
    """Free-running sim time from the vehicles' clocks.

    Each vehicle's ``time_boot_ms`` (every message that carries one, see :meth:`observe`)
    gets an offset when the vehicle is first heard (or heard again after a restart) that
    maps it onto the mission's sim time at that moment; from then on the mission's sim time
    is the median of the vehicles' clocks, each carried forward from its last reading at
    ``speedup`` x wall time for at most CARRY_WALL_S (only those heard within STALE_WALL_S;
    with none, sim time carries on at ``speedup``), and never goes back. A vehicle that runs
    slow is seen as slow: its lag behind the median is kept (:meth:`vehicle_report`), and a
    fleet that runs slow slows the mission with it. Before any vehicle is heard, sim time is
    ``speedup`` x wall.

    Parameters
    ----------
    speedup : the sim seconds per wall second the vehicles were asked to run at.
    wall0 : the monotonic wall time sim time 0 corresponds to (default: now).
    """

    lockstep = False

    def __init__(self, speedup: float = 1.0, wall0: float | None = None) -> None:
        self.speedup = speedup
        self._wall0 = time.monotonic() if wall0 is None else wall0
        self._vehicles: dict[int, _VehicleClock] = {}
        self._t = 0.0  # the latest sim time handed out (never goes back) ...
        self._t_wall = 0.0  # ... and when it was reached (s since wall0)
        self._base: tuple[float, float] | None = None  # (median estimate, at wall s) cached
        self._first: tuple[float, float] | None = None  # (sim s, wall s) at the first reading

    # -- the vehicles' clocks ----------------------------------------------------------------
    def observe(self, sysid: int, t_s: float) -> None:
        """Vehicle ``sysid`` reported its clock at ``t_s`` (its time_boot_ms / 1000)."""
        w = time.monotonic() - self._wall0
        vc = self._vehicles.get(sysid)
        if vc is None or t_s < vc.t_s - REBOOT_BACK_S:  # new, or restarted
            now = self._estimate(w)
            self._vehicles[sysid] = _VehicleClock(now - t_s, t_s, w, t_s, w)
            if self._first is None:
                self._first = (now, w)
        else:
            vc.t_s, vc.wall_s = t_s, w
            vc.max_lag_s = max(vc.max_lag_s, self._estimate(w) - (t_s + vc.offset_s))
        self._base = None

    def forget_all_but(self, sysids: set[int]) -> None:
        """Keep only these vehicles' clocks (the ones the mission flies)."""
        self._vehicles = {s: vc for s, vc in self._vehicles.items() if s in sysids}
        self._base = None

    def mission_time(self, sysid: int, t_s: float) -> float:
        """Vehicle ``sysid``'s clock reading ``t_s`` on the mission's sim time (its offset
        added; unchanged for a vehicle not timed yet)."""
        vc = self._vehicles.get(sysid)
        return t_s if vc is None else t_s + vc.offset_s

    def _estimate(self, w: float) -> float:
        """The fleet's sim time at wall ``w`` (s since wall0), not yet clamped to ``_t``: the
        median over the vehicles heard within STALE_WALL_S (a dead one must not hold the
        mission's time back); with none, the last time handed out carried on at speedup.
        Worked out again at most every CACHE_WALL_S (or after a reading)."""
        base = self._base
        if base is not None and w - base[1] < CACHE_WALL_S:
            return base[0] + (w - base[1]) * self.speedup
        est = [vc.t_s + vc.offset_s + min(w - vc.wall_s, CARRY_WALL_S) * self.speedup
               for vc in self._vehicles.values() if w - vc.wall_s <= STALE_WALL_S]  # fmt: skip
        now = statistics.median(est) if est else self._t + (w - self._t_wall) * self.speedup
        self._base = (now, w)
        return now

    def now(self) -> float:
        """Mission sim seconds (the vehicles' clocks, see the class docstring)."""
        w = time.monotonic() - self._wall0
        t = self._estimate(w)
        if t > self._t:
            self._t, self._t_wall = t, w
        return self._t

    def wall(self) -> float:
        """Wall seconds since start (the base of the link timeouts)."""
        return time.monotonic() - self._wall0

    def elapsed_wall(self) -> float:
        """Wall seconds since start, in either clock (for reports only)."""
        return time.monotonic() - self._wall0

    async def sleep(self, sim_seconds: float) -> float:
        """Sleep until ``sim_seconds`` of sim time have passed by the vehicles' clocks;
        returns how many wall seconds later than planned the event loop woke from its last
        nap (the loop's own lateness, not the vehicles')."""
        deadline = self.now() + max(0.0, sim_seconds)
        late = 0.0
        while True:
            remaining = deadline - self.now()
            if remaining <= 1e-9:
                return late
            nap = max(remaining / self.speedup, MIN_NAP_WALL_S)
            wake = time.monotonic() + nap
            await asyncio.sleep(nap)
            late = max(0.0, time.monotonic() - wake)

    async def idle(self, sim_seconds: float) -> None:
        """Sleep at least ``sim_seconds`` of sim time, for a task whose timing decides
        nothing (live outputs); free-running the same as :meth:`sleep`."""
        await self.sleep(sim_seconds)

    async def wait_for(self, aw: Awaitable[T], timeout_wall_s: float) -> T:
        """``aw``'s result, or TimeoutError after ``timeout_wall_s`` of :meth:`wall` time."""
        return await asyncio.wait_for(aw, timeout_wall_s)

    async def pause(self, wall_s: float) -> None:
        """Sleep ``wall_s`` of :meth:`wall` time."""
        await asyncio.sleep(wall_s)

    async def to_thread(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` off the event loop, in a worker thread, while sim time goes on."""
        return await asyncio.to_thread(fn, *args)

    # -- what it measured --------------------------------------------------------------------
    def sim_wall_ratio(self) -> float | None:
        """Sim seconds per wall second measured since the first vehicle was heard (None
        before that), to 4 places."""
        if self._first is None:
            return None
        wall = self.elapsed_wall() - self._first[1]
        return round((self.now() - self._first[0]) / wall, 4) if wall > 0 else None

    def report(self) -> dict[str, Any]:
        """For summary.json ``clock``: how sim time was kept (the measured ratio is
        :meth:`sim_wall_ratio`)."""
        return {"lockstep": False, "speedup_asked": self.speedup}

    def vehicle_report(self, sysid: int) -> dict[str, Any] | None:
        """One vehicle's clock as measured: its own sim/wall ratio and the largest lag (sim
        s) behind the fleet's clock seen; None if it was never heard."""
        vc = self._vehicles.get(sysid)
        if vc is None:
            return None
        wall = vc.wall_s - vc.first_wall_s
        ratio = (vc.t_s - vc.first_t_s) / wall if wall > 0 else None
        return {"sim_wall_ratio": None if ratio is None else round(ratio, 4),
                "max_lag_s": round(vc.max_lag_s, 3)}  # fmt: skip


class LockstepClock(MissionClock):
    """Sim time set by the lockstep barrier (gcs/link/lockstep.py): ``now()`` is the
    ``until_s`` of the last round completed, sleepers wake in deadline order (then in the
    order they went to sleep) when a round reaches their deadline, and ``wall()`` is sim
    time, so no decision depends on wall time. ``barrier_report`` (set by the authority)
    adds the barrier's figures to :meth:`report`. ``open_waits`` counts the :meth:`wait_for`
    calls under way (something waits on a message, not only on the clock) and
    :meth:`next_wake_s` is the earliest deadline: the barrier may grant several steps at
    once only while nothing waits on a message, and never past that deadline. While
    :meth:`to_thread` computes, the barrier grants nothing (:meth:`computed`)."""

    lockstep = True

    def __init__(self) -> None:
        super().__init__(1.0)
        self.barrier_report: Callable[[], dict[str, Any]] | None = None
        self.open_waits = 0
        self._computing = 0  # to_thread calls under way
        self._computed: asyncio.Event | None = None  # set while none is (made on the loop)
        # (deadline, order, future, idle): idle ones (:meth:`idle`) set no deadline
        self._sleepers: list[tuple[float, int, asyncio.Future, bool]] = []
        self._order = itertools.count()

    def observe(self, sysid: int, t_s: float) -> None:
        """A vehicle's time_boot_ms: kept for the report; the barrier sets the time."""
        w = time.monotonic() - self._wall0
        if sysid not in self._vehicles:
            self._vehicles[sysid] = _VehicleClock(self._t - t_s, t_s, w, t_s, w)
            if self._first is None:
                self._first = (self._t, w)
        vc = self._vehicles[sysid]
        vc.t_s, vc.wall_s = t_s, w

    def mission_time(self, sysid: int, t_s: float) -> float:
        """In lockstep every vehicle's clock is the authority's: no offset."""
        return t_s

    def now(self) -> float:
        return self._t

    def wall(self) -> float:
        return self._t

    def set_time(self, t_s: float) -> None:
        """The barrier reached ``t_s`` (sleepers are woken by :meth:`wake_due`)."""
        self._t = max(self._t, t_s)

    def wake_due(self) -> None:
        """Wake every sleeper whose deadline has been reached."""
        while self._sleepers and self._sleepers[0][0] <= self._t + 1e-9:
            fut = heapq.heappop(self._sleepers)[2]
            if not fut.done():
                fut.set_result(None)

    def next_wake_s(self) -> float:
        """The earliest deadline of a sleeper or a timeout still waiting (sim s; inf: none);
        an :meth:`idle` task's is none: it wakes at the first round's end past it."""
        return min((t for t, _, fut, idle in self._sleepers if not idle and not fut.done()),
                   default=math.inf)  # fmt: skip

    def _timer(self, sim_seconds: float, idle: bool = False) -> asyncio.Future:
        fut = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self._t + sim_seconds, next(self._order), fut, idle))
        return fut

    async def sleep(self, sim_seconds: float) -> float:
        """Sleep ``sim_seconds`` of barrier time; returns 0.0 (nobody is late in lockstep)."""
        if sim_seconds <= 0.0:
            await asyncio.sleep(0)
        else:
            await self._timer(sim_seconds)
        return 0.0

    async def idle(self, sim_seconds: float) -> None:
        """Sleep until the end of the first round at or past ``sim_seconds`` from now: its
        deadline never ends a round early (see :meth:`next_wake_s`); with single-step
        rounds the same as :meth:`sleep`."""
        await self._timer(sim_seconds, idle=True)

    async def wait_for(self, aw: Awaitable[T], timeout_wall_s: float) -> T:
        """``aw``'s result, or TimeoutError after ``timeout_wall_s`` sim seconds."""
        task = asyncio.ensure_future(aw)
        timer = self._timer(timeout_wall_s)
        self.open_waits += 1
        try:
            await asyncio.wait((task, timer), return_when=asyncio.FIRST_COMPLETED)
        finally:
            self.open_waits -= 1
            timer.cancel()
            if not task.done():
                task.cancel()
        if not task.done() or task.cancelled():
            raise TimeoutError
        return task.result()

    async def pause(self, wall_s: float) -> None:
        await self.sleep(wall_s)

    async def to_thread(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` in a worker thread while sim time stands still: the barrier grants
        no round until it returns (:meth:`computed`), as it must for the run to repeat, and
        the event loop stays free meanwhile (a source fit takes 0.1-1 s)."""
        if self._computed is None:
            self._computed = asyncio.Event()
        self._computing += 1
        self._computed.clear()
        try:
            return await asyncio.to_thread(fn, *args)
        finally:
            self._computing -= 1
            if not self._computing:
                self._computed.set()

    @property
    def computing(self) -> bool:
        """A :meth:`to_thread` call is under way."""
        return self._computing > 0

    async def computed(self) -> None:
        """Until no :meth:`to_thread` call is under way."""
        if self._computing:
            await self._computed.wait()

    def sim_wall_ratio(self) -> float | None:
        wall = self.elapsed_wall() - (self._first[1] if self._first else 0.0)
        start = self._first[0] if self._first else 0.0
        return round((self._t - start) / wall, 4) if wall > 0 else None

    def report(self) -> dict[str, Any]:
        return {"lockstep": True, **(self.barrier_report() if self.barrier_report else {})}

    def vehicle_report(self, sysid: int) -> dict[str, Any] | None:
        """In lockstep no vehicle runs behind; its measured ratio is the fleet's."""
        if sysid not in self._vehicles:
            return None
        return {"sim_wall_ratio": self.sim_wall_ratio(), "max_lag_s": 0.0}
