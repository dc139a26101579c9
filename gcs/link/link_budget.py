"""The telemetry budget: stream rates sized to the bit rate of the link the vehicles share.

A serial link (a flight controller on USB, or a SiK radio carrying several vehicles) moves
``baud / 10`` bytes per second (8N1: 10 bits on the wire per byte). SiK radios are
half-duplex, so what the vehicles send and what the ground station sends share that one
rate. The plan keeps ``headroom`` of it free (commands, acknowledgements, status texts and
the parameter reads are not planned) and fits, in this order:

1. everything at the rates the mission asks for;
2. optional streams scaled down together, to off;
3. needed streams scaled down together, to their floors;
4. the guard's target sending (SET_POSITION_TARGET_LOCAL_NED) scaled down, to its floor.

If even the floors do not fit, the plan says so in one line (``problem``) and uses the floors.

Rates are the vehicles' own (sim-time) rates, as SET_MESSAGE_INTERVAL sets them; a vehicle
running at ``speedup`` sends ``speedup`` times as much per wall second, and the wire rate is
a wall rate, so the load is sized in wall time. Frame sizes are MAVLink 2's largest for each
message: 10 header bytes, the whole payload (pymavlink's packing of a message whose last
field is not zero), 2 checksum bytes and 13 signature bytes when signing is on.

The arithmetic is pure; :func:`budget_vehicles` applies it to the GCS's vehicles and
:class:`TargetPacer` paces one vehicle's targets.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from protocol.mavlink import mavlink as mav

__all__ = [
    "QUIETED",
    "BudgetPlan",
    "StreamWish",
    "TargetPacer",
    "budget_vehicles",
    "capacity_bytes_per_s",
    "frame_bytes",
    "link_load_bytes_per_s",
    "plan_budget",
    "plan_links",
]

HEADER_BYTES = 10
CHECKSUM_BYTES = 2
SIGNATURE_BYTES = 13
BITS_PER_BYTE_8N1 = 10
DEFAULT_HEADROOM = 0.25
VEHICLE_HEARTBEAT_HZ = 1.0  # the vehicle's (DESIGN.md)
GCS_HEARTBEAT_HZ = 2.0  # sim time; why not 1 Hz: see gcs.link.fleet.Fleet._heartbeats
NEEDED_FLOOR_FRACTION = 0.2  # a needed stream keeps at least a fifth of its rate ...
NEEDED_FLOOR_MIN_HZ = 0.5  # ... and at least this (or its own rate when lower)
GUARD_FLOOR_HZ = 1.0  # targets per vehicle and sim second: the PSO moves them once a period
TARGET_MESSAGE = "SET_POSITION_TARGET_LOCAL_NED"
TARGET_STEP_M = 0.05  # a target that moved less than this is not sent again ...
TARGET_REFRESH_SIM_S = 1.0  # ... until this long after the last one (a lost frame heals)
# Streams a vehicle may send unasked that no REQUEST_DATA_STREAM group covers (our sitl's
# gas readings): on a budget they are turned off unless the mission asks for them.
QUIETED = ("NAMED_VALUE_FLOAT",)


@dataclass(frozen=True, slots=True)
class StreamWish:
    """A stream the mission asks for: ``rate_hz`` (vehicle seconds) and whether it is needed
    (scaled to a floor) or optional (scaled to off)."""

    rate_hz: float
    needed: bool

    @property
    def floor_hz(self) -> float:
        """The lowest rate the plan gives it (0 for an optional stream)."""
        if not self.needed:
            return 0.0
        return max(min(self.rate_hz, NEEDED_FLOOR_MIN_HZ), self.rate_hz * NEEDED_FLOOR_FRACTION)


@dataclass(frozen=True, slots=True)
class BudgetPlan:
    """The plan for one link.

    ``rates_hz``: per stream, the rate to request (vehicle seconds; 0 = turn it off).
    ``guard_send_hz``: the most targets per vehicle and vehicle second.
    ``load_bytes_per_s``: what the plan puts on the link, both directions, wall seconds.
    ``capacity_bytes_per_s``: the link's rate less the headroom.
    ``problem``: None when the plan fits, else one line saying why not."""

    rates_hz: dict[str, float]
    guard_send_hz: float
    load_bytes_per_s: float
    capacity_bytes_per_s: float
    problem: str | None = None

    @property
    def fits(self) -> bool:
        return self.problem is None


def frame_bytes(message: str, signed: bool = False) -> int:
    """Bytes on the wire of one MAVLink 2 frame of ``message`` (e.g. "ATTITUDE") at its
    largest: header + payload + checksum (+ signature)."""
    cls = getattr(mav, f"MAVLink_{message.lower()}_message")
    return HEADER_BYTES + cls.unpacker.size + CHECKSUM_BYTES + (SIGNATURE_BYTES if signed else 0)


def capacity_bytes_per_s(baud: int, headroom: float = DEFAULT_HEADROOM) -> float:
    """What a ``baud`` 8N1 link may carry, both directions together, keeping ``headroom``
    (a fraction) free: bytes per wall second."""
    return baud / BITS_PER_BYTE_8N1 * (1.0 - headroom)


def link_load_bytes_per_s(
    rates_hz: Mapping[str, float],
    guard_send_hz: float,
    vehicles: int,
    speedup: float,
    signed: bool = False,
) -> float:
    """Bytes per wall second on a link carrying ``vehicles`` vehicles, each streaming
    ``rates_hz`` and receiving ``guard_send_hz`` targets (vehicle seconds), with the vehicle's
    and the GCS's heartbeats per vehicle and vehicle second."""
    per_vehicle = sum(hz * frame_bytes(name, signed) for name, hz in rates_hz.items())
    heartbeats_hz = VEHICLE_HEARTBEAT_HZ + GCS_HEARTBEAT_HZ
    per_vehicle += heartbeats_hz * frame_bytes("HEARTBEAT", signed)
    per_vehicle += guard_send_hz * frame_bytes(TARGET_MESSAGE, signed)
    return vehicles * speedup * per_vehicle


