"""Is each vehicle's gas sensor working? Judged from its readings, one PSO period at a time.

Pure code: readings in, verdicts out; no MAVLink, no clock. A sensor is *faulty* when, in a
period, it

- sent nothing for ``missing_periods`` periods in a row while another vehicle did
  ("missing": a silent sensor; when nobody reports, the link or the fleet is at fault);
- sent a NaN or an infinity ("non-finite");
- sent a value below ``-negative_allowance`` ("negative": a concentration is never
  negative; the allowance leaves room for a sensor's absolute noise);
- sent exactly the same non-zero value ``stuck_readings`` times in a row while the vehicle
  moved more than ``stuck_distance_m`` between them ("stuck"). In a plume a moving sensor's
  reading changes (noise alone changes it, and noise-free it still changes with position in
  the 7th significant digit, a float32's resolution); the far field of a noise-free plume
  reads exactly 0 everywhere, so a repeated 0 is never called stuck (a sensor stuck at 0 is
  indistinguishable from clean air); a hovering vehicle may read the same value, so a
  repeat only counts while the vehicle moves. While flagged stuck, a repeat of that value
  counts as stuck again even without movement.

A faulty sensor is well again after ``recover_periods`` periods in a row with readings and
none of the above.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gcs.link.vehicle_link import GasSample

__all__ = ["SensorFault", "SensorHealth"]


@dataclass(frozen=True, slots=True)
class SensorFault:
    """Why a sensor is judged faulty: ``kind`` (missing, non-finite, negative, stuck), a
    one-line ``detail`` for the event log, ``since_s`` the sim time (s) it was judged so and
    ``value`` the offending reading (None for missing)."""

    kind: str
    detail: str
    since_s: float
    value: float | None = None

    def to_json(self) -> dict[str, object]:
        value = self.value
        if value is not None and not math.isfinite(value):
            value = str(value)  # JSON has no NaN
        return {"reason": self.kind, "detail": self.detail, "since_s": round(self.since_s, 3),
                "value": value}  # fmt: skip


@dataclass
class _Track:
    silent: int = 0  # periods in a row without a reading while others reported
    clean: int = 0  # healthy periods in a row
    fault: SensorFault | None = None
    recent: deque = field(default_factory=deque)  # (value, position) of the last readings


class SensorHealth:
    """Health of every vehicle's gas sensor (keyed by system id).

    ``judge`` takes one period's readings per vehicle (each with ``t`` s,
    ``position_ned`` m and ``concentration``, NaN included; a vehicle left out of the
    mapping, e.g. one whose link is lost, is not judged that period) and returns what changed:
    ``(sysid, fault)`` for a new fault, ``(sysid, None)`` for a recovery. ``faults`` holds
    the current verdict per vehicle (None: healthy).
    """

    def __init__(
        self,
        sysids: Sequence[int],
        negative_allowance: float = 0.0,
        missing_periods: int = 5,
        stuck_readings: int = 5,
        stuck_distance_m: float = 0.5,
        recover_periods: int = 2,
    ) -> None:
        if negative_allowance < 0.0 or missing_periods < 1 or stuck_readings < 2:
            raise ValueError("sensor health limits out of range")
        self.negative_allowance = negative_allowance
        self.missing_periods = missing_periods
        self.stuck_readings = stuck_readings
        self.stuck_distance_m = stuck_distance_m
        self.recover_periods = recover_periods
        self._tracks = {s: _Track(recent=deque(maxlen=stuck_readings)) for s in sysids}

    @property
    def faults(self) -> dict[int, SensorFault | None]:
        return {s: t.fault for s, t in self._tracks.items()}

    def faulty(self, sysid: int) -> bool:
        return self._tracks[sysid].fault is not None

    def state_dict(self) -> dict[str, dict[str, Any]]:
        """Every vehicle's counters, verdict and recent readings, as plain lists, floats and
        ints (NaN and infinities kept as floats), keyed by str(sysid); :meth:`load_state`
        of a SensorHealth with the same limits continues from it (gcs/checkpoint.py)."""
        return {
            str(sysid): {
                "silent": t.silent,
                "clean": t.clean,
                "fault": None if t.fault is None else dataclasses.asdict(t.fault),
                "recent": [[v, list(p)] for v, p in t.recent],
            }
            for sysid, t in self._tracks.items()
        }

    def load_state(self, state: Mapping[str, Mapping[str, Any]]) -> None:
        """Restore :meth:`state_dict`'s output; ValueError (one line) when it names other
        vehicles or a field is missing."""
        if sorted(state) != sorted(str(s) for s in self._tracks):
            raise ValueError(
                f"sensor health of vehicles {sorted(state)}, not {sorted(self._tracks)}"
            )
        try:
            for sysid, track in self._tracks.items():
                saved = state[str(sysid)]
                fault = saved["fault"]
                track.silent, track.clean = int(saved["silent"]), int(saved["clean"])
                track.fault = None if fault is None else SensorFault(**fault)
                track.recent.clear()
                track.recent.extend((float(v), tuple(p)) for v, p in saved["recent"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"sensor health state is damaged: {exc!r}") from None

    def judge(
        self, readings: Mapping[int, Sequence[GasSample]], now_s: float
    ) -> list[tuple[int, SensorFault | None]]:
        """One period's verdicts at sim time ``now_s`` (s); returns the changes."""
        anyone = any(readings.values())
        changes: list[tuple[int, SensorFault | None]] = []
        for sysid, samples in readings.items():
            track = self._tracks[sysid]
            finding = self._finding(track, samples, anyone, now_s)
            if finding is not None:
                track.clean = 0
                if track.fault is None or track.fault.kind != finding.kind:
                    track.fault = finding
                    changes.append((sysid, finding))
            elif samples:
                track.clean += 1
                if track.fault is not None and track.clean >= self.recover_periods:
                    track.fault = None
                    changes.append((sysid, None))
        return changes

    def _finding(
        self, track: _Track, samples: Sequence[GasSample], anyone: bool, now_s: float
    ) -> SensorFault | None:
        if not samples:
            if anyone:
                track.silent += 1
            if track.silent >= self.missing_periods:
                return SensorFault("missing", f"no reading for {track.silent} periods "
                                   "while others report", now_s)  # fmt: skip
            return track.fault if track.fault and track.fault.kind == "missing" else None
        track.silent = 0
        values = [x.concentration for x in samples]
        bad = next((v for v in values if not math.isfinite(v)), None)
        if bad is not None:
            return SensorFault("non-finite", f"reports {bad}", now_s, bad)
        low = min(values)
        if low < -self.negative_allowance:
            return SensorFault("negative", f"reports {low:.3g} (noise allowance "
                               f"{self.negative_allowance:.3g})", now_s, low)  # fmt: skip
        return self._stuck(track, samples, now_s)

    def _stuck(
        self, track: _Track, samples: Sequence[GasSample], now_s: float
    ) -> SensorFault | None:
        held = track.fault.value if track.fault and track.fault.kind == "stuck" else None
        found = None
        for x in samples:
            track.recent.append((x.concentration, x.position_ned))
            if held is not None and x.concentration == held:
                found = track.fault
            if found is None and len(track.recent) == self.stuck_readings:
                value = track.recent[0][0]
                if value != 0.0 and all(v == value for v, _ in track.recent):
                    first = track.recent[0][1]
                    moved = max(math.dist(first, p) for _, p in track.recent)
                    if moved > self.stuck_distance_m:
                        found = SensorFault("stuck", f"stuck at {value:.6g} over "
                                            f"{self.stuck_readings} readings while moving "
                                            f"{moved:.1f} m", now_s, value)  # fmt: skip
        return found
