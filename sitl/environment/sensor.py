"""The gas sensor: the plume's true concentration at sim time, a first-order response, seeded
noise, a detection threshold, and its failures."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from protocol.plume import Plume

__all__ = ["FAULTS", "GasSensor"]

# SIM_GAS_FAULT values: what a failed sensor reports (0: it works)
FAULTS = {0: "none", 1: "silent", 2: "nan", 3: "negative", 4: "stuck"}
NEGATIVE_OFFSET = 1.0  # a "negative" fault reports the true value minus this


@dataclass(slots=True)
class GasSensor:
    """A concentration sensor riding on the vehicle.

    ``read`` at sim time t: the plume's concentration C there at t, through a first-order lag
    of time constant ``response_s`` (``y' = (C - y) / response_s``; 0: none), then
    ``y (1 + noise_rel N1) + noise_abs N2`` with N1, N2 independent standard normal draws from
    a generator seeded by ``seed``, clipped at zero (a concentration is never negative); a
    reading below ``threshold`` (unit of Q per m^3) reports 0.

    The lag is integrated exactly between readings for an input that changes linearly from
    one reading's C to the next (first-order hold), so a step in C gives
    ``y = C (1 - exp(-t / response_s))`` at every reading; its state starts at the first
    reading's C (the sensor has sat there since switch-on).
    """

    plume: Plume
    noise_rel: float = 0.0
    noise_abs: float = 0.0
    seed: int = 0
    fault: int = 0
    fault_start_s: float = 0.0
    response_s: float = 0.0
    threshold: float = 0.0
    _rng: random.Random = field(init=False, repr=False)
    _last: float = field(default=0.0, init=False, repr=False)
    _lag: tuple[float, float, float] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.noise_rel < 0.0 or self.noise_abs < 0.0:
            raise ValueError("sensor noise must be >= 0")
        if self.response_s < 0.0 or self.threshold < 0.0:
            raise ValueError("sensor response_s and threshold must be >= 0")
        self._rng = random.Random(self.seed)

    def _respond(self, c: float, time_s: float) -> float:
        """The lagged value at ``time_s`` for the input ``c`` now (see the class docstring)."""
        if self.response_s <= 0.0:
            return c
        if self._lag is None:
            self._lag = (time_s, c, c)
            return c
        t0, c0, y0 = self._lag
        h = time_s - t0
        if h <= 0.0:
            return y0
        a = math.exp(-h / self.response_s)
        y = c + (y0 - c0) * a - (c - c0) * (self.response_s / h) * (1.0 - a)
        self._lag = (time_s, c, y)
        return y

    def read(self, n: float, e: float, d: float, time_s: float = 0.0) -> float:
        """One reading at the NED point (m) at sim time ``time_s`` (s), in Q's unit per m^3."""
        c = self._respond(float(self.plume.concentration_at(np.array([n, e, d]), time_s)), time_s)
        if self.noise_rel > 0.0:
            c *= 1.0 + self.noise_rel * self._rng.gauss(0.0, 1.0)
        if self.noise_abs > 0.0:
            c += self.noise_abs * self._rng.gauss(0.0, 1.0)
        return c if c >= self.threshold and c > 0.0 else 0.0

    def report(self, n: float, e: float, d: float, time_s: float) -> float | None:
        """What the sensor reports at sim time ``time_s`` (s): :meth:`read` while it works;
        from ``fault_start_s`` on, the failure ``fault`` (:data:`FAULTS`) makes it report
        nothing (None), NaN, the reading minus NEGATIVE_OFFSET, or the last reading it gave
        before the failure, again and again."""
        if self.fault not in FAULTS:
            raise ValueError(f"unknown gas sensor fault {self.fault}")
        failed = self.fault != 0 and time_s >= self.fault_start_s
        if failed and FAULTS[self.fault] == "stuck":
            return self._last
        value = self.read(n, e, d, time_s)
        if not failed:
            self._last = value
            return value
        return {"silent": None, "nan": math.nan, "negative": value - NEGATIVE_OFFSET}[
            FAULTS[self.fault]
        ]
