"""The generic SCvx loop on small problems whose answers are known."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from companion.plan.planner import plan_mission
from companion.scvx import solver
from companion.scvx.problem import Evaluation, ScvxProblem, SparsityPattern, TrustGroup
from companion.scvx.rules import MAX_PROXIMAL_WEIGHT, proximal_weight, updated_radius
from companion.scvx.settings import ScvxSettings
from tests.helpers import mission, vehicle


@dataclass
class OnUnitCircle(ScvxProblem):
    """minimise x0 + 0.5 x1  s.t.  x0^2 + x1^2 = 1 (non-convex), -3 <= x <= 3.

    The optimum is on the circle, at -(1, 0.5)/|(1, 0.5)|, cost -sqrt(1.25)."""

    start: tuple = (2.5, 2.0)

    def __post_init__(self):
        self.n = 2
        self.equality_pattern = SparsityPattern(np.zeros(2, int), np.arange(2), 1)

    def cost_expression(self, z):
        return z[0] + 0.5 * z[1]

    def cost(self, z):
        return float(z[0] + 0.5 * z[1])

    def convex_constraints(self, z, data):
        return [z >= -3, z <= 3]

    def equalities(self, z):
        return Evaluation(np.array([z @ z - 1.0]), 2 * z)

    def trust_groups(self):
        return [TrustGroup("x", np.array([[0, 1]]))]

    def initial_guess(self):
        return np.array(self.start, float)


@pytest.mark.parametrize("norm", ["1", "2", "inf"])
def test_converges_to_the_known_optimum_with_each_trust_region_norm(norm):
    settings = ScvxSettings(
        trust_region=0.5,
        trust_region_norm=norm,
        tolerance=1e-7,
        max_iterations=60,
        initial_guess_feasible=True,
        virtual_control_weight=10.0,
    )
    result = solver.solve(OnUnitCircle(), settings)
    assert result.converged
    expected = -np.array([1.0, 0.5]) / np.hypot(1.0, 0.5)
    assert np.allclose(result.z, expected, atol=2e-3)
    assert result.max_violation < 1e-5


#: Mao et al.'s rule alone: no restoration, no filter, no cut from the step, no relative stop
PLAIN = dict(restoration=False, filter_steps=0, shrink_from_step=False, relative_tolerance=0.0)


def test_acceptance_and_radius_follow_the_rho_thresholds():
    settings = ScvxSettings(
        trust_region=2.0,
        tolerance=1e-7,
        max_iterations=60,
        initial_guess_feasible=True,
        virtual_control_weight=10.0,
        rho0=0.0,
        rho1=0.25,
        rho2=0.7,
        shrink=2.0,
        grow=3.0,
        **PLAIN,
    )
    result = solver.solve(OnUnitCircle(start=(0.9, 1.2)), settings)
    history = result.history
    assert any(not h.accepted for h in history)  # a big first step is rejected
    for now, nxt in zip(history, history[1:]):
        if now.rho != now.rho or now is history[-1]:
            continue
        assert now.accepted == (now.rho >= settings.rho0)
        if now.rho < settings.rho1:
            assert nxt.trust_region == pytest.approx(now.trust_region / settings.shrink)
        elif now.rho >= settings.rho2:
            assert nxt.trust_region == pytest.approx(
                min(now.trust_region * settings.grow, settings.max_trust_region)
            )
        else:
            assert nxt.trust_region == pytest.approx(now.trust_region)


def test_a_rejected_step_inside_the_trust_region_cuts_below_its_own_length():
    """Halving a radius the step never reached repeats the same step: the cut starts from the
    step's length (IterationRecord.step, the fraction of the radius it used)."""
    settings = ScvxSettings(
        trust_region=8.0,
        tolerance=1e-7,
        max_iterations=60,
        initial_guess_feasible=True,
        virtual_control_weight=10.0,
        **dict(PLAIN, shrink_from_step=True),
    )
    result = solver.solve(OnUnitCircle(start=(0.9, 1.2)), settings)
    cuts = [
        (now, nxt)
        for now, nxt in zip(result.history, result.history[1:])
        if not now.accepted and now.step < 1.0 and now.kind == "step"
    ]
    assert cuts  # the first step from the far start stays well inside a radius of 8
    for now, nxt in cuts:
        expected = max(now.step * now.trust_region / settings.shrink, settings.min_trust_region)
        assert nxt.trust_region == pytest.approx(expected)
    assert result.converged and result.max_violation < 1e-5


#: Restoration on (the default), no filter: every rejected step is followed by its restoration.
RESTORING = ScvxSettings(
    trust_region=2.0,
    tolerance=1e-7,
    max_iterations=60,
    initial_guess_feasible=True,
    virtual_control_weight=10.0,
    filter_steps=0,
)


def test_a_rejected_step_is_restored_and_judged_against_its_prediction():
    """With restoration on, a rejected step is followed by a restoration solve from its point
    (inside the step's length); the restored point is judged with the step's prediction."""
    settings = RESTORING
    result = solver.solve(OnUnitCircle(start=(0.9, 1.2)), settings)
    pairs = [
        (a, b) for a, b in zip(result.history, result.history[1:]) if a.kind == "step" and not a.accepted
    ]
    assert pairs
    for step, restoration in pairs:
        assert restoration.kind == "restoration"
        assert restoration.predicted_decrease == step.predicted_decrease
        assert restoration.trust_region == pytest.approx(step.trust_region * min(step.step, 1.0))
        assert restoration.accepted == (restoration.rho >= settings.rho0)
    expected = -np.array([1.0, 0.5]) / np.hypot(1.0, 0.5)
    assert result.converged and np.allclose(result.z, expected, atol=2e-3)


