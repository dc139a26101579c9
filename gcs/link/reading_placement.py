"""Where a vehicle was when it took a gas reading.

A reading (NAMED_VALUE_FLOAT) carries only its time; positions come in LOCAL_POSITION_NED, on
a lossy link late, out of order or not at all. Moving the last reported position on by its
velocity to the reading's time, as the ground station did, is off by half the acceleration
times the gap squared plus whatever the lost reports hid: on the tests' lossy links (20 %
lost each way, 50 +- 30 ms) 84 % of the samples were more than 1e-6 off the field at their
recorded place, up to 3 % (0.7 m), and the best reading of one search was recorded 0.4 m from
where it was taken, so no later reading could beat it there and the search stopped 0.57 m off.

:class:`ReadingPlacer` places a reading between the two reports that bracket its time, by the
cubic Hermite curve through their positions and velocities (exact for constant
acceleration, error of order jerk x gap cubed); a reading newer than every report waits for
the next one, for up to ``wait_s`` of the vehicle's time (then it is moved on from the last
report as before). Reports arriving late still fill the history they belong to.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

__all__ = ["Placed", "ReadingPlacer"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Placed:
    """A reading at vehicle time ``t`` (s), ``value``, and where it was taken (local NED, m)."""

    t: float
    value: float
    local_ned: Vec3


@dataclass
class ReadingPlacer:
    """Readings placed on the vehicle's reported track (see the module docstring).

    ``wait_s``: how long (vehicle s, by the newest reading's time) a reading newer than
    every report waits for the next; ``keep``: reports remembered; ``reboot_gap_s``: a
    report this much older than the newest means the vehicle restarted (history cleared).
    """

    wait_s: float = 0.5
    keep: int = 64
    reboot_gap_s: float = 10.0
    _times: list[float] = field(default_factory=list)
    _reports: list[tuple[Vec3, Vec3]] = field(default_factory=list)
    _pending: list[tuple[float, float]] = field(default_factory=list)

    def position(self, t: float, local_ned: Vec3, velocity_ned: Vec3) -> list[Placed]:
        """A position report at vehicle time ``t``; returns the waiting readings it places."""
        if self._times and t < self._times[-1] - self.reboot_gap_s:
            self._times.clear()
            self._reports.clear()
            self._pending.clear()
        i = bisect.bisect_left(self._times, t)
        if i < len(self._times) and self._times[i] == t:
            return []  # a duplicate
        self._times.insert(i, t)
        self._reports.insert(i, (local_ned, velocity_ned))
        if len(self._times) > self.keep:
            del self._times[0], self._reports[0]
        ready = [(tr, v) for tr, v in self._pending if tr <= self._times[-1]]
        self._pending = [(tr, v) for tr, v in self._pending if tr > self._times[-1]]
        return [Placed(tr, v, self._at(tr)) for tr, v in ready]

    def reading(self, t: float, value: float) -> list[Placed]:
        """A reading at vehicle time ``t``; returns what can be placed now: this one when a
        report at or after ``t`` is known, and any waiting ones that waited ``wait_s``
        (moved on from the last report). None before the first report."""
        if not self._times:
            return []
        if t > self._times[-1]:
            self._pending.append((t, value))
            stale = [(tr, v) for tr, v in self._pending if t - tr >= self.wait_s]
            self._pending = [(tr, v) for tr, v in self._pending if t - tr < self.wait_s]
            return [Placed(tr, v, self._at(tr)) for tr, v in stale]
        return [Placed(t, value, self._at(t))]

    def _at(self, t: float) -> Vec3:
        """The track at vehicle time ``t``: Hermite between the bracketing reports, else
        moved on (or back) by the velocity of the nearest report."""
        i = bisect.bisect_right(self._times, t)
        if i == 0 or i == len(self._times):
            j = 0 if i == 0 else len(self._times) - 1
            (p, v), dt = self._reports[j], t - self._times[j]
            return (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)
        t0, t1 = self._times[i - 1], self._times[i]
        (p0, v0), (p1, v1) = self._reports[i - 1], self._reports[i]
        h = t1 - t0
        s = (t - t0) / h
        s2, s3 = s * s, s * s * s
        a, b, c, d = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, 3 * s2 - 2 * s3, (s3 - s2) * h
        return tuple(a * x0 + b * u0 + c * x1 + d * u1
                     for x0, u0, x1, u1 in zip(p0, v0, p1, v1, strict=True))  # type: ignore[return-value]  # fmt: skip
