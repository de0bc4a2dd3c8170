"""in_vehicle_frame: the same flight in a vehicle's local NED frame, exact at every t."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.mission import load_mission
from companion.mission.frames import mission_to_vehicle_ned, mission_to_vehicle_rotation, ned_to_geodetic
from companion.mission.model import GeoPoint
from companion.plan.planner import plan_mission
from companion.plan.trajectory import VehicleTrajectory, in_vehicle_frame
from companion.scvx.problems.trajectory import G_NED

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-9


@pytest.fixture(scope="module")
def planned():
    mission = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    plan = plan_mission(mission)
    assert plan.feasible
    return mission.origin, plan.trajectories["alpha"]


def _hand_built() -> VehicleTrajectory:
    """A ZOH trajectory with uneven node spacing and non-trivial thrust, integrated exactly."""
    rng = np.random.default_rng(7)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 0.9, size=11))])
    a = rng.normal(0.0, 3.0, size=(t.size, 3)) - G_NED  # specific thrust around hover
    a[0] = a[1]
    p = np.zeros((t.size, 3))
    v = np.zeros((t.size, 3))
    p[0], v[0] = [1.0, -2.0, -3.0], [0.5, 0.2, -0.1]
    for i in range(1, t.size):
        s = t[i] - t[i - 1]
        acc = a[i] + G_NED
        p[i] = p[i - 1] + v[i - 1] * s + acc * s * s / 2
        v[i] = v[i - 1] + acc * s
    return VehicleTrajectory("hand", t, p, v, a)


MISSION_ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
#: vehicle origins a few hundred metres (and one a few km) from the mission origin
VEHICLE_OFFSETS = [(300.0, -250.0, 12.0), (-420.0, 180.0, -3.5), (2500.0, 4000.0, 30.0)]


def _times(tr: VehicleTrajectory) -> np.ndarray:
    rng = np.random.default_rng(3)
    between = rng.uniform(tr.t[0], tr.t[-1], size=400)
    mids = 0.5 * (tr.t[1:] + tr.t[:-1])
    # before the start and after the end too (both hold their end, at hover)
    return np.sort(
        np.concatenate([between, mids, tr.t, [tr.t[-1] - 1e-9, -2.0, -1e-9, tr.t[-1] + 1e-9, tr.t[-1] + 7.0]])
    )


def _check_transformed(tr: VehicleTrajectory, mission_origin: GeoPoint, vehicle_origin: GeoPoint):
    R = mission_to_vehicle_rotation(mission_origin, vehicle_origin)
    out = in_vehicle_frame(tr, mission_origin, vehicle_origin)
    times = _times(tr)
    ref = tr.sample(times)
    got = out.sample(times)
    np.testing.assert_array_equal(got.t, ref.t)
    np.testing.assert_allclose(
        got.position, mission_to_vehicle_ned(ref.position, mission_origin, vehicle_origin), rtol=0, atol=TOL
    )
    np.testing.assert_allclose(got.velocity, ref.velocity @ R.T, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.accel_setpoint, ref.accel_setpoint @ R.T, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.thrust_accel, ref.accel_setpoint @ R.T - G_NED, rtol=0, atol=TOL)
    # node arrays too, and the same nodes
    np.testing.assert_array_equal(out.t, tr.t)
    assert out.name == tr.name
    np.testing.assert_allclose(out.accel_setpoint, tr.accel_setpoint @ R.T, rtol=0, atol=TOL)
    # outside [0, T] the result holds the ends, like the original
    ends = out.sample([-1.0, tr.final_time + 5.0])
    np.testing.assert_allclose(
        ends.position,
        mission_to_vehicle_ned(tr.sample([0.0, tr.final_time]).position, mission_origin, vehicle_origin),
        rtol=0,
        atol=TOL,
    )
    return R, out


@pytest.mark.parametrize("offset", VEHICLE_OFFSETS)
def test_planned_trajectory_in_a_distant_vehicle_frame(planned, offset):
    mission_origin, tr = planned
    vehicle_origin = ned_to_geodetic(np.array(offset), mission_origin)
    R, out = _check_transformed(tr, mission_origin, vehicle_origin)
    # the test means something: the tangent planes really are rotated, so ignoring the
    # rotation (or the shift) would be caught at the tolerance used
    assert np.max(np.abs(R - np.eye(3))) > 1e-6
    assert np.max(np.abs(out.velocity - tr.velocity)) > 1e-6
    # the vehicle origin, written in the mission frame, is the vehicle frame's zero
    np.testing.assert_allclose(
        mission_to_vehicle_ned(np.array(offset), mission_origin, vehicle_origin),
        np.zeros(3),
        rtol=0,
        atol=1e-6,
    )


@pytest.mark.parametrize("offset", VEHICLE_OFFSETS)
def test_hand_built_trajectory_in_a_distant_vehicle_frame(offset):
    tr = _hand_built()
    vehicle_origin = ned_to_geodetic(np.array(offset), MISSION_ORIGIN)
    _check_transformed(tr, MISSION_ORIGIN, vehicle_origin)


def test_planned_trajectory_samples_are_continuous_at_nodes(planned):
    """Sanity of the sampling the transform relies on: exact at the nodes themselves."""
    mission_origin, tr = planned
    out = in_vehicle_frame(
        tr, mission_origin, ned_to_geodetic(np.array([300.0, -250.0, 12.0]), mission_origin)
    )
    at_nodes = out.sample(out.t)
    np.testing.assert_allclose(at_nodes.position, out.position, rtol=0, atol=TOL)
    np.testing.assert_allclose(at_nodes.velocity, out.velocity, rtol=0, atol=TOL)


@pytest.mark.parametrize("which", ["planned", "hand"])
def test_same_origin_is_identity(planned, which):
    origin, tr = planned if which == "planned" else (MISSION_ORIGIN, _hand_built())
    out = in_vehicle_frame(tr, origin, GeoPoint(origin.lat, origin.lon, origin.alt))
    np.testing.assert_allclose(out.position, tr.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.velocity, tr.velocity, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.thrust_accel, tr.thrust_accel, rtol=0, atol=1e-12)
    times = _times(tr)
    a, b = out.sample(times), tr.sample(times)
    np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.accel_setpoint, b.accel_setpoint, rtol=0, atol=1e-12)


def test_input_trajectory_is_not_modified(planned):
    mission_origin, tr = planned
    before = [arr.copy() for arr in (tr.t, tr.position, tr.velocity, tr.thrust_accel)]
    out = in_vehicle_frame(tr, mission_origin, ned_to_geodetic(np.array([300.0, 0.0, 0.0]), mission_origin))
    for old, new in zip(before, (tr.t, tr.position, tr.velocity, tr.thrust_accel)):
        np.testing.assert_array_equal(old, new)
    out.t[0] = -99.0  # the result owns its arrays
    assert tr.t[0] == before[0][0]


def test_round_trip_back_to_the_mission_frame(planned):
    mission_origin, tr = planned
    vehicle_origin = ned_to_geodetic(np.array([-420.0, 180.0, -3.5]), mission_origin)
    back = in_vehicle_frame(
        in_vehicle_frame(tr, mission_origin, vehicle_origin), vehicle_origin, mission_origin
    )
    np.testing.assert_allclose(back.position, tr.position, rtol=0, atol=1e-8)
    np.testing.assert_allclose(back.velocity, tr.velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.thrust_accel, tr.thrust_accel, rtol=0, atol=1e-9)