def test_a_taken_restoration_updates_the_radius_from_the_rejected_steps_length():
    """The model over-reached at the rejected step's length, not at the radius: a restored point
    that is taken sets the next radius by its rho from that length (Mao et al.'s rule at the
    boundary), never from the larger radius the rejected step came from."""
    settings = RESTORING
    result = solver.solve(OnUnitCircle(start=(0.9, 1.2)), settings)
    h = result.history
    triples = [
        (a, b, c)
        for a, b, c in zip(h, h[1:], h[2:])
        if a.kind == "step" and not a.accepted and b.kind == "restoration" and b.accepted
    ]
    assert triples
    for step, restoration, after in triples:
        length = min(step.trust_region, restoration.trust_region)  # the rejected step's length
        assert restoration.trust_region < step.trust_region  # it stayed inside the radius
        assert after.trust_region == pytest.approx(updated_radius(settings, length, restoration.rho, 1.0))
    assert result.converged


def test_the_proximal_weight_keeps_its_term_resolvable_at_the_trust_radius():
    """w = max(proximal_weight, proximal_resolution / r^2), capped, so that w r^2 (the term for
    a coordinate moved the whole radius) never falls below the resolution at small radii."""
    s = ScvxSettings()
    assert proximal_weight(s, 1.0) == s.proximal_weight  # large radii: the weight as set
    for r in (0.1, 0.03, 0.01, 2e-3):
        assert proximal_weight(s, r) * r * r == pytest.approx(s.proximal_resolution)
    assert proximal_weight(s, 1e-5) == MAX_PROXIMAL_WEIGHT
    assert proximal_weight(ScvxSettings(proximal_weight=0.0), 0.01) == 0.0  # no term at all


def test_every_solve_gets_the_proximal_weight_of_its_own_radius():
    """Steps (at the state's radius) and restorations (at the rejected step's length) alike."""
    settings = RESTORING
    problem = OnUnitCircle(start=(0.9, 1.2))
    engine = solver.ScvxEngine(problem, settings)
    asked = []
    original = engine.sub.solve

    def recording(z, eq, ineq, radius, weight, radius_factors=None, proximal=0.0):
        asked.append((radius, proximal))
        return original(z, eq, ineq, radius, weight, radius_factors=radius_factors, proximal=proximal)

    engine.sub.solve = recording
    result = engine.run(engine.start())
    assert result.converged and len(asked) == len(result.history)
    radii = {rec.trust_region for rec in result.history}
    assert any(r < 0.3 for r in radii)  # where the resolution, not the weight, sets it
    for (radius, proximal), rec in zip(asked, result.history):
        assert radius == rec.trust_region and proximal == proximal_weight(settings, radius)


def test_no_convergence_is_reported_not_hidden():
    result = solver.solve(
        OnUnitCircle(), ScvxSettings(trust_region=0.01, max_iterations=3, virtual_control_weight=10.0)
    )
    assert not result.converged and "no convergence in 3 iterations" in result.reason
    assert len(result.history) == 3


@pytest.mark.parametrize("norm", ["1", "2"])
def test_min_time_with_other_trust_region_norms(norm):
    v = vehicle("a", (0, 0, 0), (23, 0, 0), vmax=8.0)
    base = plan_mission(mission([v], nodes=30))
    other = plan_mission(mission([v], nodes=30, scvx=ScvxSettings(trust_region_norm=norm)))
    assert other.feasible and other.final_time == pytest.approx(base.final_time, rel=1e-4)


def test_converged_means_within_the_feasibility_tolerance():
    """A loose stopping tolerance stops SCvx while the last full step still carries its
    linearisation error (the circle's cost pulls every step to the trust-region edge): the
    point is then polished with shrinking steps until it meets the feasibility tolerance."""
    loose = dict(
        trust_region=0.5,
        tolerance=1e-3,
        max_iterations=60,
        initial_guess_feasible=True,
        virtual_control_weight=10.0,
        feasibility_tolerance=1e-9,
        **PLAIN,
    )
    unpolished = solver.solve(OnUnitCircle(), ScvxSettings(**loose, max_polish_steps=0))
    assert unpolished.converged and not unpolished.feasible and unpolished.max_violation > 1e-6
    assert "infeasible point" in unpolished.reason
    result = solver.solve(OnUnitCircle(), ScvxSettings(**loose, max_polish_steps=10))
    assert result.converged and result.feasible and result.reason == "converged"
    assert result.max_violation <= 1e-9


@dataclass
class OnUnitCircleInABox(OnUnitCircle):
    """The same, inside |x| <= 0.5: the circle is out of reach, the problem infeasible."""

    start: tuple = (0.5, 0.5)

    def convex_constraints(self, z, data):
        return [z >= -0.5, z <= 0.5]


def test_an_infeasible_stationary_point_is_named_not_called_a_solution():
    settings = ScvxSettings(
        trust_region=0.5,
        tolerance=1e-7,
        max_iterations=60,
        initial_guess_feasible=True,
        virtual_control_weight=10.0,
    )
    result = solver.solve(OnUnitCircleInABox(), settings)
    assert result.converged and not result.feasible
    assert "infeasible point" in result.reason and "virtual control left" in result.reason
    assert result.max_violation == pytest.approx(0.5, abs=1e-6)  # |z|^2 - 1 at the corner
