"""Tests for companion.mission.frames: WGS-84 <-> NED and mission frame -> vehicle frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission.frames import (
    ecef_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_ned,
    mission_to_vehicle_ned,
    mission_to_vehicle_rotation,
    ned_offset,
    ned_to_geodetic,
)
from companion.mission.model import GeoPoint

ZURICH = GeoPoint(47.397742, 8.545594, 488.0)  # the PX4 SITL default home


def _close_geo(a: GeoPoint, b: GeoPoint, metres: float = 1e-6) -> None:
    # 1e-9 deg of latitude ~ 0.1 mm
    assert a.lat == pytest.approx(b.lat, abs=metres * 1e-5)
    assert a.lon == pytest.approx(b.lon, abs=metres * 1e-5)
    assert a.alt == pytest.approx(b.alt, abs=metres)


def test_origin_maps_to_zero() -> None:
    np.testing.assert_allclose(geodetic_to_ned(ZURICH, ZURICH), np.zeros(3), atol=1e-9)


def test_known_ecef() -> None:
    # On the equator at the prime meridian, ECEF x is the semi-major axis.
    np.testing.assert_allclose(geodetic_to_ecef(GeoPoint(0, 0, 0)), [6378137.0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(GeoPoint(90, 0, 0)), [0, 0, 6356752.314245], atol=1e-5)


@pytest.mark.parametrize(
    "point",
    [
        GeoPoint(0.0, 0.0, 0.0),
        GeoPoint(47.397742, 8.545594, 488.0),
        GeoPoint(-33.9, 151.2, -20.0),
        GeoPoint(89.9999, -120.0, 3000.0),
        GeoPoint(-89.5, 179.9, 10.0),
    ],
)
def test_ecef_round_trip(point: GeoPoint) -> None:
    _close_geo(ecef_to_geodetic(geodetic_to_ecef(point)), point)


@pytest.mark.parametrize("ned", [(0, 0, 0), (20, -1, -3), (1500.0, -2300.0, -120.0), (-5e4, 3e4, 10)])
def test_ned_round_trip(ned: tuple) -> None:
    back = geodetic_to_ned(ned_to_geodetic(np.array(ned, float), ZURICH), ZURICH)
    np.testing.assert_allclose(back, ned, atol=1e-6)


def test_one_degree_north_is_about_111_km() -> None:
    north = GeoPoint(ZURICH.lat + 1.0, ZURICH.lon, ZURICH.alt)
    n, e, d = geodetic_to_ned(north, ZURICH)
    assert 111.0e3 < n < 111.4e3
    assert abs(e) < 1e-6
    # The Earth curves away below the tangent plane: about n^2 / (2 R) ~ 1 km down.
    assert d == pytest.approx(n * n / (2 * 6.371e6), rel=0.02)


def test_east_scales_with_cos_latitude() -> None:
    east = GeoPoint(ZURICH.lat, ZURICH.lon + 0.01, ZURICH.alt)
    n, e, _ = geodetic_to_ned(east, ZURICH)
    expected = math.radians(0.01) * 6.389e6 * math.cos(math.radians(ZURICH.lat))
    assert e == pytest.approx(expected, rel=2e-3)
    assert abs(n) < 0.1  # only the tiny meridian convergence


def test_altitude_up_is_negative_down() -> None:
    above = GeoPoint(ZURICH.lat, ZURICH.lon, ZURICH.alt + 10.0)
    np.testing.assert_allclose(geodetic_to_ned(above, ZURICH), [0, 0, -10.0], atol=1e-8)


def test_ned_offset_between_two_origins() -> None:
    # The vehicle's origin is 5 m north and 2 m higher than the mission's: the mission's zero
    # is 5 m south and 2 m below it in the vehicle frame.
    # (Not exactly: the vehicle's plane is tilted by 5 m / 6371 km, a few micrometres here.)
    vehicle = ned_to_geodetic(np.array([5.0, 0.0, -2.0]), ZURICH)
    np.testing.assert_allclose(ned_offset(ZURICH, vehicle), [-5.0, 0.0, 2.0], atol=1e-5)
    np.testing.assert_allclose(ned_offset(vehicle, ZURICH), [5.0, 0.0, -2.0], atol=1e-9)


def test_mission_to_vehicle_is_exact_and_handles_rotation() -> None:
    # Two origins ~5 km apart: the tangent planes are rotated by ~0.8 mrad.
    vehicle = ned_to_geodetic(np.array([3000.0, -4000.0, 30.0]), ZURICH)
    p = np.array([[20.0, -1.0, -3.0], [200.0, 150.0, -40.0]])
    exact = np.array([geodetic_to_ned(ned_to_geodetic(q, ZURICH), vehicle) for q in p])
    got = mission_to_vehicle_ned(p, ZURICH, vehicle)
    np.testing.assert_allclose(got, exact, atol=1e-6)
    # A pure shift would be off by about |p| * angle (cm here): the rotation matters.
    shifted = p + ned_offset(ZURICH, vehicle)
    assert np.linalg.norm(shifted[1] - exact[1]) > 0.05
    # And back again.
    np.testing.assert_allclose(mission_to_vehicle_ned(got, vehicle, ZURICH), p, atol=1e-6)


def test_rotation_is_orthonormal_and_identity_for_same_origin() -> None:
    vehicle = ned_to_geodetic(np.array([3000.0, -4000.0, 30.0]), ZURICH)
    r = mission_to_vehicle_rotation(ZURICH, vehicle)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(mission_to_vehicle_rotation(ZURICH, ZURICH), np.eye(3), atol=1e-15)


def test_single_point_shape() -> None:
    out = mission_to_vehicle_ned([1.0, 2.0, 3.0], ZURICH, ZURICH)
    assert out.shape == (3,)
    np.testing.assert_allclose(out, [1.0, 2.0, 3.0], atol=1e-9)
