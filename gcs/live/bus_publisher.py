"""The ground station's side of the fleet bus: mission events out on zenoh.

The mission calls :meth:`BusPublisher.listener` from its loop; that only rate-limits and
queues (bounded; a full queue drops the newest message and counts it). A thread of its own
encodes and puts each message with ``CongestionControl.DROP``, so a slow or absent
subscriber never blocks or slows the PSO loop; a key nobody subscribes to is not even
encoded. ``mission/summary`` and ``mission/scenario``
are also queryables answering with the latest payload (keys in protocol/bus.py).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

import zenoh

from protocol.bus import encode, key_for

__all__ = ["BusPublisher"]

log = logging.getLogger("plumefleet.bus")

_LATEST = ("summary", "scenario")  # kinds also answered as queryables


class BusPublisher:
    """Publishes one fleet's mission events on an open zenoh session.

    Parameters
    ----------
    session : an open session (gcs.live.zenoh_session.open_session); closed by :meth:`close`.
    fleet : the ``<fleet>`` key chunk.
    state_rate_hz : at most this many ``vehicle/<sysid>/state`` messages per vehicle and
        sim second (the mission emits them at its guard rate).
    queue_size : messages waiting for the publishing thread before new ones are dropped.
    """

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        state_rate_hz: float = 10.0,
        queue_size: int = 4096,
        poll_s: float = 0.1,
    ) -> None:
        self.session = session
        self.fleet = fleet
        self.min_state_dt = 1.0 / state_rate_hz
        self.poll_s = poll_s
        self.dropped = 0
        self.published = 0
        self.unheard = 0
        self.thread_cpu_s = 0.0  # CPU the publishing thread has used
        self._last_state_t: dict[int, float] = {}
        self.queue_size = queue_size
        self._pending: deque[tuple[str, dict[str, Any]]] = deque()
        self._closing = threading.Event()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._latest: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self._summary_wall: float | None = None
        self._queryables = [
            session.declare_queryable(key_for(fleet, kind), self._answerer(kind))
            for kind in _LATEST
        ]
        self._thread = threading.Thread(target=self._publish_loop, name="zenoh-bus", daemon=True)
        self._thread.start()

    # -- called from the mission loop: never blocks ------------------------------------------
    def listener(self, kind: str, payload: dict[str, Any]) -> None:
        """A Mission listener: queue ``payload`` of ``kind`` for publishing."""
        if kind == "vehicle":
            sysid, t = payload["sysid"], payload["t"]
            if t - self._last_state_t.get(sysid, -float("inf")) < self.min_state_dt - 1e-9:
                return
            self._last_state_t[sysid] = t
        if len(self._pending) >= self.queue_size:
            self.dropped += 1
            return
        self._pending.append((kind, payload))  # deque.append is atomic: no lock, no wake-up

    # -- the publishing thread -------------------------------------------------------------
    def _publish_loop(self) -> None:
        """Every ``poll_s``, publish whatever waits (polling costs the mission loop nothing:
        it never signals this thread)."""
        while True:
            closing = self._closing.is_set()
            while self._pending:
                self._publish(*self._pending.popleft())
            self.thread_cpu_s = time.thread_time()
            if closing:
                return
            time.sleep(self.poll_s)

    def _publish(self, kind: str, payload: dict[str, Any]) -> None:
        sysid = payload.get("sysid") if kind in ("vehicle", "samples") else None
        key = key_for(self.fleet, kind, sysid)
        try:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.DROP
                )
            if kind not in _LATEST and not pub.matching_status.matching:
                self.unheard += 1  # nobody subscribes to it: not even encoded
                return
            data = encode(kind, payload)
            if kind in _LATEST:
                with self._lock:
                    self._latest[kind] = data
            if kind == "summary" and pub.matching_status.matching:
                self._summary_wall = time.monotonic()  # someone listens: answer it a while
            pub.put(data)
            self.published += 1
        except Exception:  # the bus must never take the mission down
            log.exception("cannot publish %s", key)

    def _answerer(self, kind: str):
        def answer(query: zenoh.Query) -> None:
            with self._lock:
                data = self._latest.get(kind)
            if data is not None:
                query.reply(key_for(self.fleet, kind), data)

        return answer

    def close(self, timeout_s: float = 5.0, linger_s: float = 1.0) -> None:
        """Publish what is queued (up to ``timeout_s``), answer summary queries for
        ``linger_s`` after the summary went out when a subscriber heard it (one that hears
        the summary may ask for it next; with nobody listening, the run ends at once), then
        close the session."""
        self._closing.set()
        self._thread.join(timeout_s)
        if self._summary_wall is not None:
            time.sleep(max(0.0, self._summary_wall + linger_s - time.monotonic()))
        if self.dropped:
            log.warning("bus: %d messages dropped (queue full)", self.dropped)
        for q in self._queryables:
            q.undeclare()
        for p in self._publishers.values():
            p.undeclare()
        self.session.close()
