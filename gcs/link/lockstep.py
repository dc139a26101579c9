"""The lockstep clock's authority, hosted by the ground station (``plumefleet run``'s
default, ``plumefleet gcs --lockstep``).

One clock for the whole fleet: the authority grants every vehicle the next ``step_s`` of sim
time on ``plumefleet/<fleet>/clock/grant``, waits until each member of the barrier has
answered on ``clock/ready/<sysid>`` (payloads: protocol/bus.py), then until the ground
station holds every MAVLink message each said it sent, hands those messages to the fleet in
sysid order (each vehicle's in the order they came), sets the mission's sim time to the
round's end (gcs/link/clock.py LockstepClock), wakes what is due, lets the mission run until
nothing is runnable (gcs/link/event_loop.py counts what the loop was asked to run), and
grants the next round. So no vehicle runs ahead, the fleet goes as fast as its slowest member
(``--speedup max``) or at the pace asked for, and what the mission sees and sends depends on
nothing but the messages, never on wall time.

A round is one ``step_s`` while the mission waits on a message (an acknowledgement, a
parameter; LockstepClock.open_waits) or has not chosen its vehicles yet; otherwise it is
several steps at once, up to the mission's next deadline (LockstepClock.next_wake_s; at most
MERGE_MAX_S): nothing the mission does can happen earlier, so the round is played back as
if it had been those single steps: each vehicle reports how many messages it had sent at
the end of every step (``marks``), and the ground station hands them over step by step,
its sim time at each step's end. A merged round gives the same run as single steps, byte
for byte, in a fraction of the barriers (``rounds`` in the report, against sim time /
``step_s`` single steps).

While the fleet arrives (before round 1) it waits for the vehicles it expects to say they
are here and can be reached (``linked``), heart-beating to vehicles that wait to be talked
to; a vehicle heard later joins at the next round. A member silent for DROP_AFTER_WALL_S
(wall) is dropped from the barrier (the mission then sees its heartbeats stop in sim time
and judges it lost) and re-admitted when it answers again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from gcs.link.event_loop import CountingEventLoop
from protocol.bus import BusPayloadError, decode, encode, key_for

if TYPE_CHECKING:
    import zenoh

    from gcs.link.clock import LockstepClock
    from gcs.link.fleet import Fleet

__all__ = ["DEFAULT_STEP_S", "LockstepAuthority", "LockstepSettings"]

log = logging.getLogger("plumefleet.gcs")

DEFAULT_STEP_S = 0.02  # sim s per round: 10 of the vehicle's 500 Hz controller periods
GATHER_TIMEOUT_WALL_S = 60.0  # the most round 1 waits for the expected vehicles
WAKE_EVERY_WALL_S = 0.25  # while gathering: heartbeats to vehicles that wait (Fleet.wake)
DROP_AFTER_WALL_S = 5.0  # a member silent this long leaves the barrier (generous: a busy
#                          machine may starve a process for a second or two)
DRAIN_TIMEOUT_WALL_S = 0.5  # no message came for this long while some are due: those are lost
HELD_WALL_S = 0.25  # a wait that woke this much late: the ground station itself was held
MERGE_MAX_S = 1.0  # the most sim seconds one round grants while nothing waits on a message
MAX_SETTLE_PASSES = 10_000  # event-loop passes the mission may take after a round


@dataclass(frozen=True)
class LockstepSettings:
    """What lockstep sets up: the open zenoh session (the bus's, or the clock's own), the
    fleet name, sim seconds per round, the pace (``--speedup``; ``math.inf`` for ``max``)
    and the monotonic wall time sim time 0 is paced from (None: the first round's end;
    ``plumefleet run`` gives the moment it started its vehicles, so that, as with vehicles
    whose own clocks start when they boot, the ground station's start-up counts against the
    pace: the first rounds catch it up at full speed)."""

    session: zenoh.Session
    fleet: str
    step_s: float = DEFAULT_STEP_S
    pace: float = math.inf
    paced_from_wall: float | None = None


@dataclass
class _Member:
    """A vehicle in the barrier: ``base`` maps its count of messages sent onto ours of
    messages received from it (non-zero after it restarted or lost messages)."""

    base: int


@dataclass
class _Stats:
    rounds: int = 0  # grants (a merged round is several steps of step_s)
    early_wakes: int = 0  # a merged round's message woke the mission before its end
    skew_max_s: float = 0.0  # the largest spread of the members' clocks at a barrier
    joins: int = 0
    drops: int = 0
    lost_messages: int = 0  # said sent by a vehicle, never received
    round_wall_s: list[float] = field(default_factory=list)


class LockstepAuthority:
    """Run the fleet's clock (see the module docstring).

    Parameters
    ----------
    settings : session, fleet name, round length, pace.
    clock : the mission's clock; the authority sets its time.
    fleet : the vehicles' links; the authority holds their incoming messages and counts
        what the ground station sends them.
    expected : how many vehicles round 1 waits for.
    on_event : called with a line of text for the mission's event log.
    """

    def __init__(
        self,
        settings: LockstepSettings,
        clock: LockstepClock,
        fleet: Fleet,
        expected: int,
        on_event: Callable[[str], None] = log.info,
    ) -> None:
        self.settings = settings
        self.clock = clock
        self.fleet = fleet
        self.expected = expected
        self.on_event = on_event
        self.members: dict[int, _Member] = {}
        self.stats = _Stats()
        self._readies: dict[int, dict[str, Any]] = {}  # the latest "ready" of each sysid
        self._held: defaultdict[int, deque] = defaultdict(deque)  # sysid: (msg, addr, transport)
        self._received: Counter[int] = Counter()  # messages held so far, by sysid
        self._delivered: Counter[int] = Counter()
        self._changed = asyncio.Event()
        self._seq = 0
        self._sent_base: dict[int, int] = {}  # sysid: sent to it that it never received
        self._sent_at_grant: dict[Any, Counter] = {}  # transport: its sent_to at the last grant
        self._paced_from = settings.paced_from_wall  # wall (monotonic): pacing's origin
        self._task: asyncio.Task | None = None
        self._loop: CountingEventLoop | None = None
        self._subscriber: Any = None
        self._publisher: Any = None

    # -- wiring ------------------------------------------------------------------------------
    def start(self) -> None:
        """Hold the fleet's messages, subscribe to the answers, run the rounds (a task).
        The running loop must be a CountingEventLoop (gcs.link.event_loop.run): the rounds
        read its count to know when the mission has nothing left to run."""
        loop = asyncio.get_running_loop()
        if not isinstance(loop, CountingEventLoop):
            raise TypeError("the lockstep clock runs on gcs.link.event_loop.run's event loop")
        self._loop = loop
        self.fleet.inbox = self._hold
        fleet = self.settings.fleet

        def on_ready(sample: Any) -> None:  # zenoh's thread
            try:
                payload = decode(str(sample.key_expr), sample.payload.to_bytes()).payload
            except BusPayloadError as exc:
                log.warning("lockstep: answer skipped: %s", exc)
                return
            loop.call_soon_threadsafe(self._on_ready, payload)

        session = self.settings.session
        self._subscriber = session.declare_subscriber(key_for(fleet, "ready", "*"), on_ready)
        self._publisher = session.declare_publisher(key_for(fleet, "grant"))
        self.clock.barrier_report = self.report
        self._task = loop.create_task(self._run())
        self._task.add_done_callback(self._ended)

    def _ended(self, task: asyncio.Task) -> None:
        if not task.cancelled() and task.exception() is not None:
            log.error("lockstep clock stopped", exc_info=task.exception())
            self.on_event(f"lockstep clock stopped: {task.exception()!r}")

    def close(self) -> None:
        """Stop granting; messages flow to the fleet directly again."""
        if self._task is not None:
            self._task.cancel()
        self.fleet.inbox = None
        for entity in (self._subscriber, self._publisher):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception as exc:  # the session may already be closing
                    log.debug("lockstep: undeclare: %s", exc)
        self._subscriber = self._publisher = None

    def report(self) -> dict[str, Any]:
        """What the barrier measured (``round_wall_ms`` is wall-clock; the rest repeats)."""
        s = self.stats
        walls = sorted(s.round_wall_s)
        return {
            "step_s": self.settings.step_s,
            "rounds": s.rounds,
            "early_wakes": s.early_wakes,
            "skew_max_s": s.skew_max_s,
            "joins": s.joins,
            "drops": s.drops,
            "lost_messages": s.lost_messages,
            "round_wall_ms": {
                "median": round(1000 * walls[len(walls) // 2], 3),
                "max": round(1000 * walls[-1], 3),
            } if walls else None,
        }  # fmt: skip

    # -- messages in -------------------------------------------------------------------------
    def _hold(self, msg: Any, addr: Any, transport: Any) -> None:
        sysid = msg.get_srcSystem()
        self._held[sysid].append((msg, addr, transport))
        self._received[sysid] += 1
        self._changed.set()

    def _on_ready(self, payload: dict[str, Any]) -> None:
        marks = payload["marks"]
        if not (isinstance(marks, list) and all(isinstance(m, int) for m in marks)):
            log.warning("lockstep: answer of vehicle %s skipped: marks %r", payload["sysid"],
                        marks)  # fmt: skip
            return
        self._readies[int(payload["sysid"])] = payload
        self._changed.set()

    async def _changes(self, timeout_s: float) -> float:
        """Wait for a message or an answer (or ``timeout_s`` wall seconds); returns how much
        later than that the loop woke (wall s): time the ground station itself was held
        (SIGSTOP, a starved machine), for which no vehicle's silence counts."""
        self._changed.clear()
        timeout_s = max(0.0, timeout_s)
        start = time.monotonic()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), timeout_s)
        return max(0.0, time.monotonic() - start - timeout_s)

    def _sent_to(self, sysid: int) -> int | None:
        """MAVLink messages the ground station has sent vehicle ``sysid`` that it can have
        received, on the vehicle's own count (None: not known yet; it then takes what is
        waiting). The first time a member's address is known, what had been sent to that
        address by the last grant but not received by the vehicle's answer to it (heartbeats
        sent before its socket was open) is taken off for good."""
        v = self.fleet.vehicles.get(sysid)
        if v is None:
            return None
        if sysid not in self._sent_base:
            ready = self._readies.get(sysid, {})
            if ready.get("seq") != self._seq or v.transport not in self._sent_at_grant:
                return None
            sent = self._sent_at_grant[v.transport][v.address]
            self._sent_base[sysid] = max(0, sent - int(ready["received"]))
        return v.transport.sent_to[v.address] - self._sent_base[sysid]

    # -- the rounds --------------------------------------------------------------------------
    async def _run(self) -> None:
        await self._gather()
        while True:
            await self._round()

    async def _gather(self) -> None:
        end = time.monotonic() + GATHER_TIMEOUT_WALL_S
        next_wake = 0.0
        while True:
            now = time.monotonic()
            linked = [s for s, r in self._readies.items() if r["linked"]]
            if len(linked) >= self.expected or now > end:
                break
            if now >= next_wake:
                self.fleet.wake()
                next_wake = now + WAKE_EVERY_WALL_S
            await self._changes(min(next_wake, end) - now)
        self._admit()

    def _admit(self) -> None:
        """Every vehicle that answered but is not a member joins the barrier."""
        for sysid in sorted(self._readies):
            if sysid not in self.members:
                sent = int(self._readies[sysid]["sent"])
                self.members[sysid] = _Member(self._received[sysid] - sent)
                self._sent_base.pop(sysid, None)  # a restarted vehicle counts from 0 again
                self.stats.joins += 1
                if self._seq > 0:
                    self.on_event(f"lockstep: vehicle {sysid} joins the barrier")

    async def _round(self) -> None:
        start = time.monotonic()
        self._seq += 1
        seq = self._seq
        from_s = self.clock.now()
        ends = self._step_ends(from_s)
        members = sorted(self.members)
        sent = {str(s): n for s in members if (n := self._sent_to(s)) is not None}
        if len(sent) < len(members):  # some addresses are not known yet (see _sent_to)
            self._sent_at_grant = {t: Counter(t.sent_to) for t in self.fleet.transports}
        self._publisher.put(encode("grant", {"seq": seq, "from_s": from_s, "until_s": ends[-1],
                                             "step_s": self.settings.step_s, "sent": sent,
                                             "members": members}))  # fmt: skip
        await self._wait_ready(seq, members)
        await self._drain()
        await self._deliver(ends)
        await self._settle()
        self.stats.rounds += 1
        self.stats.round_wall_s.append(time.monotonic() - start)
        self._admit()
        await self._pace(ends[-1])

    def _step_ends(self, from_s: float) -> list[float]:
        """The ends of the steps the next round grants (sim s, to 9 places): one step while
        the mission waits on a message or has not chosen its vehicles; else steps up to the
        first end at or past the next deadline (where LockstepClock.wake_due would wake it
        after single steps), at most MERGE_MAX_S."""
        step = self.settings.step_s
        ends = [round(from_s + step, 9)]
        if self.clock.open_waits or self.fleet.members is None:
            return ends
        limit = min(self.clock.next_wake_s(), from_s + MERGE_MAX_S) - 1e-9
        while ends[-1] < limit:
            ends.append(round(ends[-1] + step, 9))
        return ends

    async def _wait_ready(self, seq: int, members: list[int]) -> None:
        """Until every member has answered ``seq``; drop those silent DROP_AFTER_WALL_S (of
        wall time the ground station was awake: stopped 30 s itself, it drops no one)."""
        deadline = time.monotonic() + DROP_AFTER_WALL_S
        while True:
            waiting = [s for s in members if self._readies.get(s, {}).get("seq") != seq]
            if not waiting:
                break
            if time.monotonic() > deadline:
                for sysid in waiting:
                    del self.members[sysid]
                    self._readies.pop(sysid, None)
                    self.stats.drops += 1
                    self.on_event(f"lockstep: vehicle {sysid} silent for {DROP_AFTER_WALL_S:g} "
                                  "wall s; left out of the barrier")  # fmt: skip
                break
            if await self._changes(deadline - time.monotonic()) > HELD_WALL_S:
                deadline = time.monotonic() + DROP_AFTER_WALL_S  # silence counts from now
        times = [self._readies[s]["t_s"] for s in members if s in self.members]
        if times:
            self.stats.skew_max_s = max(self.stats.skew_max_s, max(times) - min(times))

    def _due(self, sysid: int, step: int | None = None) -> int:
        """Messages of member ``sysid`` we should hold by now (its answer's count), or by the
        end of the round's step ``step`` (0, 1, ...; its ``marks``; the last step: ``sent``)."""
        ready = self._readies[sysid]
        marks = ready["marks"]
        sent = marks[step] if step is not None and step < len(marks) else ready["sent"]
        return self.members[sysid].base + int(sent)

    async def _drain(self) -> None:
        """Until every message each member said it sent is held; those missing when none
        has come for DRAIN_TIMEOUT_WALL_S are written off as lost on the way. (A starved
        ground station reads its sockets late, not never: any message held since the last
        look restarts the timeout.)"""
        deadline = time.monotonic() + DRAIN_TIMEOUT_WALL_S
        held = self._received.total()
        while True:
            short = {s: self._due(s) - self._received[s] for s in self.members
                     if self._due(s) > self._received[s]}  # fmt: skip
            if not short:
                return
            if self._received.total() != held:
                held = self._received.total()
                deadline = time.monotonic() + DRAIN_TIMEOUT_WALL_S
            elif time.monotonic() > deadline:
                for sysid, missing in short.items():
                    self.members[sysid].base -= missing
                    self.stats.lost_messages += missing
                    log.warning("lockstep: %d message(s) from vehicle %d never came", missing,
                                sysid)  # fmt: skip
                return
            if await self._changes(deadline - time.monotonic()) > HELD_WALL_S:
                deadline = time.monotonic() + DRAIN_TIMEOUT_WALL_S  # it reads from now on

    async def _deliver(self, ends: list[float]) -> None:
        """The round is over: step by step, sim time becomes the step's end and the
        messages sent in that step go to the fleet (in sysid order; a member's up to its
        mark, everything else held with the last step), then the clock's sleepers due
        wake. Nothing should wake before the last step (see _step_ends); if something does,
        it runs at its step's end, and if it sends or sets a deadline within the round (which
        single steps would have played out differently) that counts in ``early_wakes``."""
        last = len(ends) - 1
        for step, t_s in enumerate(ends):
            self.clock.set_time(t_s)
            scheduled = self._loop.scheduled
            for sysid in sorted(self._held):
                queue = self._held[sysid]
                n = len(queue)
                if sysid in self.members:
                    n = min(n, self._due(sysid, step) - self._delivered[sysid])
                elif step < last:
                    continue
                for _ in range(n):
                    msg, addr, transport = queue.popleft()
                    self._delivered[sysid] += 1
                    try:
                        self.fleet.deliver(msg, addr, transport)
                    except Exception:  # one bad message must not stop the clock
                        log.exception("lockstep: vehicle %d: %s not handled", sysid,
                                      msg.get_type())  # fmt: skip
            if step < last and self._loop.scheduled != scheduled:  # did a message wake it?
                sent = self._sent_total()
                await self._settle()
                if self._sent_total() != sent or self.clock.next_wake_s() < ends[-1] - 1e-9:
                    self.stats.early_wakes += 1
        self.clock.wake_due()

    def _sent_total(self) -> int:
        """MAVLink messages the ground station has sent on all its links."""
        return sum(t.sent_to.total() for t in self.fleet.transports)

    async def _settle(self) -> None:
        """Let the mission run until it has nothing left to run (only then is everything
        it sends for this round sent): until a pass of the event loop in which nothing but
        this task's own yield was scheduled (gcs/link/event_loop.py; every callback that was
        ready ran before that yield came round), at most MAX_SETTLE_PASSES passes, and no
        computation of the mission's is under way in a thread (LockstepClock.to_thread:
        sim time stands still until it returns, and then the mission runs on)."""
        loop = self._loop
        while True:
            for _ in range(MAX_SETTLE_PASSES):
                before = loop.scheduled
                await asyncio.sleep(0)  # one call_soon: this task's next step
                if loop.scheduled - before <= 1:
                    break
            if not self.clock.computing:
                return
            await self.clock.computed()

    async def _pace(self, until_s: float) -> None:
        """``--speedup K``: no faster than K sim seconds per wall second since the pace's
        origin (LockstepSettings.paced_from_wall, else the first round's end)."""
        pace = self.settings.pace
        if not math.isfinite(pace):
            return
        now = time.monotonic()
        if self._paced_from is None:
            self._paced_from = now
        ahead = self._paced_from + until_s / pace - now
        if ahead > 0.0:
            await asyncio.sleep(ahead)
