"""Free-final-time minimum-time planning against the bisection optimum (issue 2 acceptance)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.constants import GRAVITY
from companion.plan.planner import plan_mission
from tests.helpers import bisect_min_time, mission, vehicle

rng = np.random.default_rng(20261213)
RANDOM = [
    vehicle(
        f"r{i}",
        rng.uniform(-10, 10, 3),
        rng.uniform(-10, 10, 3),
        v0=rng.uniform(-2, 2, 3),
        vmax=float(rng.uniform(3, 8)),
        amax=float(rng.uniform(11, 20)),
    )
    for i in range(4)
]
CASES = {
    "seed_23m_leg": vehicle("a", (0, 0, 0), (23, 0, 0), vmax=8.0, amax=15.0),
    "pure_climb": vehicle("a", (0, 0, 0), (0, 0, -15), vmax=5.0),
    "pure_descent": vehicle("a", (0, 0, -15), (0, 0, 0), vmax=5.0),
    "moving_start": vehicle("a", (0, 0, -3), (10, -5, -3), v0=(3, 2, 0)),
    "moving_both_ends": vehicle("a", (0, 0, -3), (10, 0, -6), v0=(0, 3, 0), vf=(2, 0, 0), amax=14.0),
    "long_100m_leg": vehicle("a", (0, 0, -5), (100, 0, -5)),
    "short_1m_hop": vehicle("a", (0, 0, -2), (1, 0, -2)),
    "diagonal_climb": vehicle("a", (0, 0, 0), (12, 9, -6), vmax=6.0, amax=13.0),
    **{f"random_{i}": v for i, v in enumerate(RANDOM)},
}
NODES = 30


@pytest.fixture(scope="module")
def plans():
    return {name: plan_mission(mission([v], nodes=NODES)) for name, v in CASES.items()}


@pytest.mark.parametrize("name", list(CASES))
def test_scvx_reaches_the_bisection_optimum(plans, name):
    plan = plans[name]
    t_star = bisect_min_time(CASES[name], NODES)
    assert plan.converged and plan.feasible, plan.reasons
    assert plan.final_time <= 1.005 * t_star
    # and it cannot beat the global optimum (beyond the bisection tolerance): that would be
    # an infeasible trajectory passed off as feasible
    assert plan.final_time >= t_star * (1 - 2e-4)
    assert plan.iterations <= 10


@pytest.mark.parametrize("name", list(CASES))
def test_returned_plan_satisfies_the_true_constraints(plans, name):
    plan, v = plans[name], CASES[name]
    m = plan.verification.margins
    assert m["dynamics_position_defect_m"] <= 1e-6
    assert m["dynamics_velocity_defect_mps"] <= 1e-6
    tr = plan.trajectories[v.name]
    assert np.linalg.norm(tr.velocity, axis=1).max() <= v.limits.max_speed * (1 + 1e-6)
    assert np.linalg.norm(tr.thrust_accel, axis=1).max() <= v.limits.max_thrust_accel * (1 + 1e-6)
    assert np.array_equal(tr.position[0], v.start.position) and np.array_equal(
        tr.position[-1], v.goal.position
    )
    assert np.array_equal(tr.velocity[0], v.start.velocity) and np.array_equal(
        tr.velocity[-1], v.goal.velocity
    )
    # the dynamics re-integrated independently from the controls land on the goal
    p, vel = np.array(v.start.position), np.array(v.start.velocity)
    g = np.array([0, 0, GRAVITY])
    for i in range(1, tr.t.size):
        dt = tr.t[i] - tr.t[i - 1]
        p, vel = p + vel * dt + (tr.thrust_accel[i] + g) * dt * dt / 2, vel + (tr.thrust_accel[i] + g) * dt
    assert np.abs(p - v.goal.position).max() < 1e-5 and np.abs(vel - v.goal.velocity).max() < 1e-5


def test_minimum_time_rides_the_thrust_bound():
    """Seed section 5: with the speed bound out of reach, |a| sits on its bound all along."""
    v = vehicle("a", (0, 0, 0), (23, 0, 0), vmax=30.0, amax=15.0)
    plan = plan_mission(mission([v], nodes=NODES))
    assert plan.feasible, plan.reasons
    thrust = np.linalg.norm(plan.trajectories["a"].thrust_accel[1:], axis=1)
    assert (thrust >= 0.999 * v.limits.max_thrust_accel).mean() >= 0.9


def test_minimum_time_is_bang_coast_bang_under_a_speed_bound(plans):
    """With the speed bound active, every interval is on the thrust bound or at top speed."""
    v = CASES["seed_23m_leg"]
    tr = plans["seed_23m_leg"].trajectories["a"]
    thrust_on = np.linalg.norm(tr.thrust_accel[1:], axis=1) >= 0.999 * v.limits.max_thrust_accel
    speed_on = np.linalg.norm(tr.velocity[1:], axis=1) >= 0.999 * v.limits.max_speed
    assert (thrust_on | speed_on).mean() >= 0.9
    assert thrust_on.mean() >= 0.5


def test_fixed_final_time_is_the_convex_cmetp():
    v = CASES["seed_23m_leg"]
    plan = plan_mission(mission([v], nodes=NODES, final_time=6.0))
    assert plan.converged and plan.feasible
    assert plan.iterations == 1  # nothing to linearise
    assert plan.final_time == pytest.approx(6.0)


def test_zero_time_mission_is_a_clean_hover():
    v = vehicle("a", (1, 2, -3), (1, 2, -3))
    plan = plan_mission(mission([v]))
    tr = plan.trajectories["a"]
    assert plan.converged and plan.feasible and plan.final_time == 0.0
    assert np.allclose(tr.accel_setpoint, 0.0)  # hover: a = -g, setpoint a + g = 0
    sample = tr.sample([0.0, 1.0])
    assert np.allclose(sample.position, (1, 2, -3)) and np.all(np.isfinite(sample.velocity))


#: A minimum time whose optimum is zero comes out as zero to the solver's rounding (1e-14 s
#: measured): a billionth of a second is no flight at all, and a negative time never passes.
ZERO_TIME_S = 1e-9


def test_start_equal_to_goal_with_velocity_takes_no_time():
    """The start state is the goal state (moving at 1 m/s): the minimum time is T = 0, and the
    plan is that, feasible, starting and ending on the mission's states exactly."""
    v = vehicle("a", (0, 0, -3), (0, 0, -3), v0=(1, 0, 0), vf=(1, 0, 0))
    plan = plan_mission(mission([v]))
    tr = plan.trajectories["a"]
    assert plan.converged and plan.feasible, plan.reasons
    assert 0.0 <= plan.final_time <= ZERO_TIME_S
    assert tr.t[0] == 0.0 and np.all(np.diff(tr.t) >= 0)
    assert np.array_equal(tr.position[0], v.start.position) and np.array_equal(
        tr.position[-1], v.goal.position
    )
    assert np.array_equal(tr.velocity[0], v.start.velocity) and np.array_equal(
        tr.velocity[-1], v.goal.velocity
    )


def test_stationary_vehicle_with_a_fixed_final_time_hovers_for_that_time():
    v = vehicle("a", (1, 2, -3), (1, 2, -3))
    plan = plan_mission(mission([v], final_time=10.0))
    tr = plan.trajectories["a"]
    assert plan.feasible and tr.final_time == pytest.approx(10.0) and np.allclose(tr.accel_setpoint, 0.0)


@pytest.mark.parametrize("name", list(CASES))
def test_the_physical_lower_bound_is_below_the_optimum(plans, name):
    """The planner imposes T >= (1 - 1e-3) x time_lower_bound on the time step: it must never
    cut off an optimum (each plan here is the bisection optimum to within 0.5 %)."""
    from companion.plan.planner import vehicle_spec
    from companion.scvx.problems.trajectory import time_lower_bound

    assert time_lower_bound(vehicle_spec(CASES[name])) <= plans[name].final_time
