"""The setpoint guard at the socket, the type_mask constants, and the flight-mode tables."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.constants import GRAVITY as G
from companion.mavlink.modes import (
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    CopterMode,
    Px4AutoSubMode,
    Px4MainMode,
    Px4Mode,
    copter_mode_name,
    px4_custom_mode,
    px4_decode_custom_mode,
)
from companion.mavlink.setpoint import (
    LIMIT_SLACK,
    MASK_POS_VEL_ACC,
    MASK_TRAJECTORY,
    MAX_SETPOINT_DISTANCE_M,
    LocalSetpoint,
    PositionTargetTypeMask,
    SetpointLimits,
    setpoint_problem,
    type_mask_for,
)

LIMITS = SetpointLimits(max_speed=8.0, max_thrust_accel=15.0, gravity=G)
ZERO = (0.0, 0.0, 0.0)
NAN = float("nan")
INF = float("inf")


# ----------------------------------------------------------------------------- the guard


def test_hover_passes_when_thrust_bound_exceeds_g():
    assert setpoint_problem((1.0, 2.0, -3.0), ZERO, ZERO, LIMITS) is None
    # just above g is enough to hover
    assert setpoint_problem(ZERO, ZERO, ZERO, SetpointLimits(8.0, G * 1.0001, G)) is None


def test_hover_refused_when_thrust_bound_is_well_below_g():
    problem = setpoint_problem(ZERO, ZERO, ZERO, SetpointLimits(8.0, 9.0, G))
    assert problem is not None and "specific thrust" in problem


def test_numpy_arrays_and_lists_are_accepted():
    assert setpoint_problem(np.array([1.0, 2, 3]), [0.5, 0, 0], np.zeros(3), LIMITS) is None


@pytest.mark.parametrize("which", [0, 1, 2])
@pytest.mark.parametrize("component", [0, 1, 2])
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_anywhere_is_refused(which, component, bad):
    vecs = [[1.0, 2.0, -3.0], [0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]
    vecs[which][component] = bad
    problem = setpoint_problem(*vecs, LIMITS)
    label = ("position", "velocity", "acceleration")[which]
    assert problem is not None
    assert problem.startswith(label) and "not finite" in problem


@pytest.mark.parametrize("which", [0, 1, 2])
@pytest.mark.parametrize("length", [0, 2, 4])
def test_wrong_length_is_refused(which, length):
    vecs = [[0.0] * 3, [0.0] * 3, [0.0] * 3]
    vecs[which] = [0.0] * length
    problem = setpoint_problem(*vecs, LIMITS)
    label = ("position", "velocity", "acceleration")[which]
    assert problem == f"{label} has {length} components, not 3"


@pytest.mark.parametrize("bad", [None, 3.0, "abc", ["x", 0, 0], [[1, 2, 3]]])
def test_not_a_vector_is_refused(bad):
    problem = setpoint_problem(bad, ZERO, ZERO, LIMITS)
    assert problem is not None and problem.startswith("position")


def _direction(i: int) -> np.ndarray:
    d = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [1.0, 2.0, -2.0]][i])
    return d / np.linalg.norm(d)


@pytest.mark.parametrize("i", range(4))
def test_speed_bound_has_the_documented_slack(i):
    d = _direction(i)
    edge = LIMITS.max_speed * (1 + LIMIT_SLACK)
    assert LIMIT_SLACK == 1e-3
    assert setpoint_problem(ZERO, d * LIMITS.max_speed, ZERO, LIMITS) is None
    assert setpoint_problem(ZERO, d * edge * (1 - 1e-9), ZERO, LIMITS) is None
    problem = setpoint_problem(ZERO, d * edge * (1 + 1e-9), ZERO, LIMITS)
    assert problem is not None and problem.startswith("speed")
    assert setpoint_problem(ZERO, d * LIMITS.max_speed * 1.01, ZERO, LIMITS) is not None


@pytest.mark.parametrize("i", range(4))
def test_thrust_bound_is_on_specific_thrust(i):
    """|acc - g e_z| is bounded, not |acc|: the kinematic acceleration at the bound differs."""
    d = _direction(i)
    g = np.array([0.0, 0.0, G])
    edge = LIMITS.max_thrust_accel * (1 + LIMIT_SLACK)
    inside = g + d * edge * (1 - 1e-9)  # specific thrust along d, just inside
    outside = g + d * edge * (1 + 1e-9)
    assert setpoint_problem(ZERO, ZERO, inside, LIMITS) is None
    problem = setpoint_problem(ZERO, ZERO, outside, LIMITS)
    assert problem is not None and "specific thrust" in problem


def test_thrust_direction_matters():
    # kinematic acceleration straight down at 5 m/s^2: specific thrust |5 - g| = 4.8: fine
    assert setpoint_problem(ZERO, ZERO, (0, 0, 5.0), LIMITS) is None
    # straight up at 5 m/s^2: specific thrust |-5 - g| = 14.8 < 15: fine
    assert setpoint_problem(ZERO, ZERO, (0, 0, -5.0), LIMITS) is None
    # up at 5.5: 15.3 > 15.015: refused; down at 5.5 would be 4.3 (fine)
    assert setpoint_problem(ZERO, ZERO, (0, 0, -5.5), LIMITS) is not None
    assert setpoint_problem(ZERO, ZERO, (0, 0, 5.5), LIMITS) is None
    # free fall (acc = g) is zero thrust: allowed
    assert setpoint_problem(ZERO, ZERO, (0, 0, G), LIMITS) is None
    # horizontal: sqrt(a^2 + g^2) <= 15.015 -> a <= 11.38
    assert setpoint_problem(ZERO, ZERO, (11.3, 0, 0), LIMITS) is None
    assert setpoint_problem(ZERO, ZERO, (0, 11.5, 0), LIMITS) is not None


def test_gravity_comes_from_the_limits():
    limits = SetpointLimits(8.0, 15.0, gravity=0.0)
    assert setpoint_problem(ZERO, ZERO, (0, 0, 14.9), limits) is None
    assert setpoint_problem(ZERO, ZERO, (0, 0, 15.1), limits) is not None


def test_distance_bound():
    assert MAX_SETPOINT_DISTANCE_M == 1.0e5
    d = _direction(3)
    assert setpoint_problem(d * 1.0e5 * (1 - 1e-12), ZERO, ZERO, LIMITS) is None
    problem = setpoint_problem(d * 1.0e5 * (1 + 1e-9), ZERO, ZERO, LIMITS)
    assert problem is not None and "from the local origin" in problem
    small = SetpointLimits(8.0, 15.0, G, max_distance=50.0)
    assert setpoint_problem((30.0, 40.0, 0.0), ZERO, ZERO, small) is None
    assert setpoint_problem((30.0, 40.0, 0.01), ZERO, ZERO, small) is not None


# ----------------------------------------------------------------------------- type_mask


PYMAVLINK_MASKS = {
    k[len("POSITION_TARGET_TYPEMASK_") :]: getattr(mav, k)
    for k in dir(mav)
    if k.startswith("POSITION_TARGET_TYPEMASK_") and not k.endswith("ENUM_END")
}


def test_type_mask_values_equal_pymavlink():
    assert len(PYMAVLINK_MASKS) == 12
    assert {m.name: int(m) for m in PositionTargetTypeMask} == PYMAVLINK_MASKS
    expected = {
        "X_IGNORE": 1,
        "Y_IGNORE": 2,
        "Z_IGNORE": 4,
        "VX_IGNORE": 8,
        "VY_IGNORE": 16,
        "VZ_IGNORE": 32,
        "AX_IGNORE": 64,
        "AY_IGNORE": 128,
        "AZ_IGNORE": 256,
        "FORCE_SET": 512,
        "YAW_IGNORE": 1024,
        "YAW_RATE_IGNORE": 2048,
    }
    assert PYMAVLINK_MASKS == expected


def test_mask_trajectory_uses_pos_vel_acc_and_yaw_rate_not_yaw():
    M = PositionTargetTypeMask
    for used in (
        M.X_IGNORE,
        M.Y_IGNORE,
        M.Z_IGNORE,
        M.VX_IGNORE,
        M.VY_IGNORE,
        M.VZ_IGNORE,
        M.AX_IGNORE,
        M.AY_IGNORE,
        M.AZ_IGNORE,
        M.FORCE_SET,
        M.YAW_RATE_IGNORE,
    ):
        assert not MASK_TRAJECTORY & used, used
    assert MASK_TRAJECTORY & M.YAW_IGNORE
    assert MASK_TRAJECTORY == 1024
    assert MASK_POS_VEL_ACC == 2048


def test_type_mask_for_ignores_exactly_the_nan_fields():
    sp = LocalSetpoint(position=(1, 2, 3), velocity=(4, 5, 6), acceleration=(7, 8, 9), yaw_rate=0.0)
    assert type_mask_for(sp) == MASK_TRAJECTORY
    M = PositionTargetTypeMask
    sp = LocalSetpoint(position=(NAN, NAN, 3), velocity=(4, INF, 6), acceleration=(7, 8, NAN), yaw=0.5)
    assert type_mask_for(sp) == M.X_IGNORE | M.Y_IGNORE | M.VY_IGNORE | M.AZ_IGNORE | M.YAW_RATE_IGNORE
    assert type_mask_for(LocalSetpoint()) == sum(int(m) for m in M) - M.FORCE_SET


# ----------------------------------------------------------------------------- modes


def test_px4_main_modes_equal_pymavlink():
    expected = {
        k[len("PX4_CUSTOM_MAIN_MODE_") :]: getattr(mavutil, k)
        for k in dir(mavutil)
        if k.startswith("PX4_CUSTOM_MAIN_MODE_")
    }
    assert {m.name: int(m) for m in Px4MainMode} == expected
    assert Px4MainMode.OFFBOARD == 6 and Px4MainMode.AUTO == 4 and Px4MainMode.POSCTL == 3


def test_px4_auto_sub_modes_equal_pymavlink():
    expected = {
        k[len("PX4_CUSTOM_SUB_MODE_AUTO_") :]: getattr(mavutil, k)
        for k in dir(mavutil)
        if k.startswith("PX4_CUSTOM_SUB_MODE_AUTO_")
    }
    assert {m.name: int(m) for m in Px4AutoSubMode} == expected
    assert Px4AutoSubMode.LOITER == 3 and Px4AutoSubMode.LAND == 6 and Px4AutoSubMode.TAKEOFF == 2


def test_copter_modes_equal_pymavlink_mode_mapping_acm():
    assert {int(m): m.name for m in CopterMode} == dict(mavutil.mode_mapping_acm)
    assert CopterMode.GUIDED == 4 and CopterMode.LAND == 9 and CopterMode.BRAKE == 17
    assert copter_mode_name(4) == "GUIDED"
    assert copter_mode_name(12345) == "UNKNOWN(12345)"


def test_px4_custom_mode_packing():
    assert px4_custom_mode(6) == 6 << 16 == 393216
    assert px4_custom_mode(4, 3) == (4 << 16) | (3 << 24) == 50593792
    assert px4_decode_custom_mode(50593792) == (4, 3)
    assert PX4_OFFBOARD.custom_mode == 6 << 16
    assert PX4_HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert PX4_LAND.custom_mode == (4 << 16) | (6 << 24)
    # the low 16 bits (reserved) and stray sub modes of non-AUTO modes are ignored
    assert Px4Mode.from_custom_mode((6 << 16) | (5 << 24) | 0x1234) == PX4_OFFBOARD


def _all_px4_modes():
    modes = [Px4Mode(int(m)) for m in Px4MainMode if m is not Px4MainMode.AUTO]
    modes += [Px4Mode(int(Px4MainMode.AUTO), int(s)) for s in Px4AutoSubMode]
    return modes


@pytest.mark.parametrize("mode", _all_px4_modes(), ids=lambda m: m.name)
def test_px4_mode_round_trips_by_name_and_custom_mode(mode):
    assert Px4Mode.from_custom_mode(mode.custom_mode) == mode
    assert Px4Mode.from_name(mode.name) == mode
    assert Px4Mode.from_name(mode.name.lower()) == mode
    assert Px4Mode.from_name(f"  {mode.name} ") == mode


def test_px4_mode_names_match_pymavlink_px4_map():
    for name, (_base, main, sub) in mavutil.px4_map.items():
        mode = Px4Mode(main, sub)
        assert mode.name.split(".")[-1] == {"FOLLOWME": "FOLLOW_TARGET"}.get(name, name)


def test_px4_mode_unknown_names():
    assert Px4Mode(99).name == "UNKNOWN(99,0)"
    assert Px4Mode(4, 99).name == "AUTO.UNKNOWN(99)"
    with pytest.raises(KeyError):
        Px4Mode.from_name("WARP")
    with pytest.raises(KeyError):
        Px4Mode.from_name("AUTO.WARP")


# ---------------------------------------------------------------------------- limits themselves
@pytest.mark.parametrize(
    "field,value",
    [
        ("max_speed", float("nan")),
        ("max_speed", float("inf")),
        ("max_thrust_accel", float("nan")),
        ("max_thrust_accel", -1.0),
        ("max_distance", float("inf")),
        ("gravity", float("nan")),
        ("max_speed", 0.0),
    ],
)
def test_limits_that_are_not_finite_positive_numbers_refuse_everything(field, value):
    """A NaN or infinite bound compares false with everything: it would pass any setpoint."""
    limits = dataclasses.replace(LIMITS, **{field: value})
    problem = setpoint_problem([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], limits)
    assert problem is not None and f"limits.{field}" in problem


def test_values_that_do_not_fit_float32_are_refused():
    """The wire carries float32: a finite float64 beyond its range would arrive as inf."""
    huge = SetpointLimits(max_speed=1e300, max_thrust_accel=1e300, gravity=G, max_distance=1e300)
    problem = setpoint_problem([1e39, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], huge)
    assert problem is not None and "float32" in problem
    assert setpoint_problem([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -3.5e38], huge) is not None
    assert setpoint_problem([3.0e38, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], huge) is None
