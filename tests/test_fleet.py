"""Rods, obstacles, separation and fleets (issue 3 acceptance), on the ready missions."""

from __future__ import annotations

import numpy as np
import pytest

from companion.mission import load_mission
from companion.mission.model import Cylinder, Link
from companion.plan.planner import plan_mission
from companion.plan.verify import Tolerances
from companion.scvx.geometry import segment_point_distance
from tests.helpers import MISSION_CONFIGS, mission, vehicle
from tests.test_min_time import ZERO_TIME_S

CONFIGS = sorted(MISSION_CONFIGS.glob("*.yaml"))


@pytest.fixture(scope="module")
def plans():
    return {p.stem: (load_mission(p), plan_mission(load_mission(p))) for p in CONFIGS}


def _dense_positions(plan, rate=200.0):
    T = plan.final_time
    t = np.linspace(0, T, max(int(T * rate), 2))
    return {n: tr.sample(t).position for n, tr in plan.trajectories.items()}


def test_the_ready_missions_include_the_papers_scenarios():
    assert {"rod_free", "rod_around_pillar", "swap4", "triangle_payload"} <= {p.stem for p in CONFIGS}


@pytest.mark.parametrize("name", [p.stem for p in CONFIGS])
def test_every_ready_mission_plans_feasibly(plans, name):
    m, plan = plans[name]
    assert plan.converged and plan.feasible, plan.reasons
    for v in m.vehicles:  # from the start state to the goal state, exactly
        tr = plan.trajectories[v.name]
        assert np.array_equal(tr.position[0], v.start.position) and np.array_equal(
            tr.velocity[0], v.start.velocity
        )
        assert np.array_equal(tr.position[-1], v.goal.position) and np.array_equal(
            tr.velocity[-1], v.goal.velocity
        )
    margins = plan.verification.margins
    for key, value in margins.items():
        if "clearance" in key or "separation" in key:
            assert value >= -1e-6, (key, value)
    # independently of verify(): a denser sampling (200 Hz) than the checker's 50 Hz
    pos = _dense_positions(plan)
    for ob in m.obstacles:
        for p in pos.values():
            inside = (
                np.ones(len(p), bool)
                if ob.z_range is None
                else (p[:, 2] >= ob.z_range[0]) & (p[:, 2] <= ob.z_range[1])
            )
            assert (np.linalg.norm(p[inside, :2] - ob.center, axis=1) >= ob.keep_out - 2e-3).all()
        for link in m.links:
            a, b = (pos[n] for n in link.between)
            assert (
                segment_point_distance(a[:, :2], b[:, :2], np.array(ob.center)) >= ob.keep_out - 2e-3
            ).all()
    for link in m.links:
        a, b = (plan.trajectories[n].position for n in link.between)
        node_error = np.abs(np.linalg.norm(a - b, axis=1) - link.length).max()
        assert node_error <= 1e-3 * link.length
        assert margins["rod_length_error_dense_m"] <= Tolerances().rod_dense_rel * link.length
    if m.separation:
        linked = {frozenset(link.between) for link in m.links}
        names = list(pos)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                if frozenset((a, b)) not in linked:
                    assert (np.linalg.norm(pos[a] - pos[b], axis=1) >= m.separation - 2e-3).all()


def test_rod_around_pillar_goes_around_with_the_rod_clear(plans):
    m, plan = plans["rod_around_pillar"]
    a, b = plan.trajectories["alpha"].position, plan.trajectories["bravo"].position
    abeam = np.abs((a[:, 0] + b[:, 0]) / 2 - 10.0) < 1.0  # nodes beside the pillar
    assert abeam.any()
    assert (np.sign(a[abeam, 1]) == np.sign(b[abeam, 1])).all()  # both ends on one side
    assert (np.minimum(np.abs(a[abeam, 1]), np.abs(b[abeam, 1])) > 1.0).all()  # pushed out


def test_coupled_vehicles_share_one_grid_and_uncoupled_ones_do_not():
    near = vehicle("near", (0, 0, -3), (5, 0, -3))
    far = vehicle("far", (0, 10, -3), (40, 10, -3))
    independent = plan_mission(mission([near, far]))
    assert independent.feasible, independent.reasons
    assert len(independent.groups) == 2
    assert independent.trajectories["near"].final_time < independent.trajectories["far"].final_time
    coupled = plan_mission(mission([near, far], separation=1.0))
    assert coupled.feasible, coupled.reasons
    assert len(coupled.groups) == 1
    assert np.array_equal(coupled.trajectories["near"].t, coupled.trajectories["far"].t)


