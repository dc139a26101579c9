"""Mission events to Rerun entities (DESIGN.md "Rerun").

:class:`RerunLogger` takes the events a Mission emits, or the same events decoded from the
bus (protocol/bus.py), in batches; vehicle states of a batch go out as columns (one
``send_columns`` per entity), so many drones at a high speed-up cost little.

Entities (mission frame NED; ``world`` is declared FRD: north forward, east right, down,
right-handed, so altitude points up in the 3D view):

- ``world/vehicles/<sysid>``: Transform3D (position, attitude quaternion from roll, pitch,
  yaw); a static box and heading arrow as its marker, moved by that transform.
- ``world/vehicles/<sysid>/trail``: the drone's position at every PSO iteration (a line
  strip growing by one point per iteration); ``.../target``: its current PSO target. Both
  are drawn in the ``world`` frame, not the drone's.
- ``world/pso/gbest``, ``world/source_estimate`` (the fitted source and its plume's peak),
  ``world/true_maximum``, ``world/search_volume``, ``world/plume`` (static Mesh3D slice,
  vertex colours, ``concentration`` per vertex as an extra component; an unsteady plume's
  time average).
- ``world/filaments`` (an unsteady plume only): its filaments as points (radius half the
  kernel's sigma, colour its peak density), recomputed from the scenario at the drones'
  sim time, FILAMENT_RATE_HZ times per sim second.
- ``map/...``: the same fleet on a map (geodetic; gcs/live/rerun_map.py), drawn once the
  mission frame's origin is known (a ``scenario`` event's ``[origin]`` or an ``origin``
  event: ``{"lat", "lon", "alt"}``, degrees and metres AMSL, which a replayed log sends).
- ``metrics/<name>/<sysid>`` for concentration (the readings of samples.csv), altitude (m),
  roll, pitch, yaw (degrees), rotor_speeds (rad/s, one line per rotor);
  ``metrics/swarm/{spread,gbest,min_separation}``; ``events`` (TextLog).

Timelines: ``sim_time`` (s; a vehicle's own clock for its entities, as samples.csv, the
mission clock for the rest) and ``pso_iteration``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import defaultdict
from typing import Any

import numpy as np
import rerun as rr

from gcs.live.plume_slice import colour_ramp, plume_slice
from gcs.live.rerun_blueprint import default_blueprint
from gcs.live.rerun_map import MapLayer
from protocol.plume import FilamentPlume, plume_from_section
from protocol.scenario import ScenarioError, parse_scenario

__all__ = ["RerunLogger", "quaternion_xyzw"]

_PALETTE = [
    (230, 25, 75),
    (60, 180, 75),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
    (0, 128, 128),
]
_ATTITUDE = ("roll", "pitch", "yaw")
FILAMENT_RATE_HZ = 2.0  # world/filaments per sim second (about 0.4 kB of recording each)
log = logging.getLogger("plumefleet.rerun")


def quaternion_xyzw(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Body-to-NED rotation R = R_Z(yaw) R_Y(pitch) R_X(roll) of thesis (2.4) (the printed
    matrix; errata: its factor order is a typo) as (n, 4) xyzw quaternions."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def _colour(sysid: int) -> tuple[int, int, int]:
    return _PALETTE[(sysid - 1) % len(_PALETTE)]


class RerunLogger:
    """Writes mission events to one Rerun recording stream.

    Feed it with :meth:`log_batch` (a list of ``(kind, payload)``: kinds ``scenario``,
    ``vehicle``, ``samples``, ``iteration``, ``event``, ``summary``, payloads as in
    protocol/bus.py; and ``origin``, the mission frame's geodetic origin, from a replay).
    """

    def __init__(self, rec: rr.RecordingStream, flush_s: float = 0.5) -> None:
        self.rec = rec
        self.iteration = 0
        self.latest_position: dict[int, list[float]] = {}
        self.trails: dict[int, list[list[float]]] = defaultdict(list)
        self.targets: dict[int, tuple[float, ...]] = {}
        self.scenario_logged = False
        self.filaments: FilamentPlume | None = None  # an unsteady plume, drawn live
        self._filaments_next_t = 0.0
        self.flush_s = flush_s
        self._pending_states: dict[int, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
        self._pending_samples: dict[int, list[tuple[float, int, float]]] = defaultdict(list)
        self._pending_since: float | None = None
        self.rejected = 0
        self.map = MapLayer(rec, _colour)
        rec.log("world", rr.ViewCoordinates.FRD, static=True)

    # -- batches -----------------------------------------------------------------------------
    def log_batch(self, events: list[tuple[str, dict[str, Any]]]) -> None:
        """Log a batch in order. Vehicle states and readings wait in columns and go out
        together every ``flush_s`` wall seconds (few, large chunks: a small file and
        little work per drone); everything else is logged at once."""
        for kind, payload in events:
            try:
                self._log_one(kind, payload)
            except (TypeError, ValueError, KeyError, IndexError) as exc:
                # a payload of the right shape with wrong contents (another program on the
                # bus): skipped and counted, never the end of the view
                self.rejected += 1
                if self.rejected <= 5:
                    log.warning("%s payload skipped: %s: %s", kind, type(exc).__name__, exc)
        if self._pending_states or self._pending_samples:
            now = time.monotonic()
            if self._pending_since is None:
                self._pending_since = now
            if now - self._pending_since >= self.flush_s:
                self.flush()

    def _log_one(self, kind: str, payload: dict[str, Any]) -> None:
        if kind == "vehicle":
            float(payload["t"])  # checked before anything is kept: flush() must not fail
            np.asarray(payload["position_ned"], dtype=float).reshape(3)
            np.asarray(payload["attitude_rpy"], dtype=float).reshape(3)
            [float(w) for w in payload.get("rotor_speeds") or []]
            self._note_vehicle(payload)
            self._pending_states[int(payload["sysid"])].append((self.iteration, payload))
        elif kind == "samples":
            self._note_samples(payload)
        else:
            getattr(self, f"_on_{kind}", lambda _p: None)(payload)

    def flush(self) -> None:
        """Send the columns that wait."""
        for sysid, rows in self._pending_states.items():
            self._send_states(sysid, rows)
        for sysid, rows in self._pending_samples.items():
            self._send_samples(sysid, rows)
        self._pending_states.clear()
        self._pending_samples.clear()
        self._pending_since = None

    def _note_vehicle(self, state: dict[str, Any]) -> None:
        sysid = state["sysid"]
        if sysid not in self.latest_position:
            self._declare_vehicle(sysid)
        self.latest_position[sysid] = state["position_ned"]
        if self.filaments is not None:
            self._draw_filaments(float(state["t"]))
        target = state.get("target_ned")
        if target is not None and tuple(target) != self.targets.get(sysid):
            self.targets[sysid] = tuple(target)
            self._at(state["t"])
            self.rec.log(
                f"world/vehicles/{sysid}/target",
                rr.Points3D([target], radii=0.6, colors=[_colour(sysid)]),
            )

    def _draw_filaments(self, t: float) -> None:
        """``world/filaments`` at a drone's sim time ``t``, when FILAMENT_RATE_HZ allows: the
        drone whose clock runs ahead draws them (another takes over if it falls silent)."""
        if not t >= self._filaments_next_t:
            return
        self._filaments_next_t = t + 1.0 / FILAMENT_RATE_HZ
        centres, sigmas = self.filaments.filaments(t)  # type: ignore[union-attr]
        self._at(t)
        self.rec.log(
            "world/filaments",
            rr.Points3D(centres, radii=0.5 * sigmas, colors=colour_ramp(sigmas**-3.0)),
        )

    def _at(self, t: float) -> None:
        self.rec.set_time("sim_time", duration=t)
        self.rec.set_time("pso_iteration", sequence=self.iteration)

    # -- one drone ---------------------------------------------------------------------------
    def _declare_vehicle(self, sysid: int) -> None:
        colour = _colour(sysid)
        base = f"world/vehicles/{sysid}"
        self.rec.log(
            base,
            rr.Boxes3D(
                half_sizes=[[1.2, 1.2, 0.3]],
                colors=[colour],
                labels=[str(sysid)],
                fill_mode="solid",
            ),
            rr.Arrows3D(vectors=[[3.0, 0.0, 0.0]], colors=[colour]),
            static=True,
        )
        for child in ("trail", "target"):  # drawn in the world frame, not the drone's
            self.rec.log(f"{base}/{child}", rr.CoordinateFrame("tf#/world"), static=True)
        for name in ("concentration", "altitude", *_ATTITUDE):
            self.rec.log(
                f"metrics/{name}/{sysid}",
                rr.SeriesLines(names=f"drone {sysid}", colors=[colour]),
                static=True,
            )
        self.rec.log(
            f"metrics/rotor_speeds/{sysid}",
            rr.SeriesLines(names=[f"{sysid} w{i}" for i in range(1, 5)]),
            static=True,
        )

    def _send_states(self, sysid: int, rows: list[tuple[int, dict[str, Any]]]) -> None:
        t = np.array([p["t"] for _, p in rows])
        indexes = [
            rr.TimeColumn("sim_time", duration=t),
            rr.TimeColumn("pso_iteration", sequence=[k for k, _ in rows]),
        ]
        pos = np.array([p["position_ned"] for _, p in rows], dtype=float)
        rpy = np.array([p["attitude_rpy"] for _, p in rows], dtype=float)
        send = self.rec.send_columns
        send(
            f"world/vehicles/{sysid}",
            indexes=indexes,
            columns=rr.Transform3D.columns(translation=pos, quaternion=quaternion_xyzw(*rpy.T)),
        )
        self.map.send_states(sysid, indexes, t, pos)
        send(
            f"metrics/altitude/{sysid}",
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=-pos[:, 2]),
        )
        for i, name in enumerate(_ATTITUDE):
            send(
                f"metrics/{name}/{sysid}",
                indexes=indexes,
                columns=rr.Scalars.columns(scalars=np.degrees(rpy[:, i])),
            )
        rotors = [p.get("rotor_speeds") or [] for _, p in rows]
        if all(len(r) == 4 for r in rotors):
            send(
                f"metrics/rotor_speeds/{sysid}",
                indexes=indexes,
                columns=rr.Scalars.columns(scalars=np.array(rotors, dtype=float)),
            )

    def _note_samples(self, payload: dict[str, Any]) -> None:
        sysid = int(payload["sysid"])
        t = [float(v) for v in payload["t"]]
        values = [float(v) for v in payload["concentration"]]
        if len(values) != len(t):
            raise ValueError("t and concentration differ in length")
        if not t:
            return
        if sysid not in self.latest_position:
            last = np.asarray(payload["position_ned"][-1], dtype=float).reshape(3)
            self._declare_vehicle(sysid)
            self.latest_position[sysid] = last.tolist()
        rows = zip(t, [self.iteration] * len(t), values, strict=True)
        self._pending_samples[sysid].extend(rows)

    def _send_samples(self, sysid: int, rows: list[tuple[float, int, float]]) -> None:
        t, k, value = (np.asarray(col, dtype=float) for col in zip(*rows, strict=True))
        self.rec.send_columns(
            f"metrics/concentration/{sysid}",
            indexes=[
                rr.TimeColumn("sim_time", duration=t),
                rr.TimeColumn("pso_iteration", sequence=k.astype(np.int64)),
            ],
            columns=rr.Scalars.columns(scalars=value),
        )

    # -- the swarm ---------------------------------------------------------------------------
    def _on_iteration(self, state: dict[str, Any]) -> None:
        self.iteration = int(state["iteration"])
        self._at(state["t"])
        for sysid, position in self.latest_position.items():
            trail = self.trails[sysid]
            trail.append(list(position))
            self.rec.log(
                f"world/vehicles/{sysid}/trail",
                rr.LineStrips3D([trail], radii=0.15, colors=[_colour(sysid)]),
            )
        gbest = state["gbest_position_ned"]
        if gbest is not None and all(v is not None for v in gbest):
            self.rec.log(
                "world/pso/gbest",
                rr.Points3D([gbest], radii=1.0, colors=[255, 215, 0], labels=["global best"]),
            )
        for name, key in (
            ("spread", "spread_m"),
            ("gbest", "gbest_concentration"),
            ("min_separation", "min_separation_m"),
        ):
            value = state.get(key)
            if value is not None and math.isfinite(value):
                self.rec.log(f"metrics/swarm/{name}", rr.Scalars(value))

    def _on_event(self, event: dict[str, Any]) -> None:
        self._at(event["t"])
        text = event["text"]
        level = (
            rr.TextLogLevel.WARN
            if any(w in text for w in ("fail", "lost", "no conv"))
            else (rr.TextLogLevel.INFO)
        )
        self.rec.log("events", rr.TextLog(text, level=level))

    def _on_origin(self, origin: dict[str, Any]) -> None:
        self.map.set_origin(origin["lat"], origin["lon"], origin["alt"])

    def _on_scenario(self, payload: dict[str, Any]) -> None:
        if self.scenario_logged:
            return
        try:
            scenario = parse_scenario(payload["scenario"], payload["source"])
        except (ScenarioError, TypeError, AttributeError):
            return  # a foreign scenario on the bus: no plume drawn, the rest still is
        self.scenario_logged = True
        self.rec.send_blueprint(default_blueprint(scenario))  # the camera on its volume
        self.map.set_origin(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
        plume = plume_from_section(scenario.plume)
        self.filaments = plume if isinstance(plume, FilamentPlume) else None
        field = plume_slice(scenario)
        self.rec.log(
            "world/plume",
            rr.Mesh3D(
                vertex_positions=field.vertices_ned,
                triangle_indices=field.triangles,
                vertex_colors=colour_ramp(field.concentration),
            ),
            rr.AnyValues(concentration=field.concentration),
            static=True,
        )
        lo, hi = np.array(scenario.search.min_ned), np.array(scenario.search.max_ned)
        self.rec.log(
            "world/search_volume",
            rr.Boxes3D(
                centers=[(lo + hi) / 2],
                half_sizes=[np.maximum((hi - lo) / 2, 0.05)],
                colors=[(200, 200, 200)],
            ),
            static=True,
        )
        self.map.log_search_volume(lo, hi)
        self.map.log_marker("plume_source", scenario.plume.source_ned, (0, 200, 255), True)

    def _on_summary(self, summary: dict[str, Any]) -> None:
        self._at(summary.get("sim_time_s") or 0.0)
        truth = summary.get("true_max_position_ned")
        if truth:
            self.rec.log(
                "world/true_maximum",
                rr.Points3D([truth], radii=0.8, colors=[255, 255, 255], labels=["true maximum"]),
                static=True,
            )
            self.map.log_marker("true_maximum", truth, (255, 255, 255), static=True)
        est = summary.get("source_estimate")
        if est:
            self.map.log_marker("source_estimate", est["position_ned"], (255, 80, 0))
            self.rec.log(
                "world/source_estimate",
                rr.Points3D(
                    [est["position_ned"], est["max_position_ned"]],
                    radii=1.0,
                    colors=[(255, 80, 0), (255, 160, 0)],
                    labels=["fitted source", "fitted peak"],
                ),
            )
        err = summary.get("error_m")
        self.rec.log(
            "events",
            rr.TextLog(
                f"summary: converged {summary['converged']}, {summary['iterations']} iterations, "
                f"error {err if err is None else round(err, 3)} m",
                level=rr.TextLogLevel.INFO,
            ),
        )
