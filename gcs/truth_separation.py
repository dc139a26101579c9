"""The closest approach of two airborne vehicles over a run, from the vehicles' own truth logs.

``plumefleet separation OUT`` (DESIGN.md "Truth log"): every ``OUT/logs/vehicle-*.tlog``
(protocol/tlog.py; written by sitl/truth_log.py) gives its vehicle's true track, the frames
of component TRUTH_COMPONENT_ID only (nothing the vehicle sent or received counts):

- position: SIM_STATE lat_int, lon_int (degE7) and alt (m above mean sea level), put into one
  NED frame about a common origin (the first log's first sample; protocol/frames.py), so the
  vehicles of a run may have origins of their own (stock ArduCopter's is its boot point);
- airborne: EXTENDED_SYS_STATE landed_state neither ON_GROUND nor UNDEFINED;
- time: the truth LOCAL_POSITION_NED time_boot_ms (sim time, the lockstep fleet's clock)
  when OUT/summary.json says ``"lockstep": true``, else the records' wall-clock stamps.

Each tick of the vehicle writes these three frames in a row (the i-th of each belong
together). Each vehicle's track is interpolated (linearly; airborne held from the sample at or
before) onto one time grid of the sample interval (1 / TRUTH_RATE_HZ in sim time; in wall
time the logs' median sample interval, so the grid stays 25 Hz of sim time at any speedup),
over its own span only, so every pair is compared where both logs overlap; the smallest
distance between two vehicles airborne at the same grid time is the result, with the pair,
the time and the mission phase then (summary.json ``phases``, the last entered at or before
it). In lockstep the grid falls on the samples themselves: no interpolation. numpy does the
work; a 96-vehicle run reads in seconds.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.frames import ned_from_geodetic
from protocol.mavlink import mavlink as mav
from protocol.tlog import STAMP, TRUTH_COMPONENT_ID, TRUTH_RATE_HZ, TlogError, read_records

__all__ = ["SeparationError", "Track", "closest_approach", "describe", "read_track"]

_LOG_NAME = re.compile(r"vehicle-(\d+)\.tlog")
_V2 = 0xFD
_PAYLOAD_AT = 10  # a MAVLink 2 frame's payload starts after its 10-byte header
_NOT_AIRBORNE = (mav.MAV_LANDED_STATE_ON_GROUND, mav.MAV_LANDED_STATE_UNDEFINED)
_PAIR_VALUES_PER_CHUNK = 500_000  # pair x grid-point distances computed at once


class SeparationError(ValueError):
    """No logs to read, or a file that cannot be read (one line)."""


def _payload_dtype(message_class) -> np.dtype:
    """The numpy record of a message's MAVLink 2 payload (wire order, little-endian), from
    pymavlink's own description of it (its struct format and wire-ordered field names)."""
    kinds = re.findall(r"(\d*)([a-zA-Z])", message_class.unpacker.format.lstrip("<"))
    fields = []
    for name, (count, kind) in zip(message_class.ordered_fieldnames, kinds, strict=True):
        if kind == "s":
            fields.append((name, f"S{count or 1}"))
        else:
            fields.append((name, f"<{kind}", (int(count),)) if count else (name, f"<{kind}"))
    return np.dtype(fields)


_SIM_STATE = (mav.MAVLINK_MSG_ID_SIM_STATE, _payload_dtype(mav.MAVLink_sim_state_message))
_LOCAL = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
          _payload_dtype(mav.MAVLink_local_position_ned_message))  # fmt: skip
_LANDED = (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
           _payload_dtype(mav.MAVLink_extended_sys_state_message))  # fmt: skip


@dataclass(frozen=True)
class Track:
    """One vehicle's true track from its log: per sample (arrays of one length, time order)
    ``t_sim_s`` (sim s), ``t_wall_s`` (Unix s), ``lat_deg``, ``lon_deg``, ``alt_m`` (m AMSL),
    ``airborne`` (bool); ``sysid`` and ``frames`` (truth frames read)."""

    sysid: int
    frames: int
    t_sim_s: np.ndarray
    t_wall_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    airborne: np.ndarray

    def __len__(self) -> int:
        return len(self.t_sim_s)


