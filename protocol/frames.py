"""Frames and units: the mission's NED frame and WGS-84 positions.

Local NED offsets from an origin use the same flat-earth approximation ArduPilot uses for
its location offsets (spherical earth, east scaled by cos(latitude)); it is accurate to
centimetres over the few hundred metres a mission spans.
"""

from __future__ import annotations

import math

__all__ = ["EARTH_RADIUS_M", "geodetic_from_ned", "ned_from_geodetic"]

EARTH_RADIUS_M = 6378137.0
_RAD_PER_DEG = math.pi / 180.0  # math.radians' own factor
_DEG_PER_RAD = 180.0 / math.pi  # math.degrees' own factor


def geodetic_from_ned(
    origin: tuple[float, float, float], n: float, e: float, d: float
) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a NED offset (m) from ``origin`` (lat, lon, alt).
    ``n``, ``e`` and ``d`` may be numpy arrays of one shape (then so is the position)."""
    lat0, lon0, alt0 = origin
    lat = lat0 + n / EARTH_RADIUS_M * _DEG_PER_RAD  # = math.degrees(...), bit for bit
    lon = lon0 + e / (EARTH_RADIUS_M * math.cos(math.radians(lat0))) * _DEG_PER_RAD
    return lat, lon, alt0 - d


def ned_from_geodetic(
    origin: tuple[float, float, float], lat: float, lon: float, alt: float
) -> tuple[float, float, float]:
    """NED offset (m) of (lat deg, lon deg, alt m AMSL) from ``origin``; inverse of the above.
    ``lat``, ``lon`` and ``alt`` may be numpy arrays of one shape (then so is the offset)."""
    lat0, lon0, alt0 = origin
    n = (lat - lat0) * _RAD_PER_DEG * EARTH_RADIUS_M  # = math.radians(lat - lat0), bit for bit
    e = (lon - lon0) * _RAD_PER_DEG * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return n, e, alt0 - alt
