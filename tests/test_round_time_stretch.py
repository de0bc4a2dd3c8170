"""A dense-refinement round of a flight from rest to rest first tries one solve at a fixed,
slightly longer time step (companion.plan.repair.ROUND_TIME_STRETCHES), from the converged point
flown slower (TrajectoryProblem.time_stretched); and the first solve leaves its finishing
restoration to that round (ScvxSettings.finish_restoration)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.mission import parse_mission
from companion.plan import planner, repair
from companion.scvx import solver
from companion.scvx.problems.dynamics import G_NED
from companion.scvx.settings import ScvxSettings
from tests.helpers import mission, vehicle

PILLARS = """
name: pillars
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 3.150903, max_thrust_accel: 11.606813}
planner: {final_time: free, nodes: 30}
vehicles:
  - name: a
    start: {position: [-4.457582, -2.780571, -3.072640], velocity: [0, 0, 0]}
    goal:  {position: [-16.074214, 5.846450, -2.765010], velocity: [0, 0, 0]}
obstacles:
  - {type: cylinder, center: [-9.521873, 0.779514], radius: 1.383616, margin: 0.337884}
  - {type: cylinder, center: [-10.168418, 2.001787], radius: 1.360635, margin: 0.295951}
"""


def _swap(radius: float, vehicles: int = 2):
    """``vehicles`` on a circle trading places through its centre, 1 m apart at all times."""
    angles = 2 * np.pi * np.arange(vehicles) / vehicles + 0.3
    ring = [(radius * np.cos(a), radius * np.sin(a), -4.0) for a in angles]
    return mission(
        [vehicle(f"v{k}", p, (-p[0], -p[1], p[2])) for k, p in enumerate(ring)], nodes=30, separation=1.0
    )


class Spy:
    """scvx.solve as the planner calls it, unchanged; keeps (settings, z0, result) of each call."""

    def __init__(self):
        self.real = solver.solve
        self.calls: list[tuple[ScvxSettings, np.ndarray | None, solver.ScvxResult]] = []

    def __call__(self, problem, settings, z0=None, **kwargs):
        result = self.real(problem, settings, z0=z0, **kwargs)
        self.calls.append((settings, z0, result))
        return result


def _converged_swap():
    m = _swap(3.0)
    vehicles = planner.coupled_groups(m)[0]
    problem = planner.build_problem(m, vehicles)
    result = solver.solve(problem, ScvxSettings())
    assert result.converged and result.feasible
    return problem, result.z


def test_a_time_stretch_flies_the_same_path_slower_within_every_limit():
    problem, z = _converged_swap()
    factor = 1.05
    stretched = problem.time_stretched(z, factor)
    before, after = problem.unpack(z), problem.unpack(stretched)
    np.testing.assert_allclose(after["p"], before["p"], atol=1e-12)
    assert after["dt"] == pytest.approx(factor * before["dt"], rel=1e-12)
    np.testing.assert_allclose(after["v"], before["v"] / factor, atol=1e-12)
    # the kinematic acceleration a + g (NED, a the specific thrust) slows by factor^2
    np.testing.assert_allclose(after["a"] + G_NED, (before["a"] + G_NED) / factor**2, atol=1e-12)
    # the dynamics still hold (the defects stay within their tolerances)
    eq_tol, _ = problem.feasibility_tolerances()
    assert np.all(np.abs(problem.equalities(stretched).values) <= eq_tol)
    # every limit of every vehicle is kept: thrust, speed; and the flight still rests at both ends
    for k, spec in enumerate(problem.spec.vehicles):
        assert np.linalg.norm(after["a"][k], axis=1).max() <= spec.max_thrust_accel * (1 + 1e-9)
        assert np.linalg.norm(after["v"][k], axis=1).max() <= spec.max_speed * (1 + 1e-9)
        assert np.abs(after["v"][k, [0, -1]]).max() < 1e-9
    # a slower flight leaves the thrust its margin: it is no nearer the bound than before
    assert np.linalg.norm(after["a"], axis=2).max() < np.linalg.norm(before["a"], axis=2).max()
    with pytest.raises(ValueError):
        problem.time_stretched(z, 0.99)


def test_only_a_flight_at_rest_at_both_ends_is_stretched():
    problem, _ = _converged_swap()
    assert problem.rests_at_both_ends()
    moving = planner.build_problem(
        m := mission([vehicle("a", (0, 0, -4), (6, 0, -4), v0=(1, 0, 0))]), planner.coupled_groups(m)[0]
    )
    assert not moving.rests_at_both_ends()


@pytest.mark.parametrize("radius, stretch", [(3.0, 1e-3), (4.0, 4e-3)])
def test_a_refinement_round_converges_in_one_solve_at_a_stretched_time_step(monkeypatch, radius, stretch):
    """Two vehicles trading places: the first solve's chords pass closer than the separation
    between the nodes, and its refinement round converges in one solve at the first stretch
    that leaves its nodes room to move (at 3 m the first, at 4 m the second)."""
    spy = Spy()
    monkeypatch.setattr(solver, "solve", spy)
    plan = planner.plan_mission(_swap(radius))
    assert plan.feasible and plan.verification.feasible
    first = spy.calls[0][2]
    attempts = [(s, z0, r) for s, z0, r in spy.calls[1:] if s.restore_first]
    assert attempts and all(s.max_iterations == 1 for s, _, _ in attempts)
    assert len(spy.calls) == 1 + len(attempts)  # no other solve: the round is its attempts
    assert [r.converged for _, _, r in attempts] == [False] * (len(attempts) - 1) + [True]
    assert repair.ROUND_TIME_STRETCHES[len(attempts) - 1] == stretch
    # the converged attempt is one solve, at the stretched time step, held
    problem = plan.groups[0].problem
    t_first = problem.unpack(first.z)["t"][-1]
    kept = attempts[-1][2]
    assert kept.iterations == 1 and kept.feasible
    assert problem.unpack(kept.z)["t"][-1] == pytest.approx((1 + stretch) * t_first, rel=1e-9)
    assert plan.final_time == pytest.approx((1 + stretch) * t_first, rel=1e-9)
    assert plan.iterations == len(first.history) + len(attempts)


def test_the_first_solve_leaves_its_finishing_restoration_to_the_caller():
    """A lone vehicle round two pillars (tools/robustness.py's pillars_023): its cost converges
    at a point that misses the dynamics by a linearisation error. With finish_restoration off,
    SCvx stops there (restoration_due, one solve fewer); one solve at the same time step
    restores it."""
    m = parse_mission(PILLARS, "<pillars>")
    problem = planner.build_problem(m, planner.coupled_groups(m)[0])
    own = solver.solve(problem, ScvxSettings())
    deferred = solver.solve(problem, ScvxSettings(finish_restoration=False))
    assert own.converged and own.feasible and own.history[-1].kind == "restoration"
    assert deferred.converged and deferred.restoration_due and not deferred.feasible
    assert deferred.iterations == own.iterations - 1
    assert not own.restoration_due
    restored = solver.solve(
        problem,
        dataclasses.replace(
            ScvxSettings(), initial_guess_feasible=True, restore_first=True, max_iterations=1
        ),
        z0=deferred.z,
    )
    assert restored.converged and restored.feasible and restored.iterations == 1
    assert problem.cost(restored.z) == pytest.approx(problem.cost(deferred.z), rel=1e-9)  # held
    assert problem.cost(restored.z) == pytest.approx(problem.cost(own.z), rel=1e-6)


ROD_TURN = """
name: rod_turn
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 4.491272, max_thrust_accel: 17.368324, max_tilt_deg: 44.733559}
planner: {final_time: free, nodes: 30}
vehicles:
  - name: a
    start: {position: [-4.068488, 4.164369, -5.016725], velocity: [0, 0, 0]}
    goal:  {position: [5.737326, 23.243838, -5.016725], velocity: [0, 0, 0]}
  - name: b
    start: {position: [-2.455607, 3.409409, -5.016725], velocity: [0, 0, 0]}
    goal:  {position: [6.665018, 24.763949, -5.016725], velocity: [0, 0, 0]}
