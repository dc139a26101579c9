"""The fleet on a map: the geodetic half of the Rerun view (DESIGN.md "Rerun").

Everything the 3D view draws in the mission frame (NED metres from the scenario's origin)
that a map can show is drawn again under ``map/`` as WGS-84 latitude and longitude, for
Rerun's MapView:

- ``map/vehicles/<sysid>``: GeoPoints, one per vehicle state (the same columns, on the
  same timelines, as ``world/vehicles/<sysid>``);
- ``map/vehicles/<sysid>/trail``: GeoLineStrings, the track so far: a point each time the
  vehicle has moved TRAIL_STEP_M or TRAIL_EVERY_S sim seconds have passed, redrawn when its
  states are sent (the 3D trail grows per PSO iteration; a replayed log has none);
- ``map/search_volume`` (the search box's outline), ``map/plume_source`` (the emission
  point), ``map/true_maximum``, ``map/source_estimate``.

Nothing is drawn until the origin is known: the scenario's ``[origin]``, or a replayed
log's first geodetic position (the ``origin`` event).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
import rerun as rr

from protocol.frames import geodetic_from_ned

__all__ = ["TRAIL_EVERY_S", "TRAIL_STEP_M", "MapLayer"]

TRAIL_STEP_M = 1.0  # a trail point each time a vehicle has moved this far ...
TRAIL_EVERY_S = 5.0  # ... or this many sim seconds have passed (a hover still shows)
VEHICLE_RADIUS = rr.Radius.ui_points(7.0)  # a vehicle's dot, any zoom
MARKER_RADIUS = rr.Radius.ui_points(10.0)


class MapLayer:
    """Draws NED positions on ``map/`` once :meth:`set_origin` has been told the origin.

    ``colour`` gives a vehicle's colour from its sysid (the 3D view's)."""

    def __init__(self, rec: rr.RecordingStream, colour) -> None:
        self.rec = rec
        self.colour = colour
        self.origin: tuple[float, float, float] | None = None
        self._declared: set[int] = set()
        self._trails: dict[int, list[tuple[float, float]]] = defaultdict(list)
        self._trail_last: dict[int, tuple[float, np.ndarray]] = {}

    def set_origin(self, lat: float, lon: float, alt: float) -> None:
        """The mission frame's origin (degrees, metres AMSL); the first one told stays (a
        replayed log's and a scenario's agree, and a moved origin would tear the tracks)."""
        values = (float(lat), float(lon), float(alt))
        if not all(math.isfinite(v) for v in values) or not (
            -90.0 <= values[0] <= 90.0 and -180.0 <= values[1] <= 180.0
        ):
            raise ValueError(f"origin {values} is not a WGS-84 position")
        if self.origin is None:
            self.origin = values

    def lat_lon(self, ned: np.ndarray) -> np.ndarray:
        """(n, 2) latitude, longitude (degrees) of (n, 3) NED positions (m)."""
        lat, lon, _ = geodetic_from_ned(self.origin, ned[:, 0], ned[:, 1], ned[:, 2])
        return np.stack([lat, lon], axis=-1)

    def send_states(self, sysid: int, indexes: list, t: np.ndarray, ned: np.ndarray) -> None:
        """A vehicle's states as columns (``indexes`` the 3D view's time columns), and its
        trail extended by what they add."""
        if self.origin is None:
            return
        path = f"map/vehicles/{sysid}"
        if sysid not in self._declared:
            self._declared.add(sysid)
            self.rec.log(
                path,
                rr.GeoPoints.from_fields(radii=VEHICLE_RADIUS, colors=[self.colour(sysid)]),
                static=True,
            )
        latlon = self.lat_lon(ned)
        self.rec.send_columns(path, indexes=indexes, columns=rr.GeoPoints.columns(positions=latlon))
        if self._extend_trail(sysid, t, ned, latlon):
            self.rec.log(
                f"{path}/trail",
                rr.GeoLineStrings(
                    lat_lon=[self._trails[sysid]],
                    colors=[self.colour(sysid)],
                    radii=rr.Radius.ui_points(2.0),
                ),
            )

    def _extend_trail(self, sysid: int, t: np.ndarray, ned: np.ndarray, latlon: np.ndarray):
        """Add the states that moved TRAIL_STEP_M or came TRAIL_EVERY_S after the last trail
        point; True when any was added."""
        trail = self._trails[sysid]
        added = False
        for i in range(len(t)):
            last = self._trail_last.get(sysid)
            if (
                last is None
                or t[i] - last[0] >= TRAIL_EVERY_S
                or np.linalg.norm(ned[i] - last[1]) >= TRAIL_STEP_M
            ):
                self._trail_last[sysid] = (float(t[i]), ned[i].copy())
                trail.append((float(latlon[i, 0]), float(latlon[i, 1])))
                added = True
        return added

    def log_search_volume(self, lo: Sequence[float], hi: Sequence[float]) -> None:
        """The search box's outline seen from above (north-east rectangle), static."""
        if self.origin is None:
            return
        n0, e0, n1, e1 = lo[0], lo[1], hi[0], hi[1]
        corners = np.array([[n0, e0, 0], [n0, e1, 0], [n1, e1, 0], [n1, e0, 0], [n0, e0, 0]])
        self.rec.log(
            "map/search_volume",
            rr.GeoLineStrings(
                lat_lon=[self.lat_lon(corners.astype(float))],
                colors=[(200, 200, 200)],
                radii=rr.Radius.ui_points(1.5),
            ),
            static=True,
        )

    def log_marker(
        self, name: str, ned: Sequence[float], colour: tuple[int, int, int], static: bool = False
    ) -> None:
        """One point ``map/<name>`` at NED ``ned``."""
        if self.origin is None:
            return
        self.rec.log(
            f"map/{name}",
            rr.GeoPoints(
                lat_lon=self.lat_lon(np.asarray([ned], dtype=float)),
                radii=MARKER_RADIUS,
                colors=[colour],
            ),
            static=static,
        )