def _decode(buf: np.ndarray, starts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The payloads of the MAVLink 2 frames at ``starts`` as records of ``dtype``, each
    zero-padded back to full length (MAVLink 2 drops a payload's trailing zero bytes)."""
    width = np.arange(dtype.itemsize)
    lengths = buf[starts + 1].astype(np.int64)
    at = starts[:, None] + _PAYLOAD_AT + width[None, :]
    raw = np.where(width[None, :] < lengths[:, None], buf[np.minimum(at, len(buf) - 1)], 0)
    return np.ascontiguousarray(raw, dtype=np.uint8).view(dtype).ravel()


def _stamps_s(buf: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """The wall-clock stamps (Unix s) of the records whose frames start at ``starts``."""
    at = starts[:, None] - STAMP.size + np.arange(STAMP.size)[None, :]
    return buf[at].copy().view(">u8").ravel().astype(np.float64) * 1e-6


def read_track(path: Path) -> Track:
    """The truth track in the tlog ``path`` (see the module docstring); a record cut short at
    the end (a vehicle killed mid-write) is left out. Raises :class:`SeparationError`."""
    try:
        data = path.read_bytes()
        starts_list, _lengths = read_records(data)
    except OSError as exc:
        raise SeparationError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except TlogError as exc:
        raise SeparationError(f"{path}: {exc}") from None
    buf = np.frombuffer(data, dtype=np.uint8)
    starts = np.asarray(starts_list, dtype=np.int64)
    if len(starts):
        truth = starts[(buf[starts] == _V2) & (buf[starts + 6] == TRUTH_COMPONENT_ID)]
    else:
        truth = starts
    msg_ids = (buf[truth + 7].astype(np.int64) | buf[truth + 8].astype(np.int64) << 8
               | buf[truth + 9].astype(np.int64) << 16)  # fmt: skip
    named = _LOG_NAME.fullmatch(path.name)
    sysid = int(buf[truth[0] + 5]) if len(truth) else int(named.group(1)) if named else 0
    of = {msg_id: truth[msg_ids == msg_id] for msg_id, _ in (_SIM_STATE, _LOCAL, _LANDED)}
    n = min(len(of[msg_id]) for msg_id, _ in (_SIM_STATE, _LOCAL, _LANDED))
    state = _decode(buf, of[_SIM_STATE[0]][:n], _SIM_STATE[1])
    local = _decode(buf, of[_LOCAL[0]][:n], _LOCAL[1])
    landed = _decode(buf, of[_LANDED[0]][:n], _LANDED[1])
    return Track(
        sysid=sysid,
        frames=len(truth),
        t_sim_s=local["time_boot_ms"].astype(np.float64) / 1000.0,
        t_wall_s=_stamps_s(buf, of[_LOCAL[0]][:n]),
        lat_deg=state["lat_int"].astype(np.float64) * 1e-7,
        lon_deg=state["lon_int"].astype(np.float64) * 1e-7,
        alt_m=state["alt"].astype(np.float64),
        airborne=~np.isin(landed["landed_state"], _NOT_AIRBORNE),
    )


def _summary(out_dir: Path) -> dict[str, Any]:
    """OUT/summary.json, or {} when there is none."""
    path = out_dir / "summary.json"
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise SeparationError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        summary = json.loads(text)
    except ValueError as exc:
        raise SeparationError(f"{path}: not JSON: {exc}") from None
    if not isinstance(summary, dict):
        raise SeparationError(f"{path}: not a JSON object")
    return summary


def _phase_at(phases: list[dict[str, Any]] | None, key: str, t_s: float) -> str | None:
    """The phase entered last at or before ``t_s`` (``key``: "t" sim s or "wall_unix_s")."""
    current = None
    for entry in phases or []:
        at = entry.get(key) if isinstance(entry, dict) else None
        if isinstance(at, int | float) and at <= t_s + 1e-9:
            current = entry.get("phase")
    return current


def _grid_rate_hz(times: list[np.ndarray], sim: bool) -> float:
    """The grid's rate: TRUTH_RATE_HZ of sim time; in wall time one over the median interval
    between samples (25 Hz of sim time at whatever pace the vehicles ran)."""
    if sim:
        return TRUTH_RATE_HZ
    steps = [np.median(np.diff(t)) for t in times if len(t) > 1]
    step = float(np.median(steps)) if steps else 0.0
    return 1.0 / step if step > 0.0 else TRUTH_RATE_HZ


def _grid(lo: float, hi: float, rate_hz: float) -> np.ndarray:
    """The times k / rate_hz from ``lo`` to ``hi`` (so that in sim time they equal the
    samples' time_boot_ms / 1000 bit for bit)."""
    k = np.arange(math.ceil(lo * rate_hz - 1e-6), math.floor(hi * rate_hz + 1e-6) + 1)
    return k / rate_hz


def _on_grid(t: np.ndarray, values: list[np.ndarray], airborne: np.ndarray, grid: np.ndarray):
    """Position columns interpolated at ``grid`` (NaN outside the track's span) and whether
    airborne there (held from the sample at or before; False outside the span)."""
    order = np.argsort(t, kind="stable") if np.any(np.diff(t) < 0) else slice(None)
    t = t[order]
    pos = np.stack([np.interp(grid, t, v[order], left=np.nan, right=np.nan) for v in values], -1)
    before = np.searchsorted(t, grid, side="right") - 1
    inside = (before >= 0) & (grid <= t[-1])
    return pos, inside & airborne[order][np.clip(before, 0, None)]


def _closest(pos: np.ndarray, air: np.ndarray) -> tuple[float, int, int, int] | None:
    """(distance m, vehicle index i < j, grid index) of the closest pair airborne at one grid
    time; ``pos`` (vehicles, grid, 3), ``air`` (vehicles, grid). None: never two airborne."""
    first, second = np.triu_indices(pos.shape[0], 1)
    chunk = max(1, _PAIR_VALUES_PER_CHUNK // max(1, len(first)))
    best = None
    for g0 in range(0, pos.shape[1], chunk):
        both = air[first, g0 : g0 + chunk] & air[second, g0 : g0 + chunk]
        if not both.any():
            continue
        gap = pos[first, g0 : g0 + chunk] - pos[second, g0 : g0 + chunk]
        d2 = np.where(both, np.einsum("pgk,pgk->pg", gap, gap), np.inf)
        p, g = np.unravel_index(np.argmin(d2), d2.shape)
        if best is None or d2[p, g] < best[0]:
            best = (float(d2[p, g]), int(first[p]), int(second[p]), g0 + int(g))
    if best is None:
        return None
    return math.sqrt(best[0]), best[1], best[2], best[3]


def closest_approach(out_dir: Path, summary: dict[str, Any] | None = None) -> dict[str, Any]:
    """The closest approach of two airborne vehicles over the run in ``out_dir``.

    Returns {"min_separation_m": float | None (m), "pair": [sysid, sysid] | None,
    "time_base": "sim" | "wall", "t_s": float | None (sim s, or Unix s for "wall"),
    "phase": str | None, "vehicles": {"sysid": truth frames read}} (None where no two vehicles
    were ever airborne at once). ``summary``: the run's summary to take ``lockstep`` and
    ``phases`` from (default: OUT/summary.json; none: wall time, no phases). Raises
    :class:`SeparationError` when OUT/logs holds no vehicle-*.tlog or one cannot be read."""
    logs = sorted((out_dir / "logs").glob("vehicle-*.tlog"),
                  key=lambda p: (len(p.name), p.name))  # fmt: skip
    if not logs:
        raise SeparationError(f"{out_dir / 'logs'}: no vehicle-*.tlog (no truth logs)")
    if summary is None:
        summary = _summary(out_dir)
    sim = summary.get("lockstep") is True
    tracks = [read_track(path) for path in logs]
    result: dict[str, Any] = {
        "min_separation_m": None, "pair": None, "time_base": "sim" if sim else "wall",
        "t_s": None, "phase": None, "vehicles": {str(t.sysid): t.frames for t in tracks},
    }  # fmt: skip
    tracks = [t for t in tracks if len(t)]
    if len(tracks) < 2:
        return result
    times = [t.t_sim_s if sim else t.t_wall_s for t in tracks]
    base = 0.0 if sim else min(float(t[0]) for t in times)  # wall: grid in s after the first
    times = [t - base for t in times]
    grid = _grid(min(float(t.min()) for t in times), max(float(t.max()) for t in times),
                 _grid_rate_hz(times, sim))  # fmt: skip
    origin = (float(tracks[0].lat_deg[0]), float(tracks[0].lon_deg[0]),
              float(tracks[0].alt_m[0]))  # fmt: skip
    pos = np.empty((len(tracks), len(grid), 3))
    air = np.empty((len(tracks), len(grid)), dtype=bool)
    for i, (track, t) in enumerate(zip(tracks, times, strict=True)):
        ned = ned_from_geodetic(origin, track.lat_deg, track.lon_deg, track.alt_m)
        pos[i], air[i] = _on_grid(t, list(ned), track.airborne, grid)
    found = _closest(pos, air)
    if found is None:
        return result
    distance, i, j, g = found
    t_s = float(grid[g]) + base
    result.update(
        min_separation_m=round(distance, 4),
        pair=sorted([tracks[i].sysid, tracks[j].sysid]),
        t_s=round(t_s, 3),
        phase=_phase_at(summary.get("phases"), "t" if sim else "wall_unix_s", t_s),
    )
    return result


def describe(result: dict[str, Any]) -> str:
    """One line for people, e.g. ``closest pair 3-5: 1.23 m at sim 84.2 s (search)``."""
    if result["min_separation_m"] is None:
        return f"no two vehicles airborne at the same time ({len(result['vehicles'])} logs)"
    a, b = result["pair"]
    when = f"{result['t_s']:.1f}" if result["time_base"] == "sim" else f"{result['t_s']:.2f}"
    phase = result["phase"] if result["phase"] is not None else "no phase"
    return (f"closest pair {a}-{b}: {result['min_separation_m']:.2f} m at "
            f"{result['time_base']} {when} s ({phase})")  # fmt: skip
