"""Replanning in flight (companion.plan.warm): from measured states, warm-started from the
remainder of the plan being flown."""

from __future__ import annotations

import numpy as np
import pytest

from companion.mission import load_mission
from companion.plan.planner import plan_mission
from companion.plan.warm import MeasuredState, mission_from_states, remainder_guess, replan
from tests.helpers import ROOT

DISTURBANCE = np.array([0.3, 0.4, 0.0])  # 0.5 m, horizontal


def _disturbed(plan, at: float) -> dict[str, MeasuredState]:
    states = {}
    for name, tr in plan.trajectories.items():
        s = tr.sample([at])
        states[name] = MeasuredState(tuple(s.position[0] + DISTURBANCE), tuple(s.velocity[0]))
    return states


@pytest.mark.parametrize("name", ["min_time_single", "rod_around_pillar", "swap4"])
def test_replan_after_a_half_metre_disturbance(name: str) -> None:
    mission = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
    first = plan_mission(mission)
    assert first.feasible
    at = first.final_time / 3
    states = _disturbed(first, at)
    again = replan(mission, first, at, states)
    assert again.feasible and all(g.converged for g in again.groups), [g.reason for g in again.groups]
    for v in mission.vehicles:
        tr = again.trajectories[v.name]
        np.testing.assert_allclose(tr.position[0], states[v.name].position, atol=1e-6)
        np.testing.assert_allclose(tr.velocity[0], states[v.name].velocity, atol=1e-6)
        np.testing.assert_allclose(tr.position[-1], v.goal.position, atol=1e-6)
    # the same optimum as planning the disturbed mission from scratch, within 0.5 %
    scratch = plan_mission(mission_from_states(mission, states))
    assert scratch.feasible
    assert again.final_time == pytest.approx(scratch.final_time, rel=5e-3)
    # and no more time than was left, give or take what half a metre costs
    assert again.final_time < 1.1 * (first.final_time - at)
    for link in mission.links:
        a, b = (again.trajectories[n].position for n in link.between)
        assert np.abs(np.linalg.norm(a - b, axis=1) - link.length).max() <= 1e-3 * link.length


def test_the_guess_starts_at_the_measured_state_and_ends_at_the_goal() -> None:
    mission = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    first = plan_mission(mission)
    at = first.final_time / 2
    moved = mission_from_states(mission, _disturbed(first, at))
    starts = {v.name: v.start for v in moved.vehicles}
    names = [v.name for v in mission.vehicles]
    p, v, a, dt = remainder_guess(first.trajectories, names, at, starts, 30)
    assert p.shape == (1, 30, 3) and a.shape == (1, 30, 3)
    np.testing.assert_allclose(p[0, 0], starts[names[0]].position, atol=1e-12)
    np.testing.assert_allclose(p[0, -1], mission.vehicles[0].goal.position, atol=1e-9)
    assert dt == pytest.approx((first.final_time - at) / 29)
    # nothing left to warm-start from: the planner's own guess is used
    assert remainder_guess(first.trajectories, names, first.final_time, starts, 30) is None
    assert remainder_guess(first.trajectories, ["nobody"], 0.0, starts, 30) is None


def test_a_state_for_an_unknown_vehicle_is_refused() -> None:
    mission = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    with pytest.raises(KeyError, match="ghost"):
        mission_from_states(mission, {"ghost": MeasuredState((0.0, 0.0, -1.0))})


def test_a_replan_from_inside_a_keep_out_is_refused_at_once_and_says_why() -> None:
    """A gust that pushes a vehicle into a keep-out leaves no plan that the verification can
    pass (every plan keeps the start as its first node): the planner says so without solving.
    Measured before: the rigid triangle pushed 0.39 m into a pillar's keep-out took 79
    iterations to end infeasible."""
    mission = load_mission(ROOT / "mission_configs" / "triangle_payload.yaml")
    first = plan_mission(mission)
    at = first.final_time / 3
    states = _disturbed(first, at)  # bravo ends 0.91 m from the pillar's axis (keep-out 1.3 m)
    again = replan(mission, first.trajectories, at, states)
    assert again.status == "infeasible" and again.iterations == 0
    (group,) = again.groups
    assert not group.planned and not group.converged
    assert "bravo enters obstacle 0 keep-out by 0.386 m (start)" in group.reason
    assert "rod alpha-bravo enters obstacle 0 keep-out" in group.reason
    assert any("not planned" in r for r in again.reasons)
    # the trajectories are the guess from the measured states, for the record, never flown
    np.testing.assert_allclose(again.trajectories["bravo"].position[0], states["bravo"].position)


def test_boundary_violations_name_every_end_state_no_plan_can_keep() -> None:
    from companion.plan.verify import boundary_violations
    from tests.helpers import mission, vehicle

    ok = mission(
        [vehicle("a", (0, 0, -3), (10, 0, -3)), vehicle("b", (0, 3, -3), (10, 3, -3))], separation=1.0
    )
    assert boundary_violations(ok) == []
    close = mission(
        [vehicle("a", (0, 0, -3), (10, 0, -3)), vehicle("b", (0, 0.5, -3), (10, 3, -3))], separation=1.0
    )
    assert boundary_violations(close) == ["a and b closer than separation 1 m by 0.500 m (start)"]
    fast = mission([vehicle("a", (0, 0, -3), (10, 0, -3), v0=(20, 0, 0))])
    (message,) = boundary_violations(fast)
    assert message.startswith("a: start speed 20.000000 m/s exceeds max_speed")
    plan = plan_mission(fast)
    assert plan.status == "infeasible" and plan.iterations == 0


def test_a_replan_from_the_plan_carries_its_dense_repairs() -> None:
    """The rod pair's plan needs one dense-refinement round (a chord cuts the pillar's keep-out
    by 1.8 mm until its node bounds are inflated by 2.8 mm). A replan given the Plan starts with
    those inflations and needs no round; given only the trajectories it finds them again."""
    mission = load_mission(ROOT / "mission_configs" / "rod_around_pillar.yaml")
    first = plan_mission(mission)
    inflated = [t.inflation for t in first.groups[0].problem.inequality_terms]
    assert max(inflated) > 1e-3
    at = first.final_time / 3
    states = _disturbed(first, at)
    carried = replan(mission, first, at, states)
    found_again = replan(mission, first.trajectories, at, states)
    assert carried.feasible and found_again.feasible
    now = [t.inflation for t in carried.groups[0].problem.inequality_terms]
    assert all(n >= i for n, i in zip(now, inflated))
    assert carried.iterations < found_again.iterations
    assert carried.final_time == pytest.approx(found_again.final_time, rel=5e-4)