def plan_budget(
    wishes: Mapping[str, StreamWish],
    guard_rate_hz: float,
    baud: int,
    vehicles: int,
    speedup: float = 1.0,
    signed: bool = False,
    headroom: float = DEFAULT_HEADROOM,
) -> BudgetPlan:
    """Fit the streams and the guard's targets of ``vehicles`` vehicles into one ``baud``
    link (see the module docstring for the order); ``guard_rate_hz`` is the rate the
    mission would send targets at (vehicle seconds)."""
    capacity = capacity_bytes_per_s(baud, headroom)
    guard_floor = min(guard_rate_hz, GUARD_FLOOR_HZ)

    def load(rates: Mapping[str, float], guard_hz: float) -> float:
        return link_load_bytes_per_s(rates, guard_hz, vehicles, speedup, signed)

    def plan(rates: dict[str, float], guard_hz: float, problem: str | None = None) -> BudgetPlan:
        return BudgetPlan(rates, guard_hz, load(rates, guard_hz), capacity, problem)

    full = {name: w.rate_hz for name, w in wishes.items()}
    no_optional = {name: (w.rate_hz if w.needed else 0.0) for name, w in wishes.items()}
    floors = {name: w.floor_hz for name, w in wishes.items()}
    steps = [  # (from, to) pairs; the load is linear along each
        ((full, guard_rate_hz), (no_optional, guard_rate_hz)),
        ((no_optional, guard_rate_hz), (floors, guard_rate_hz)),
        ((floors, guard_rate_hz), (floors, guard_floor)),
    ]
    if load(full, guard_rate_hz) <= capacity:
        return plan(full, guard_rate_hz)
    for (rates_a, guard_a), (rates_b, guard_b) in steps:
        load_a, load_b = load(rates_a, guard_a), load(rates_b, guard_b)
        if load_b <= capacity:
            k = (load_a - capacity) / (load_a - load_b)  # 0 at a, 1 at b
            rates = {n: rates_a[n] + k * (rates_b[n] - rates_a[n]) for n in rates_a}
            return plan(rates, guard_a + k * (guard_b - guard_a))
    need = load(floors, guard_floor)
    problem = (
        f"link budget: {vehicles} vehicle(s) at speedup {speedup:g} need {need:.0f} B/s even "
        f"at the lowest rates, a {baud}-baud link carries {capacity:.0f} B/s with "
        f"{headroom:.0%} headroom; lower --speedup, put fewer vehicles on the link or use a "
        "faster one"
    )
    return plan(floors, guard_floor, problem)


