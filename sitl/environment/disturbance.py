"""External force and torque disturbances (the f_w and tau_w of (2.15)/(2.16)).

Axes: ``fn``, ``fe``, ``fd`` are forces in N along NED; ``tx``, ``ty``, ``tz`` are torques in
N m about the body axes. Each disturbance maps sim time to a value on one axis; the plant sums
them into a :class:`~sitl.dynamics.Wrench`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from sitl.dynamics import Wrench

__all__ = [
    "AXES",
    "ConstantDisturbance",
    "Disturbance",
    "DisturbanceError",
    "GustDisturbance",
    "SquareWaveDisturbance",
    "parse_disturbance",
    "total_wrench",
]

AXES = ("fn", "fe", "fd", "tx", "ty", "tz")  # the order of Wrench's fields
_AXIS_INDEX = {axis: i for i, axis in enumerate(AXES)}


class DisturbanceError(ValueError):
    """A disturbance specification a user wrote is malformed."""


class Disturbance(Protocol):
    """One disturbance on one axis."""

    axis: str

    def value(self, t_s: float) -> float:
        """The force (N) or torque (N m) at sim time ``t_s``."""
        ...


@dataclass(frozen=True, slots=True)
class ConstantDisturbance:
    """A constant force or torque from ``start_s`` on."""

    axis: str
    amplitude: float
    start_s: float = 0.0

    def value(self, t_s: float) -> float:
        return self.amplitude if t_s >= self.start_s else 0.0


@dataclass(frozen=True, slots=True)
class SquareWaveDisturbance:
    """A square wave as in the thesis' Fig. 4.3: ``+amplitude`` for the first half of each
    period and 0 for the second, from ``start_s`` on (``bipolar`` gives +/-amplitude)."""

    axis: str
    amplitude: float
    period_s: float
    start_s: float = 0.0
    bipolar: bool = False

    def value(self, t_s: float) -> float:
        if t_s < self.start_s:
            return 0.0
        high = ((t_s - self.start_s) % self.period_s) < 0.5 * self.period_s
        if high:
            return self.amplitude
        return -self.amplitude if self.bipolar else 0.0


@dataclass(slots=True)
class GustDisturbance:
    """Random gusts: a first-order Gauss-Markov (Ornstein-Uhlenbeck) process, seeded.

    Its standard deviation is ``sigma`` and its correlation time ``tau_s``; it is advanced
    exactly (no discretisation error) whenever it is asked for a later time, so any step
    size gives the same statistics. The same seed gives the same gusts.
    """

    axis: str
    sigma: float
    tau_s: float
    seed: int = 0
    start_s: float = 0.0
    _rng: random.Random = field(init=False, repr=False)
    _t_s: float = field(init=False, default=0.0, repr=False)
    _x: float = field(init=False, default=0.0, repr=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def value(self, t_s: float) -> float:
        if t_s < self.start_s:
            return 0.0
        dt = t_s - max(self._t_s, self.start_s)
        if dt > 0.0:
            decay = math.exp(-dt / self.tau_s)
            spread = self.sigma * math.sqrt(1.0 - decay * decay)
            self._x = self._x * decay + spread * self._rng.gauss(0.0, 1.0)
            self._t_s = t_s
        return self._x


def total_wrench(disturbances: Sequence[Disturbance], t_s: float) -> Wrench:
    """Sum of all disturbances at ``t_s`` as a :class:`~sitl.dynamics.Wrench`."""
    totals = [0.0] * len(AXES)
    for dist in disturbances:
        totals[_AXIS_INDEX[dist.axis]] += dist.value(t_s)
    return Wrench(*totals)


_KINDS: dict[str, tuple[type, tuple[str, ...], tuple[str, ...]]] = {
    # kind: (class, required keys, optional keys)
    "constant": (ConstantDisturbance, ("amplitude",), ("start",)),
    "square": (SquareWaveDisturbance, ("amplitude", "period"), ("start", "bipolar")),
    "gust": (GustDisturbance, ("sigma", "tau"), ("seed", "start")),
}
_FIELD = {
    "amplitude": "amplitude",
    "period": "period_s",
    "start": "start_s",
    "sigma": "sigma",
    "tau": "tau_s",
    "seed": "seed",
    "bipolar": "bipolar",
}


def parse_disturbance(spec: str) -> Disturbance:
    """Parse ``KIND:AXIS:key=value,...`` as written on the command line.

    Examples: ``constant:fn:amplitude=1``, ``square:fd:amplitude=2,period=10,start=5``,
    ``gust:fe:sigma=0.5,tau=2,seed=3``. Raises :class:`DisturbanceError` with the reason.
    """
    parts = spec.split(":")
    if len(parts) != 3:
        raise DisturbanceError(f"disturbance {spec!r}: expected KIND:AXIS:key=value,...")
    kind, axis, body = (p.strip() for p in parts)
    if kind not in _KINDS:
        raise DisturbanceError(f"disturbance {spec!r}: kind must be one of {', '.join(_KINDS)}")
    if axis not in AXES:
        raise DisturbanceError(f"disturbance {spec!r}: axis must be one of {', '.join(AXES)}")
    cls, required, optional = _KINDS[kind]
    values: dict[str, object] = {}
    for item in filter(None, (x.strip() for x in body.split(","))):
        key, sep, raw = item.partition("=")
        if not sep or key not in required + optional:
            raise DisturbanceError(
                f"disturbance {spec!r}: unknown setting {item!r}; "
                f"{kind} takes {', '.join(required + optional)}"
            )
        try:
            if key == "seed":
                values[_FIELD[key]] = int(raw)
            elif key == "bipolar":
                values[_FIELD[key]] = raw.lower() in ("1", "true", "yes")
            else:
                number = float(raw)
                if not math.isfinite(number):
                    raise ValueError
                values[_FIELD[key]] = number
        except ValueError:
            raise DisturbanceError(f"disturbance {spec!r}: {key} is not a number") from None
    missing = [k for k in required if _FIELD[k] not in values]
    if missing:
        raise DisturbanceError(f"disturbance {spec!r}: missing {', '.join(missing)}")
    for key in ("period_s", "tau_s"):
        if key in values and values[key] <= 0.0:  # type: ignore[operator]
            raise DisturbanceError(f"disturbance {spec!r}: {key[:-2]} must be positive")
    if values.get("sigma", 0.0) < 0.0:  # type: ignore[operator]
        raise DisturbanceError(f"disturbance {spec!r}: sigma must be >= 0")
    return cls(axis=axis, **values)