links:
  - {between: [a, b], length: 1.780828, max_slope_deg: 29.007093}
obstacles:
  - {type: cylinder, center: [1.544874, 13.860139], radius: 0.718356, margin: 0.140545}
separation: 1.0
"""


def test_a_deferred_restoration_that_cannot_move_at_its_own_time_step_is_flown_slower(monkeypatch):
    """A rod pair round a pillar (the bench sweep's rod_036, seed 1): its first solve converges
    in cost with the rod's clearance missed by a linearisation error, nothing to repair between
    the nodes. The restoration at the same time step cannot meet it (the minimum-time point has
    no thrust to spare); 0.1 % slower, one solve does, and no solve with dt free follows."""
    spy = Spy()
    monkeypatch.setattr(solver, "solve", spy)
    plan = planner.plan_mission(parse_mission(ROD_TURN, "<rod_turn>"))
    assert plan.feasible and plan.verification.feasible
    first = spy.calls[0][2]
    assert first.converged and first.restoration_due
    attempts = [r for s, _, r in spy.calls[1:] if s.restore_first]
    assert len(spy.calls) == 1 + len(attempts)  # no resumed solve with dt free
    assert [r.converged for r in attempts] == [False, True]
    assert repair.DEFERRED_RESTORATION_STRETCHES[:2] == (0.0, repair.ROUND_TIME_STRETCHES[0])
    problem = plan.groups[0].problem
    t_first = problem.unpack(first.z)["t"][-1]
    assert plan.final_time == pytest.approx((1 + repair.ROUND_TIME_STRETCHES[0]) * t_first, rel=1e-9)
    assert plan.iterations == len(first.history) + 2


ROD_STALL = """
name: rod_stall
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 4.330049, max_thrust_accel: 15.678020}
planner: {final_time: free, nodes: 30}
vehicles:
  - name: a
    start: {position: [2.690192, 6.530581, -4.828464], velocity: [0, 0, 0]}
    goal:  {position: [-7.890061, 9.294238, -4.828464], velocity: [0, 0, 0]}
  - name: b
    start: {position: [2.962934, 7.574733, -4.828464], velocity: [0, 0, 0]}
    goal:  {position: [-7.617319, 10.338390, -4.828464], velocity: [0, 0, 0]}
