"""The fleet bus: zenoh key expressions and their JSON payloads (DESIGN.md "Zenoh bus").

Every key lies under ``plumefleet/<fleet>/``; ``<fleet>`` is a name of letters, digits,
``_`` and ``-`` (``--fleet``, default ``default``). Every payload is one UTF-8 JSON object
with ``"version": 1``; a reader refuses a payload of another major version. Times ``t`` are
sim seconds: a vehicle's own clock for ``vehicle/...`` keys (the clock of its MAVLink
``time_boot_ms``, as in ``samples.csv``), the ground station's mission clock otherwise.
Positions are metres in the mission frame (NED about ``[origin]``), angles radians.
Numbers that are not finite are sent as ``null``.

=============================  =========================================================
key (under plumefleet/<fleet>/)  payload fields
=============================  =========================================================
``vehicle/<sysid>/state``      t, sysid, position_ned [n,e,d], velocity_ned [m/s],
                               attitude_rpy [roll, pitch, yaw], armed (bool), mode
                               (ArduCopter custom mode number), concentration (latest
                               reading or null), battery (percent or null); also
                               rotor_speeds (rad/s, one per rotor, may be empty) and
                               target_ned (the PSO's target for it)
``vehicle/<sysid>/samples``    sysid, t [..], position_ned [[n,e,d] ..], concentration [..]:
                               the readings of one PSO period, exactly the rows the
                               GCS writes to samples.csv
``mission/state``              iteration, t, gbest_position_ned, gbest_concentration,
                               spread_m, min_separation_m, status
``mission/summary``            the summary.json object (also answered as a queryable)
``mission/scenario``           source (file name or ``paper``), scenario (its sections as
                               a TOML-shaped object); published at the start and answered
                               as a queryable, so a late viewer can draw the plume
``events``                     t, text: one line of the mission's event log
``clock/grant``                the lockstep clock (``plumefleet run``'s default, ``gcs
                               --lockstep``; its authority is the ground station): seq
                               (1, 2, ...), from_s, until_s (fleet sim seconds: every
                               vehicle may step from from_s to until_s, no further),
                               step_s (until_s - from_s is a whole number of steps of
                               step_s), sent {"<sysid>": MAVLink messages the ground
                               station has sent that vehicle so far, on the vehicle's own
                               count}, members [sysids the barrier waits for]
``clock/ready/<sysid>``        a vehicle's answer: sysid, seq (of the grant it finished;
                               null before its first: "I am here"), t_s (its clock in fleet
                               sim seconds, null before its first grant), sent and
                               received (MAVLink messages it has sent and received since
                               boot), marks [its sent at the end of each step but the
                               last], linked (bool: it has a MAVLink peer to send to)
=============================  =========================================================

Lockstep, one round: the authority publishes a grant; each vehicle first reads its MAVLink
link until it has received ``sent[<sysid>]`` messages (the commands sent before the grant
are applied before it steps), steps its physics to ``until_s``, sends the telemetry due,
then publishes ``ready``. When every member is ready, the ground station reads its links
until it holds every message each vehicle said it sent, hands them to the mission in sysid
order, and its sim time becomes ``until_s``. A grant of several steps is played back step by
step: a vehicle notes its ``sent`` at each step's end (``marks``), and the ground station
hands over each step's messages at that step's end (gcs/link/lockstep.py). A vehicle joins
the barrier with its first ``ready`` and leaves it when silent for a wall-time timeout (it is
re-admitted when heard).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

__all__ = [
    "CONNECT_PREFIX",
    "DEFAULT_ENDPOINT",
    "ROOT",
    "VERSION",
    "BusMessage",
    "BusPayloadError",
    "check_fleet_name",
    "decode",
    "encode",
    "joiner_config",
    "key_for",
    "subscription_key",
]

ROOT = "plumefleet"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # where a ground station listens unless told
# ``--zenoh connect:tcp/HOST:PORT``: join the bus at that endpoint (a zenoh router's, e.g.
# ``plumefleet router``) and listen on nothing; the plain form has a ground station listen
CONNECT_PREFIX = "connect:"
VERSION = 1
_FLEET_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")

# kind -> (key under plumefleet/<fleet>/, fields a payload must carry)
_KINDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "vehicle": (
        "vehicle/{sysid}/state",
        (
            "t",
            "sysid",
            "position_ned",
            "velocity_ned",
            "attitude_rpy",
            "armed",
            "mode",
            "concentration",
            "battery",
        ),
    ),
    "samples": ("vehicle/{sysid}/samples", ("sysid", "t", "position_ned", "concentration")),
    "iteration": (
        "mission/state",
        (
            "iteration",
            "t",
            "gbest_position_ned",
            "gbest_concentration",
            "spread_m",
            "min_separation_m",
            "status",
        ),
    ),
    "summary": ("mission/summary", ("converged", "iterations")),
    "scenario": ("mission/scenario", ("source", "scenario")),
    "event": ("events", ("t", "text")),
    "grant": ("clock/grant", ("seq", "from_s", "until_s", "step_s", "sent", "members")),
    "ready": (
        "clock/ready/{sysid}",
        ("sysid", "seq", "t_s", "sent", "received", "marks", "linked"),
    ),
}
_KIND_OF_TEMPLATE = {template: kind for kind, (template, _) in _KINDS.items()}
_KEY_PATTERN = re.compile(
    rf"{ROOT}/(?P<fleet>[A-Za-z0-9_-]+)/(?:vehicle/(?P<sysid>\d+)/(?P<leaf>[a-z]+)"
    r"|clock/ready/(?P<ready>\d+)|(?P<rest>.+))"
)


class BusPayloadError(ValueError):
    """A key or payload on the bus that does not follow this module's schema."""