def plan_links(
    vehicles: Sequence[tuple[int, object, int | None]],
    wishes: Mapping[str, StreamWish],
    guard_rate_hz: float,
    baud: int | None,
    speedup: float = 1.0,
    signed: bool = False,
    headroom: float = DEFAULT_HEADROOM,
) -> dict[int, BudgetPlan]:
    """One plan per vehicle: ``vehicles`` are (sysid, link, the link's own baud or None);
    vehicles on the same link share its budget. ``baud`` (the scenario's ``[link] baud``)
    applies to every link; unset, a link's own baud does; a link with neither gets no plan.
    The streams in :data:`QUIETED` the mission does not wish for are planned off."""
    wishes = {**{name: StreamWish(0.0, False) for name in QUIETED}, **wishes}
    by_link: dict[int, list[tuple[int, int | None]]] = {}
    links: dict[int, object] = {}
    for sysid, link, link_baud in vehicles:
        by_link.setdefault(id(link), []).append((sysid, link_baud))
        links[id(link)] = link
    plans: dict[int, BudgetPlan] = {}
    for members in by_link.values():
        rate = baud or members[0][1]
        if rate is None:
            continue
        plan = plan_budget(wishes, guard_rate_hz, rate, len(members), speedup, signed, headroom)
        plans.update((sysid, plan) for sysid, _ in members)
    return plans


def budget_vehicles(
    vehicles: Iterable[Any],
    streams: Iterable[Any],
    guard_rate_hz: float,
    baud: int | None,
    speedup: float,
    signed: bool,
    headroom: float = DEFAULT_HEADROOM,
) -> list[str]:
    """Give each vehicle link (``sysid``, ``transport`` with its ``baud``) its plan as
    ``budget`` and a :class:`TargetPacer` as ``pacer`` (both stay None without a budget);
    ``streams`` have ``name``, ``rate_hz`` and ``needed``. Returns one line for each link
    whose plan does not fit, and one per link describing the plan."""
    vehicles = list(vehicles)
    wishes = {s.name: StreamWish(s.rate_hz, s.needed) for s in streams}
    plans = plan_links([(v.sysid, v.transport, v.transport.baud) for v in vehicles], wishes,
                       guard_rate_hz, baud, speedup, signed, headroom)  # fmt: skip
    lines: dict[int, str] = {}
    for v in vehicles:
        plan = plans.get(v.sysid)
        if plan is None:
            continue
        v.budget = plan
        v.pacer = TargetPacer(plan.guard_send_hz)
        lines[id(plan)] = plan.problem or (
            f"link budget: vehicles {sorted(s for s, q in plans.items() if q is plan)} share "
            f"{plan.capacity_bytes_per_s:.0f} B/s, planned {plan.load_bytes_per_s:.0f} B/s: "
            + ", ".join(f"{n} {hz:.2g} Hz" for n, hz in plan.rates_hz.items() if hz > 0)
            + f", targets {plan.guard_send_hz:.2g} Hz"
        )
    return list(lines.values())


class TargetPacer:
    """Paces one vehicle's position targets on a budget: at most ``max_hz`` per vehicle
    second, and a target within TARGET_STEP_M (and the same yaw) of the last one sent only
    after TARGET_REFRESH_SIM_S."""

    def __init__(self, max_hz: float) -> None:
        self.min_interval_s = 1.0 / max_hz
        self._last: tuple[float, ...] | None = None
        self._last_t = -math.inf

    def due(self, now_s: float, target: tuple[float, ...]) -> bool:
        """Whether to send ``target`` (n, e, d, yaw) at vehicle time ``now_s``; a True
        answer counts as sent."""
        since = now_s - self._last_t
        if since < self.min_interval_s:
            return False
        unchanged = self._last is not None and all(
            abs(a - b) < TARGET_STEP_M for a, b in zip(target, self._last, strict=True)
        )
        if unchanged and since < TARGET_REFRESH_SIM_S:
            return False
        self._last, self._last_t = target, now_s
        return True