links:
  - {between: [a, b], length: 1.079186, max_slope_deg: 25.060604}
obstacles:
  - {type: cylinder, center: [-2.557445, 8.075074], radius: 1.092941, margin: 0.104039}
separation: 1.0
"""


def test_an_inaccurate_solve_with_a_small_gap_is_trusted():
    """A rod pair (the bench sweep's rod_002 at seed 1) whose subproblems from the second on
    end "AlmostSolved": feasibility met in full, the objective gap stalled at ~5e-7 (Clarabel's
    full tolerance is 1e-8). Not believing their predictions (1e-6, below the tolerance), SCvx
    repeated one rejected step at the smallest radius to 50 iterations; with the gap reported
    (SubproblemSolution.gap) and within 1 % of the tolerance, it converges."""
    plan = planner.plan_mission(parse_mission(ROD_STALL, "<rod stall>"))
    statuses = [row["status"] for row in plan.groups[0].history]
    assert "optimal_inaccurate" in statuses  # the case this is about
    assert plan.feasible and plan.converged and plan.iterations <= 8


def test_the_gap_decides_whether_an_inaccurate_solve_is_trusted():
    from companion.scvx.convex.base import SubproblemSolution
    from companion.scvx.steps import TRUSTED_GAP_FRACTION

    problem, _ = _converged_swap()
    engine = solver.ScvxEngine(problem, ScvxSettings())
    tol = engine.settings.tolerance

    def sol(status, gap):
        return SubproblemSolution(np.zeros(1), np.zeros(0), np.zeros(0), 0.0, status, 0.0, 0.0, gap=gap)

    assert engine._trusted(sol("optimal", float("nan")))
    assert engine._trusted(sol("optimal_inaccurate", 0.5 * TRUSTED_GAP_FRACTION * tol))
    assert not engine._trusted(sol("optimal_inaccurate", 2 * TRUSTED_GAP_FRACTION * tol))
    assert not engine._trusted(sol("optimal_inaccurate", float("nan")))  # residuals not met, or unknown
    assert not engine._trusted(sol("infeasible", 0.0))
