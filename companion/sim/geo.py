"""Local NED <-> WGS-84 conversions, the way PX4 does them.

PX4 (lib/geo MapProjection) maps its local frame to latitude/longitude with an azimuthal
equidistant projection about the local origin on a sphere of radius 6371 km; altitude is
``origin_alt - z``. Using the same projection keeps the simulator's GLOBAL_POSITION_INT
consistent with what a client computes from LOCAL_POSITION_NED and GPS_GLOBAL_ORIGIN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.constants import GeoPoint  # re-exported: the one WGS-84 point type

EARTH_RADIUS = 6371000.0  # m, CONSTANTS_RADIUS_OF_EARTH in PX4


@dataclass(frozen=True)
class LocalProjection:
    """Azimuthal equidistant projection about ``origin`` (north = x, east = y, down = z)."""

    origin: GeoPoint

    def to_geo(self, north: float, east: float, down: float) -> GeoPoint:
        lat0 = math.radians(self.origin.lat)
        lon0 = math.radians(self.origin.lon)
        x = north / EARTH_RADIUS
        y = east / EARTH_RADIUS
        c = math.hypot(x, y)
        if c > 1e-12:
            sin_c, cos_c = math.sin(c), math.cos(c)
            lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
            lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
        else:
            lat, lon = lat0, lon0
        return GeoPoint(math.degrees(lat), math.degrees(lon), self.origin.alt - down)

    def to_local(self, point: GeoPoint) -> tuple[float, float, float]:
        lat0 = math.radians(self.origin.lat)
        lon0 = math.radians(self.origin.lon)
        lat = math.radians(point.lat)
        dlon = math.radians(point.lon) - lon0
        arg = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * math.cos(dlon)
        c = math.acos(max(-1.0, min(1.0, arg)))
        k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
        north = (
            k
            * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon))
            * EARTH_RADIUS
        )
        east = k * math.cos(lat) * math.sin(dlon) * EARTH_RADIUS
        return north, east, self.origin.alt - point.alt


def offset(origin: GeoPoint, north: float, east: float, up: float = 0.0) -> GeoPoint:
    """The point ``north``/``east``/``up`` metres from ``origin``."""
    return LocalProjection(origin).to_geo(north, east, -up)
