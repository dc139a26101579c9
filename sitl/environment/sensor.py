"""The gas sensor: the plume's true concentration plus seeded noise, and its failures."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from sitl.environment.plume import GaussianPlume

__all__ = ["FAULTS", "GasSensor"]

# SIM_GAS_FAULT values: what a failed sensor reports (0: it works)
FAULTS = {0: "none", 1: "silent", 2: "nan", 3: "negative", 4: "stuck"}
NEGATIVE_OFFSET = 1.0  # a "negative" fault reports the true value minus this


@dataclass(slots=True)
class GasSensor:
    """A concentration sensor riding on the vehicle.

    ``read`` returns ``C (1 + noise_rel N1) + noise_abs N2`` with N1, N2 independent
    standard normal draws from a generator seeded by ``seed``, clipped at zero (a
    concentration is never negative).
    """

    plume: GaussianPlume
    noise_rel: float = 0.0
    noise_abs: float = 0.0
    seed: int = 0
    fault: int = 0
    fault_start_s: float = 0.0
    _rng: random.Random = field(init=False, repr=False)
    _last: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.noise_rel < 0.0 or self.noise_abs < 0.0:
            raise ValueError("sensor noise must be >= 0")
        self._rng = random.Random(self.seed)

    def read(self, n: float, e: float, d: float) -> float:
        """One reading at the NED point (m), in Q's unit per m^3."""
        c = self.plume.concentration(n, e, d)
        if self.noise_rel > 0.0:
            c *= 1.0 + self.noise_rel * self._rng.gauss(0.0, 1.0)
        if self.noise_abs > 0.0:
            c += self.noise_abs * self._rng.gauss(0.0, 1.0)
        return max(c, 0.0)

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
        value = self.read(n, e, d)
        if not failed:
            self._last = value
            return value
        return {"silent": None, "nan": math.nan, "negative": value - NEGATIVE_OFFSET}[
            FAULTS[self.fault]
        ]