def test_goal_inside_a_pillar_is_reported_infeasible_with_the_constraint_named():
    m = mission([vehicle("a", (0, 0, -3), (10, 0.5, -3))], obstacles=[Cylinder((10.0, 0.0), 1.5, 0.3)])
    plan = plan_mission(m)
    # converged, and the verifier names what the plan misses
    assert plan.status == "infeasible", plan.reasons
    assert any("a enters obstacle 0 keep-out" in r for r in plan.reasons)


def test_caged_goal_is_reported_infeasible():
    """A goal ringed by pillars whose gaps are narrower than the keep-out allows."""
    ring = [
        Cylinder((10 + 3 * np.cos(t), 3 * np.sin(t)), 1.0, 0.3) for t in np.linspace(0, 2 * np.pi, 9)[:-1]
    ]
    m = mission([vehicle("a", (0, 0, -3), (10, 0, -3))], obstacles=ring)
    plan = plan_mission(m)
    assert plan.status == "infeasible", plan.reasons
    # named: either the keep-out it cuts or the dynamics it breaks to jump the gap
    assert any("keep-out" in r or "dynamics defect" in r for r in plan.reasons), plan.reasons


def test_three_rods_hold_a_rigid_triangle(plans):
    m, plan = plans["triangle_payload"]
    for link in m.links:
        a, b = (plan.trajectories[n].position for n in link.between)
        assert np.allclose(np.linalg.norm(a - b, axis=1), link.length, atol=1e-3 * link.length)


def test_rod_slope_bound_holds(plans):
    m, plan = plans["rod_free"]
    link = m.links[0]
    a, b = (plan.trajectories[n].position for n in link.between)
    assert (np.abs(a[:, 2] - b[:, 2]) <= link.length * np.sin(np.radians(link.max_slope_deg)) + 1e-6).all()


@pytest.mark.parametrize("nodes", [40, 41])
def test_a_rod_that_turns_round_keeps_its_length_and_plans(nodes):
    """The ends swap sides: the initial guess rotates the rod rigidly instead of letting it
    shrink to a point mid-flight (with odd N the straight-line guesses would coincide)."""
    m = mission(
        [vehicle("a", (0, -1, -3), (20, 1, -3)), vehicle("b", (0, 1, -3), (20, -1, -3))],
        nodes=nodes,
        links=[Link(("a", "b"), 2.0, 15.0)],
    )
    plan = plan_mission(m)
    assert plan.feasible, plan.reasons
    a, b = plan.trajectories["a"].position, plan.trajectories["b"].position
    assert np.allclose(np.linalg.norm(a - b, axis=1), 2.0, atol=2e-3)


def test_moving_rod_pair_already_at_its_goal_near_a_pillar_does_not_crash():
    v = (1.0, 0.0, 0.0)
    m = mission(
        [
            vehicle("a", (0, -1, -3), (0, -1, -3), v0=v, vf=v),
            vehicle("b", (0, 1, -3), (0, 1, -3), v0=v, vf=v),
        ],
        links=[Link(("a", "b"), 2.0, None)],
        obstacles=[Cylinder((10.0, 0.0), 1.0, 0.2)],
    )
    plan = plan_mission(m)
    # the start state is the goal state: the minimum time is zero, and that plan is feasible
    assert plan.converged and plan.feasible, plan.reasons
    assert 0.0 <= plan.final_time <= ZERO_TIME_S
    assert all(np.all(np.diff(tr.t) >= 0) and tr.t[0] == 0.0 for tr in plan.trajectories.values())
    for v in m.vehicles:
        tr = plan.trajectories[v.name]
        assert np.array_equal(tr.position[-1], v.goal.position) and np.array_equal(
            tr.velocity[-1], v.goal.velocity
        )


@pytest.mark.parametrize("nodes", [20, 40])
def test_coarse_nodes_do_not_let_a_chord_cut_through_a_pillar(nodes):
    """1 km at 15 m/s: nodes 25-50 m apart straddle a 5 m pillar. The chords between nodes get
    their own keep-out rows, and the plan goes round, checked at 50 Hz."""
    m = mission(
        [vehicle("a", (0, 0, -5), (1000, 0, -5), vmax=15.0)],
        nodes=nodes,
        obstacles=[Cylinder((500.0, 0.0), 5.0, 0.5)],
    )
    plan = plan_mission(m)
    assert plan.feasible, plan.reasons
    assert plan.verification.margins["obstacle_clearance_dense_m"] >= 0.0
