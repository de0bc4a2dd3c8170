"""The SCvx loop as an engine a caller steps (the daemon's view): an explicit state, one
subproblem solve per step, a deadline or an abort that stops it with the point reached so far
(never called converged), and a resume that reaches the same answer as one uninterrupted
solve."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from companion.mission import load_mission
from companion.plan.planner import build_problem, coupled_groups
from companion.scvx import solver
from companion.scvx.settings import ScvxSettings
from tests.helpers import MISSION_CONFIGS
from tests.test_scvx_loop import OnUnitCircle

CIRCLE = ScvxSettings(
    trust_region=0.5,
    tolerance=1e-7,
    max_iterations=60,
    initial_guess_feasible=True,
    virtual_control_weight=10.0,
)


@pytest.fixture(scope="module")
def rod():
    """The demo's mission: a rod pair around a pillar (the engine on a real problem)."""
    m = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    return build_problem(m, coupled_groups(m)[0]), m.planner.scvx


def _same(a: solver.ScvxResult, b: solver.ScvxResult) -> None:
    assert np.array_equal(a.z, b.z)
    assert (a.converged, a.reason, a.iterations, a.feasible) == (
        b.converged,
        b.reason,
        b.iterations,
        b.feasible,
    )
    assert [h.rho for h in a.history] == pytest.approx([h.rho for h in b.history], nan_ok=True)


@pytest.mark.parametrize("case", ["circle", "rod"])
def test_stepping_by_hand_is_solve(case, rod):
    problem, settings = (OnUnitCircle(), CIRCLE) if case == "circle" else rod
    whole = solver.solve(problem, settings)
    engine = solver.ScvxEngine(problem, settings)
    state = engine.start()
    records = []
    while not state.done:
        records.append(engine.step(state))
    assert engine.step(state) is None  # a finished state takes no more steps
    by_hand = engine.result(state)
    _same(by_hand, whole)
    assert records == by_hand.history and whole.converged


def test_a_deadline_stops_with_the_point_so_far_not_converged():
    problem = OnUnitCircle()
    engine = solver.ScvxEngine(problem, CIRCLE)
    state = engine.start()
    for _ in range(4):
        engine.step(state)
    stopped = engine.run(state, deadline=time.monotonic())  # already passed: no further step
    assert not stopped.converged and "deadline" in stopped.reason
    assert stopped.iterations == 4 == state.iterations
    assert np.array_equal(stopped.z, state.z_ref)  # the reference: the last accepted point
    accepted = [h for h in stopped.history if h.accepted]
    assert stopped.z is not None and accepted and np.isfinite(stopped.max_violation)


def test_a_deadline_leaves_room_for_the_longest_step():
    """run() starts no step that would end after the deadline at the pace seen so far."""
    engine = solver.ScvxEngine(OnUnitCircle(), CIRCLE)
    state = engine.start()
    engine.step(state)
    state.longest_step_s = 3600.0  # as if one step took an hour
    result = engine.run(state, deadline=time.monotonic() + 60.0)
    assert state.iterations == 1 and not result.converged


def test_resuming_after_a_deadline_or_an_abort_reaches_the_same_answer(rod):
    for problem, settings in ((OnUnitCircle(), CIRCLE), rod):
        whole = solver.solve(problem, settings)
        engine = solver.ScvxEngine(problem, settings)
        state = engine.start()
        engine.step(state)
        first = engine.run(state, deadline=time.monotonic() - 1.0)
        assert not first.converged
        calls = []
        # one more step (the lambda runs inside this iteration, so binding the loop variable is right)
        aborted = engine.run(state, abort=lambda: calls.append(1) or len(calls) > 1)  # noqa: B023
        assert not aborted.converged and "aborted" in aborted.reason and state.iterations == 2
        _same(engine.run(state), whole)


def test_solve_takes_a_deadline_and_an_abort():
    problem = OnUnitCircle()
    assert not solver.solve(problem, CIRCLE, abort=lambda: True).converged
    result = solver.solve(problem, CIRCLE, deadline=time.monotonic() - 1.0)
    assert not result.converged and result.iterations == 0
    assert np.array_equal(result.z, problem.initial_guess())  # nothing solved: the start


def test_the_iteration_limit_ends_the_state(rod):
    problem, settings = rod
    engine = solver.ScvxEngine(problem, dataclasses.replace(settings, max_iterations=1))
    result = engine.run(engine.start())
    assert not result.converged and "no convergence in 1 iterations" in result.reason
    assert result.iterations == 1


def test_two_engines_of_one_shape_can_be_stepped_in_turn():
    """Missions of one shape share a cached subproblem; stepping their engines alternately
    (the daemon planning two uploads) gives each its own answer."""
    m = load_mission(MISSION_CONFIGS / "min_time_single.yaml")
    other = dataclasses.replace(
        m,
        vehicles=(
            dataclasses.replace(
                m.vehicles[0], goal=dataclasses.replace(m.vehicles[0].goal, position=(12.0, -9.0, -3.0))
            ),
        ),
    )
    problems = [build_problem(x, coupled_groups(x)[0]) for x in (m, other)]
    alone = [solver.solve(p, m.planner.scvx) for p in problems]
    engines = [solver.ScvxEngine(p, m.planner.scvx) for p in problems]
    assert engines[0].sub is engines[1].sub  # one cached subproblem
    states = [e.start() for e in engines]
    while not all(s.done for s in states):
        for e, s in zip(engines, states):
            e.step(s)
    for e, s, a in zip(engines, states, alone):
        _same(e.result(s), a)


def test_the_solver_module_keeps_its_public_names():
    """companion.scvx.solver is split into records, merit, rules and steps; its names stay."""
    from companion.scvx import merit, records, steps

    assert solver.IterationRecord is records.IterationRecord and solver.ScvxResult is records.ScvxResult
    assert solver.ScvxState is records.ScvxState and solver.merit is merit.merit
    assert issubclass(solver.ScvxEngine, steps.ScvxSteps)
    for name in solver.__all__:
        assert hasattr(solver, name), name
