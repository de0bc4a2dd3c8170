"""The SCvx subproblem is a DPP problem canonicalised once per plan and re-solved."""

from __future__ import annotations

import cvxpy as cp
import pytest

from companion.mission import load_mission
from companion.plan.planner import plan_mission
from companion.scvx import subproblem
from tests.helpers import MISSION_CONFIGS


@pytest.fixture
def chain_count(monkeypatch):
    """Counts cvxpy's canonicalisations (building a solving chain) and subproblem builds."""
    calls = {"chain": 0}
    original = cp.Problem._construct_chain

    def counting(self, *args, **kwargs):
        calls["chain"] += 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "_construct_chain", counting)
    return calls


def _own_guess(problem, vehicles):
    return problem.initial_guess()


@pytest.mark.parametrize("name", ["min_time_single", "rod_around_pillar"])
def test_subproblem_is_canonicalised_once_per_plan(chain_count, name):
    subproblem.clear_cache()
    builds_before = subproblem.BUILD_COUNT
    # (SCvx from its own straight-line guess: a lone vehicle's exact start needs one solve)
    plan = plan_mission(load_mission(MISSION_CONFIGS / f"{name}.yaml"), initial_guess=_own_guess)
    assert plan.iterations >= 3  # several solves ...
    assert subproblem.BUILD_COUNT - builds_before == len(plan.groups) == 1  # ... of one problem
    # canonicalised once and re-solved with new parameters (cvxpy); the direct backend never
    # canonicalises (tests/test_direct_solver.py)
    chains = 1 if subproblem.current_backend() == "cvxpy" else 0
    assert chain_count["chain"] == chains
    # a re-plan of the same shape reuses the canonicalised subproblem
    again = plan_mission(load_mission(MISSION_CONFIGS / f"{name}.yaml"), initial_guess=_own_guess)
    assert subproblem.BUILD_COUNT - builds_before == 1 and chain_count["chain"] == chains
    assert again.final_time == pytest.approx(plan.final_time, rel=1e-9)


def test_a_reused_subproblem_plans_another_mission_exactly_like_a_fresh_one():
    """Rebinding sets every instance number (boundary states, limits, scales, slope bounds)."""
    import dataclasses

    base = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    a, b = base.vehicles
    moved = dataclasses.replace(
        base,
        vehicles=(
            dataclasses.replace(
                a,
                goal=dataclasses.replace(a.goal, position=(24.0, -1.0, -4.0)),
                limits=dataclasses.replace(a.limits, max_speed=4.0, max_thrust_accel=13.0),
            ),
            dataclasses.replace(
                b,
                goal=dataclasses.replace(b.goal, position=(24.0, 1.0, -4.0)),
                limits=dataclasses.replace(b.limits, max_speed=4.0, max_thrust_accel=13.0),
            ),
        ),
    )
    subproblem.clear_cache()
    fresh = plan_mission(moved)
    subproblem.clear_cache()
    plan_mission(base)  # the cache now holds base's subproblem
    builds = subproblem.BUILD_COUNT
    reused = plan_mission(moved)
    assert subproblem.BUILD_COUNT == builds  # really reused
    assert reused.feasible and fresh.feasible, (reused.reasons, fresh.reasons)
    assert reused.final_time != pytest.approx(plan_mission(base).final_time, rel=1e-3)  # a different plan
    assert reused.final_time == pytest.approx(fresh.final_time, rel=1e-6)
    for name in ("alpha", "bravo"):
        assert reused.trajectories[name].position[-1] == pytest.approx(fresh.trajectories[name].position[-1])


def test_subproblem_is_dpp():
    from companion.plan.planner import build_problem

    m = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    sub = subproblem.ConvexSubproblem(build_problem(m, m.vehicles))
    assert sub.cvx.is_dcp(dpp=True)
    assert sub.cvx.parameters()  # the linearisation lives in parameters, not constants
