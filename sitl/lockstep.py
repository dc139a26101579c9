"""A vehicle's side of the lockstep clock (``plumefleet sitl --lockstep``), over zenoh.

The vehicle subscribes to ``plumefleet/<fleet>/clock/grant`` and answers on
``clock/ready/<sysid>`` (payloads: protocol/bus.py). Only this module imports zenoh, and only
a vehicle started with ``--lockstep`` imports this module, so a free-running vehicle starts
without it. zenoh delivers grants on its own threads; the vehicle's loop takes the newest one
with :meth:`LockstepClient.next_grant` (a vehicle that was stopped for a while skips the
grants it slept through and steps straight to the newest).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from protocol.bus import BusPayloadError, decode, encode, joiner_config, key_for

__all__ = ["Grant", "LockstepClient", "LockstepError"]

log = logging.getLogger("plumefleet.sitl")

OPEN_RETRY_S = 0.5  # wall s between tries to reach the ground station's bus
MAX_STEPS_PER_GRANT = 100_000  # a grant of more (or fewer than 1) steps is skipped as bad


class LockstepError(RuntimeError):
    """The lockstep clock's bus cannot be configured or opened (one line)."""


@dataclass(frozen=True, slots=True)
class Grant:
    """One round: step from ``from_s`` to ``until_s`` (fleet sim seconds), a whole number
    of steps of ``step_s``, after receiving ``sent`` MAVLink messages from the ground station
    (None: it does not know us yet)."""

    seq: int
    from_s: float
    until_s: float
    step_s: float
    sent: int | None


def _config(spec: str) -> zenoh.Config:
    """``--zenoh`` for a vehicle: an endpoint it joins (protocol/bus.py joiner_config), or a user's
    config file (e.g. a router's address on another host)."""
    if spec.endswith((".json5", ".json")):
        if not Path(spec).is_file():
            raise LockstepError(f"--zenoh {spec}: no such config file")
        try:
            return zenoh.Config.from_file(spec)
        except zenoh.ZError as exc:
            raise LockstepError(f"{spec}: not a valid zenoh config: {exc}") from None
    conf = zenoh.Config()
    try:
        for key, value in joiner_config(spec).items():
            conf.insert_json5(key, value)
    except zenoh.ZError as exc:
        raise LockstepError(f"--zenoh {spec}: {exc}") from None
    return conf


def _open(spec: str) -> zenoh.Session:
    """The session, waiting (OPEN_RETRY_S between tries) while nothing listens at ``spec``
    yet: a vehicle may start before its ground station."""
    conf = _config(spec)
    waiting = False
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if "Unable to connect" not in str(exc):
                raise LockstepError(f"zenoh cannot open the lockstep bus ({spec}): {exc}") from None
            if not waiting:
                log.info("waiting for the lockstep clock's bus at %s", spec)
                waiting = True
            time.sleep(OPEN_RETRY_S)


class LockstepClient:
    """The grants for vehicle ``sysid`` of fleet ``fleet`` and its answers.

    Parameters
    ----------
    spec : ``tcp/HOST:PORT`` (the ground station's bus endpoint) or a zenoh config file.
    fleet : the bus's fleet name (``plumefleet/<fleet>/...``).
    sysid : the vehicle's MAVLink system id.
    """

    def __init__(self, spec: str, fleet: str, sysid: int) -> None:
        self.sysid = sysid
        self.session = _open(spec)
        self._latest: Grant | None = None
        self._seen = -1  # the newest grant seq handed out
        self._arrived = threading.Event()
        self._lock = threading.Lock()
        self._subscriber = self.session.declare_subscriber(key_for(fleet, "grant"), self._on_grant)
        self._publisher = self.session.declare_publisher(key_for(fleet, "ready", sysid))

    def _on_grant(self, sample: zenoh.Sample) -> None:
        """zenoh's thread: keep the newest grant."""
        try:
            doc = decode(str(sample.key_expr), sample.payload.to_bytes()).payload
            sent = doc["sent"].get(str(self.sysid))
            grant = Grant(int(doc["seq"]), float(doc["from_s"]), float(doc["until_s"]),
                          float(doc["step_s"]), None if sent is None else int(sent))  # fmt: skip
            steps = (grant.until_s - grant.from_s) / grant.step_s if grant.step_s > 0.0 else 0.0
            if not 1 <= round(steps) <= MAX_STEPS_PER_GRANT:
                raise ValueError(f"{steps:g} steps of {grant.step_s:g} s")
        except (BusPayloadError, AttributeError, KeyError, TypeError, ValueError) as exc:
            log.warning("sysid %d: lockstep grant skipped: %s", self.sysid, exc)
            return
        with self._lock:
            self._latest = grant
        self._arrived.set()

    def next_grant(self, timeout_s: float) -> Grant | None:
        """The newest grant not handed out yet, waiting up to ``timeout_s`` wall seconds;
        None when none came."""
        if not self._arrived.wait(timeout_s):
            return None
        with self._lock:
            self._arrived.clear()
            grant, self._latest = self._latest, None
        if grant is None or grant.seq == self._seen:
            return None
        self._seen = grant.seq
        return grant

    def ready(
        self,
        seq: int | None,
        t_s: float | None,
        sent: int,
        received: int,
        linked: bool,
        marks: list[int] | None = None,
    ) -> None:
        """Publish "done with grant ``seq``" (None: "here, waiting for a first grant");
        ``marks``: messages sent by the end of each of the grant's steps but the last."""
        payload = {"sysid": self.sysid, "seq": seq, "t_s": t_s, "sent": sent,
                   "received": received, "marks": marks or [], "linked": linked}  # fmt: skip
        self._publisher.put(encode("ready", payload))

    def close(self) -> None:
        try:
            self._subscriber.undeclare()
            self._publisher.undeclare()
            self.session.close()
        except zenoh.ZError as exc:  # closing at exit: nothing left to do about it
            log.debug("lockstep bus close: %s", exc)