@dataclass(frozen=True, slots=True)
class BusMessage:
    """One decoded bus message: its kind (a key of the table above), fleet and payload."""

    kind: str
    fleet: str
    payload: dict[str, Any]


def check_fleet_name(name: str) -> str:
    """Return ``name`` if it can be a key chunk; raise ValueError saying why not."""
    if not _FLEET_NAME.fullmatch(name):
        raise ValueError(f"fleet name {name!r}: use 1-64 letters, digits, '_' or '-'")
    return name


def key_for(fleet: str, kind: str, sysid: int | None = None) -> str:
    """The key expression a message of ``kind`` is published under."""
    template = _KINDS[kind][0]
    return f"{ROOT}/{fleet}/" + template.format(sysid=sysid)


def subscription_key(fleet: str | None) -> str:
    """Everything of one fleet, or of every fleet when ``fleet`` is None."""
    return f"{ROOT}/{fleet or '*'}/**"


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def encode(kind: str, payload: dict[str, Any]) -> bytes:
    """The JSON bytes of a payload of ``kind``, with the version field and non-finite
    numbers as null; raises BusPayloadError if a required field is missing."""
    missing = [f for f in _KINDS[kind][1] if f not in payload]
    if missing:
        raise BusPayloadError(f"{kind} payload lacks {', '.join(missing)}")
    doc = {"version": VERSION, **payload}
    try:
        text = json.dumps(doc, allow_nan=False, separators=(",", ":"))
    except ValueError:  # a NaN or infinity somewhere (rare): send those as null
        text = json.dumps(_finite(doc), allow_nan=False, separators=(",", ":"))
    return text.encode("utf-8")


def decode(key: str, data: bytes) -> BusMessage:
    """Parse a message received under ``key``; raises BusPayloadError saying what is wrong."""
    match = _KEY_PATTERN.fullmatch(key)
    template = None
    if match is not None and match["ready"] is not None:
        template = "clock/ready/{sysid}"
    elif match is not None:
        template = f"vehicle/{{sysid}}/{match['leaf']}" if match["sysid"] else match["rest"]
    kind = _KIND_OF_TEMPLATE.get(template)
    if match is None or kind is None:
        raise BusPayloadError(f"{key}: not a plumefleet key")
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BusPayloadError(f"{key}: not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise BusPayloadError(f"{key}: payload must be a JSON object")
    version = doc.pop("version", None)
    if version != VERSION:
        raise BusPayloadError(f"{key}: payload version {version!r}, this reader knows {VERSION}")
    missing = [f for f in _KINDS[kind][1] if f not in doc]
    if missing:
        raise BusPayloadError(f"{key}: payload lacks {', '.join(missing)}")
    sysid = match["sysid"] or match["ready"]
    if sysid is not None and doc.get("sysid") != int(sysid):
        raise BusPayloadError(f"{key}: payload sysid {doc.get('sysid')!r} differs from the key")
    return BusMessage(kind, match["fleet"], doc)


# A zenoh session lasts this long without a word from its peer (zenoh's default: 10 s): a
# ground station stopped for half a minute (SIGSTOP, a laptop lid) finds its vehicles'
# sessions, and the lockstep clock's messages on them, where it left them. (A peer whose
# process ends closes its socket: that is seen at once, whatever the lease.)
LONG_LEASE = {"transport/link/tx/lease": "120000"}


def joiner_config(spec: str) -> dict[str, str]:
    """zenoh config entries (key: JSON5 value, for ``zenoh.Config.insert_json5``) for a
    process that joins the bus at ``--zenoh`` endpoint ``spec`` (``tcp/HOST:PORT``, or the
    same with CONNECT_PREFIX) as a zenoh client of the peer (or router) listening there: no
    listening socket of its own, no multicast scouting; what it publishes reaches every other
    client through that peer. A client cannot open while nothing listens there: retry. A
    vehicle's lockstep clock uses it (its zenoh import stays out of this module), and so does
    a ground station given ``connect:`` (a router between it and its vehicles: a router
    forwards between its clients, not between two peers that never meet)."""
    return {
        "mode": '"client"',
        "scouting/multicast/enabled": "false",
        "listen/endpoints": "[]",
        "connect/endpoints": json.dumps([spec.removeprefix(CONNECT_PREFIX)]),
        **LONG_LEASE,
    }
