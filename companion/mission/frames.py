"""Frames: geodetic (WGS-84) <-> local NED tangent planes, and mission frame -> vehicle frame.

A mission is written in its own NED frame (metres from ``Mission.origin``); each autopilot flies
in its own local NED frame (metres from its GPS_GLOBAL_ORIGIN / HOME_POSITION). The two
origins are different points, and their tangent planes are *rotated* relative to each other by
about the angle between the two verticals: 1 km apart ~ 0.16 mrad, i.e. ~ 3 mm of error per
20 m of trajectory if ignored, growing linearly with distance. Everything here goes through
Earth-centred, Earth-fixed (ECEF) coordinates, so it is exact up to floating point (well below
a millimetre over tens of km) and the rotation is handled, not neglected.

Altitudes: ``GeoPoint.alt`` is used as the height above the WGS-84 ellipsoid. Autopilots report
their origin altitude AMSL; as long as the mission origin and the vehicle origins use the same
altitude reference, the difference between AMSL and ellipsoidal height (the geoid undulation,
tens of metres) is the same for both to within centimetres per kilometre and cancels out.

All functions are pure; arrays of points have shape (..., 3).
"""

from __future__ import annotations

import math

import numpy as np

from .model import GeoPoint

__all__ = [
    "WGS84_A",
    "WGS84_F",
    "WGS84_E2",
    "geodetic_to_ecef",
    "ecef_to_geodetic",
    "ecef_to_ned_rotation",
    "geodetic_to_ned",
    "ned_to_geodetic",
    "ned_offset",
    "mission_to_vehicle_rotation",
    "mission_to_vehicle_ned",
]

#: WGS-84 semi-major axis, m.
WGS84_A = 6378137.0
#: WGS-84 flattening.
WGS84_F = 1.0 / 298.257223563
#: WGS-84 first eccentricity squared.
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(point: GeoPoint) -> np.ndarray:
    """ECEF position (m) of a WGS-84 point."""
    lat, lon = math.radians(point.lat), math.radians(point.lon)
    n = _prime_vertical_radius(lat)
    cos_lat = math.cos(lat)
    return np.array(
        [
            (n + point.alt) * cos_lat * math.cos(lon),
            (n + point.alt) * cos_lat * math.sin(lon),
            (n * (1.0 - WGS84_E2) + point.alt) * math.sin(lat),
        ]
    )


def ecef_to_geodetic(xyz: np.ndarray) -> GeoPoint:
    """WGS-84 point of an ECEF position (m).

    Fixed-point iteration on latitude using the form of the height equation that stays well
    conditioned at the poles (no division by cos(lat)); converges to < 1e-12 rad in a few steps
    for any point near the Earth's surface.
    """
    x, y, z = (float(c) for c in xyz)
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))  # start: the geocentric-ish guess
    for _ in range(20):
        n = _prime_vertical_radius(lat)
        new_lat = math.atan2(z + WGS84_E2 * n * math.sin(lat), p)
        if abs(new_lat - lat) < 1e-15:
            lat = new_lat
            break
        lat = new_lat
    n = _prime_vertical_radius(lat)
    alt = p * math.cos(lat) + (z + WGS84_E2 * n * math.sin(lat)) * math.sin(lat) - n
    return GeoPoint(lat=math.degrees(lat), lon=math.degrees(lon), alt=alt)


def _prime_vertical_radius(lat_rad: float) -> float:
    return WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(lat_rad) ** 2)


def ecef_to_ned_rotation(origin: GeoPoint) -> np.ndarray:
    """3x3 matrix R with ``ned = R @ (ecef - ecef(origin))``; rows are the N, E, D axes."""
    lat, lon = math.radians(origin.lat), math.radians(origin.lon)
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    return np.array(
        [
            [-sl * co, -sl * so, cl],  # north
            [-so, co, 0.0],  # east
            [-cl * co, -cl * so, -sl],  # down
        ]
    )


def geodetic_to_ned(point: GeoPoint, origin: GeoPoint) -> np.ndarray:
    """Position of ``point`` in the NED tangent frame at ``origin``, m, shape (3,)."""
    return ecef_to_ned_rotation(origin) @ (geodetic_to_ecef(point) - geodetic_to_ecef(origin))


def ned_to_geodetic(ned: np.ndarray, origin: GeoPoint) -> GeoPoint:
    """The WGS-84 point at NED position ``ned`` (m, shape (3,)) of the frame at ``origin``."""
    ecef = geodetic_to_ecef(origin) + ecef_to_ned_rotation(origin).T @ np.asarray(ned, float)
    return ecef_to_geodetic(ecef)


def ned_offset(from_origin: GeoPoint, to_origin: GeoPoint) -> np.ndarray:
    """Where ``from_origin``'s zero is, in ``to_origin``'s NED frame, m.

    ``p + ned_offset(mission.origin, vehicle_origin)`` maps a mission-frame point ``p`` to the
    vehicle frame *neglecting the rotation between the two tangent planes* (see the module
    docstring for its size); :func:`mission_to_vehicle_ned` is the exact mapping.
    """
    return geodetic_to_ned(from_origin, to_origin)


def mission_to_vehicle_rotation(mission_origin: GeoPoint, vehicle_origin: GeoPoint) -> np.ndarray:
    """3x3 rotation taking directions (velocities, accelerations) from the mission NED frame to
    the vehicle NED frame: ``v_vehicle = R @ v_mission``. Identity when the origins coincide."""
    return ecef_to_ned_rotation(vehicle_origin) @ ecef_to_ned_rotation(mission_origin).T


def mission_to_vehicle_ned(p: np.ndarray, mission_origin: GeoPoint, vehicle_origin: GeoPoint) -> np.ndarray:
    """Mission-frame NED position(s) ``p`` (shape (..., 3)) in the vehicle's NED frame, exactly.

    Goes mission NED -> ECEF -> vehicle NED: ``R_v @ (R_m.T @ p + ecef_m - ecef_v)``. Swap the
    two origins for the inverse (vehicle frame -> mission frame, e.g. for telemetry).
    """
    points = np.asarray(p, dtype=float)
    rotation = mission_to_vehicle_rotation(mission_origin, vehicle_origin)
    offset = ned_offset(mission_origin, vehicle_origin)
    return points @ rotation.T + offset
