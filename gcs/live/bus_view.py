"""``plumefleet view``: the fleet bus turned into the same Rerun stream the GCS makes.

It connects to a ground station's bus (``--zenoh``, retrying until it is there), asks the
``mission/scenario`` queryable for the scenario, again every second until one answers (a view
started before the ground station, or late, still draws the plume),
decodes every message with protocol/bus.py (a malformed one is counted and skipped, never
fatal), and feeds gcs/live/rerun_logger.py. It follows one fleet (``--fleet``, else the first
one heard) and ends after that mission's summary, or on Ctrl-C; ``recording.rrd`` in
``--out`` is complete either way.
"""

from __future__ import annotations

import logging
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh

from gcs.live.rerun_output import RerunMode, resolve_mode
from gcs.live.zenoh_session import open_session
from protocol.bus import BusPayloadError, decode, key_for, subscription_key

__all__ = ["BusFollower", "view"]

log = logging.getLogger("plumefleet.view")


class BusFollower:
    """Decodes bus samples of one fleet into ``[(kind, payload)]`` lists on a queue (the
    form gcs.live.rerun_process.log_batches takes); a ``None`` follows the summary."""

    def __init__(self, fleet: str | None) -> None:
        self.fleet = fleet
        self.events: queue.Queue = queue.Queue()
        self.received = 0
        self.rejected = 0
        self.summary: dict | None = None
        self.has_scenario = threading.Event()

    def on_message(self, key: str, data: bytes) -> None:
        """A zenoh callback: decode and queue (called on zenoh's threads)."""
        try:
            msg = decode(key, data)
        except BusPayloadError as exc:
            self.rejected += 1
            if self.rejected <= 5:
                log.warning("bus message skipped: %s", exc)
            return
        if self.fleet is None:
            self.fleet = msg.fleet
        if msg.fleet != self.fleet or self.summary is not None:
            return
        if msg.kind == "scenario":
            if self.has_scenario.is_set():
                return  # both the queryable and the publisher may bring it
            self.has_scenario.set()
        self.received += 1
        self.events.put([(msg.kind, msg.payload)])
        if msg.kind == "iteration":
            p = msg.payload
            print(f"view: iteration {p['iteration']}  t {_number(p['t'], '.1f')} s  best "
                  f"{_number(p['gbest_concentration'], '.6e')}  spread "
                  f"{_number(p['spread_m'], '.2f')} m  [{p['status']}]",
                  file=sys.stderr, flush=True)  # fmt: skip
        if msg.kind == "summary":
            self.summary = msg.payload
            self.events.put(None)


def _ask_for_scenario(session, follower: BusFollower, every_s: float = 1.0) -> None:
    """Query ``mission/scenario`` until it is answered (or the mission's summary came):
    the ground station may not be on the bus yet, or may be busy."""
    while not follower.has_scenario.is_set() and follower.summary is None:
        key = key_for(follower.fleet or "*", "scenario")
        try:
            for reply in session.get(key, timeout=2.0):
                if reply.ok is not None:
                    follower.on_message(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
        except zenoh.ZError as exc:  # the session closed at the end of the view
            log.debug("scenario query failed: %s", exc)
            return
        follower.has_scenario.wait(every_s)


def _number(value: object, spec: str) -> str:
    """``value`` formatted by ``spec`` when it is a number, else as it came."""
    return format(value, spec) if isinstance(value, int | float) else repr(value)


def view(zenoh_spec: str, fleet: str | None, rerun: RerunMode, out_dir: Path) -> int:
    """Follow the bus into Rerun until the mission's summary; returns the exit code.
    Raises gcs.live.zenoh_session.BusError or gcs.live.rerun_output.RerunModeError."""
    from gcs.live.rerun_process import record_batches

    follower = BusFollower(fleet)
    session = open_session(zenoh_spec, "connect")
    try:
        sub = session.declare_subscriber(
            subscription_key(fleet),
            lambda s: follower.on_message(str(s.key_expr), s.payload.to_bytes()),
        )
        threading.Thread(target=_ask_for_scenario, args=(session, follower), daemon=True,
                         name="scenario query").start()  # fmt: skip
        out_dir.mkdir(parents=True, exist_ok=True)
        rrd = out_dir / "recording.rrd"
        mode = resolve_mode(rerun)
        print(f"-- view: following {subscription_key(fleet)} via {zenoh_spec}; "
              f"recording to {rrd}", file=sys.stderr)  # fmt: skip
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            record_batches(mode, rrd, f"view {time.strftime('%H:%M:%S')}",
                           iter(follower.events.get, None))  # fmt: skip
        except KeyboardInterrupt:
            print("-- view: interrupted", file=sys.stderr)
        sub.undeclare()
    finally:
        session.close()
    s = follower.summary
    print(f"view: {follower.received} messages, {follower.rejected} rejected; "
          + (f"mission converged: {s['converged']}" if s else "no summary")
          + f" -> {out_dir / 'recording.rrd'}")  # fmt: skip
    return 0


def _interrupt(*_args: object) -> None:
    raise KeyboardInterrupt
