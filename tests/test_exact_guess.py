"""The exact rest-to-rest optimum of a lone vehicle (companion.plan.exact) as SCvx's start."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.mission.model import Cylinder, Limits, Link
from companion.plan import exact
from companion.plan.planner import build_problem, plan_mission
from tests.helpers import bisect_min_time, mission, vehicle

NODES = 30


def _tilted(v, deg: float):
    return dataclasses.replace(v, limits=Limits(v.limits.max_speed, v.limits.max_thrust_accel, deg))


CASES = {
    "diagonal_climb": vehicle("a", (0, 0, 0), (12, 9, -6), vmax=6.0, amax=13.0),
    "tilt_25_deg": _tilted(vehicle("a", (0, 0, -3), (20, 8, -6), vmax=8.0, amax=15.0), 25.0),
    "pure_descent": vehicle("a", (0, 0, -15), (0, 0, 0), vmax=5.0),
}


def test_it_applies_to_a_lone_vehicle_from_rest_to_rest_only():
    lone = vehicle("a", (0, 0, -3), (10, 0, -3))
    alone = mission([lone])
    assert exact.applies(build_problem(alone, alone.vehicles))
    others = {
        "moving start": mission([vehicle("a", (0, 0, -3), (10, 0, -3), v0=(1, 0, 0))]),
        "moving goal": mission([vehicle("a", (0, 0, -3), (10, 0, -3), vf=(0, 1, 0))]),
        "fixed time": mission([lone], final_time=6.0),
        "a pillar": mission([lone], obstacles=[Cylinder((5.0, 4.0), 1.0, 0.3)]),
        "a rod": mission(
            [lone, vehicle("b", (0, 2, -3), (10, 2, -3))],
            links=[Link(("a", "b"), 2.0, None)],
        ),
    }
    for why, m in others.items():
        problem = build_problem(m, m.vehicles)
        assert not exact.applies(problem), why
        assert exact.rest_to_rest(problem) is None, why


@pytest.mark.parametrize("name", list(CASES))
def test_the_exact_point_is_the_bisection_optimum_and_meets_every_constraint(name):
    v = CASES[name]
    m = mission([v], nodes=NODES)
    problem = build_problem(m, m.vehicles)
    found = exact.rest_to_rest(problem)
    assert found is not None and found.solver_time_s > 0
    z = found.z
    x = problem.unpack(z)
    T = x["dt"] * (NODES - 1)
    t_star = bisect_min_time(v, NODES)  # an independent cvxpy problem per T
    assert t_star * (1 - 2e-4) <= T <= t_star
    # the planner's own dynamics, limits and boundary conditions, to solver precision
    eq = problem.equalities(z)
    tol_eq, _ = problem.feasibility_tolerances()
    assert np.all(np.abs(eq.values) <= tol_eq)
    assert np.linalg.norm(x["v"], axis=2).max() <= v.limits.max_speed * (1 + 1e-7)
    assert np.linalg.norm(x["a"], axis=2).max() <= v.limits.max_thrust_accel * (1 + 1e-7)
    if v.limits.max_tilt_deg is not None:
        a = x["a"][0]
        tilt = np.degrees(np.arctan2(np.linalg.norm(a[:, :2], axis=1), -a[:, 2]))
        assert tilt.max() <= v.limits.max_tilt_deg * (1 + 1e-7)
    np.testing.assert_allclose(x["p"][0, [0, -1]], [v.start.position, v.goal.position], atol=1e-9)
    np.testing.assert_allclose(x["v"][0, [0, -1]], 0.0, atol=1e-9)


@pytest.mark.parametrize("name", list(CASES))
def test_scvx_confirms_it_in_one_solve_where_the_straight_line_guess_takes_three(name):
    m = mission([CASES[name]], nodes=NODES)
    plan = plan_mission(m)
    assert plan.feasible and plan.iterations == 1, plan.reasons
    (row,) = plan.groups[0].history
    assert row["accepted"] and row["predicted_decrease"] <= 1e-4
    # SCvx from its own straight-line guess reaches the same optimum, in more solves
    own = plan_mission(m, initial_guess=lambda problem, vehicles: problem.initial_guess())
    assert own.feasible and own.iterations >= 3
    assert plan.final_time == pytest.approx(own.final_time, rel=1e-6)


def test_a_solver_built_for_another_mission_of_the_shape_gives_the_same_start():
    """One Clarabel solver per shape, its numbers updated per mission (as SCvx's subproblems)."""
    first = mission([vehicle("a", (0, 0, -3), (12, 9, -6), vmax=6.0, amax=13.0)], nodes=NODES)
    other = mission([vehicle("a", (5, 0, -3), (-12, 9, -1), vmax=4.0, amax=18.0)], nodes=NODES)
    p_first, p_other = (build_problem(m, m.vehicles) for m in (first, other))
    exact._cache().clear()
    fresh = exact.rest_to_rest(p_other)
    exact.rest_to_rest(p_first)  # the shape's solver now holds another mission's numbers
    again = exact.rest_to_rest(p_other)
    assert fresh is not None and again is not None
    assert len(exact._cache()) == 1
    np.testing.assert_allclose(again.z, fresh.z, rtol=0, atol=1e-9)
