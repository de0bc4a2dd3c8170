"""A rod's length between the nodes: the mid-interval band (couplings.RodMidLength), which the
planner's dense refinement adds to a problem whose rod it finds off its length between the
nodes by more than the band (TrajectoryProblem.with_rod_bands, companion.plan.repair)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from companion.mission import load_mission, parse_mission
from companion.plan import planner, repair
from companion.plan.verify import Tolerances
from companion.scvx import solver, subproblem
from tests.helpers import MISSION_CONFIGS

#: A rod pair round a pillar (the bench sweep's rod_047, seed 1) whose plan without the band
#: met the rod's length to 0.1 % at the nodes and was off by 1.1 % between them, where the
#: verifier allows 1 %: the relative thrust of its ends bent their parabolas in and out.
ROD_BULGE = """
name: rod_bulge
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 2.796366, max_thrust_accel: 17.352641}
planner: {final_time: free, nodes: 30}
vehicles:
  - name: a
    start: {position: [5.363230, -2.506586, -7.941730], velocity: [0, 0, 0]}
    goal:  {position: [-5.621432, 19.383351, -7.941730], velocity: [0, 0, 0]}
  - name: b
    start: {position: [6.290518, -2.019374, -7.941730], velocity: [0, 0, 0]}
    goal:  {position: [-5.020632, 18.525285, -7.941730], velocity: [0, 0, 0]}
links:
  - {between: [a, b], length: 1.047492, max_slope_deg: 19.248496}
obstacles:
  - {type: cylinder, center: [0.436352, 8.442046], radius: 1.358011, margin: 0.123025}
separation: 1.0
"""


def _problem(mission):
    return planner.build_problem(mission, planner.coupled_groups(mission)[0])


def _dense_length_error(plan, a: str, b: str, length: float) -> float:
    """max | |p_a - p_b| - length | / length over the flight, sampled at 2 kHz."""
    t = np.linspace(0.0, plan.final_time, int(2000 * plan.final_time))
    pa, pb = plan.trajectories[a].sample(t).position, plan.trajectories[b].sample(t).position
    return float(np.abs(np.linalg.norm(pa - pb, axis=1) - length).max() / length)


@pytest.mark.parametrize("free_time", [True, False])
def test_the_bands_jacobian_is_the_derivative_of_its_rows(free_time):
    mission = parse_mission(ROD_BULGE, "<rod_bulge>")
    if not free_time:
        mission = dataclasses.replace(mission, planner=dataclasses.replace(mission.planner, final_time=9.5))
    problem = _problem(mission).with_rod_bands()
    (band,) = problem.rod_mid_terms
    assert band.n_rows == 2 * (problem.N - 1)
    z = problem.initial_guess() + 0.01 * np.random.default_rng(0).standard_normal(problem.n)
    pattern = problem.inequality_pattern
    jac = sp.csr_matrix(
        (problem.inequalities(z).jacobian, (pattern.rows, pattern.cols)), shape=(pattern.n_rows, problem.n)
    ).toarray()
    rows = slice(pattern.n_rows - band.n_rows, pattern.n_rows)  # the band's rows are the last
    h = 1e-7
    numeric = np.empty((band.n_rows, problem.n))
    for c in range(problem.n):
        up, down = z.copy(), z.copy()
        up[c] += h
        down[c] -= h
        numeric[:, c] = (problem.inequalities(up).values[rows] - problem.inequalities(down).values[rows]) / (
            2 * h
        )
    np.testing.assert_allclose(jac[rows], numeric, atol=1e-7)
    # the rows are the mid-interval length against length (1 -+ band), in scaled units
    x = problem.unpack(z)
    i, j, dt = band.rod.i, band.rod.j, x["dt"]
    d = (
        x["p"][i, :-1]
        - x["p"][j, :-1]
        + (x["v"][i, :-1] - x["v"][j, :-1]) * dt / 2
        + (x["a"][i, 1:] - x["a"][j, 1:]) * dt**2 / 8  # NED: the two ends' g cancels
    )
    length = np.linalg.norm(d, axis=1)
    values = problem.inequalities(z).values[rows] * problem.L
    np.testing.assert_allclose(
        values[: problem.N - 1], band.rod.length * (1 - band.band) - length, atol=1e-12
    )
    np.testing.assert_allclose(
        values[problem.N - 1 :], length - band.rod.length * (1 + band.band), atol=1e-12
    )


def test_a_banded_problem_has_the_same_variables_and_keeps_the_inflations():
    problem = _problem(parse_mission(ROD_BULGE, "<rod_bulge>"))
    assert not problem.rod_mid_terms
    for k, term in enumerate(problem.inequality_terms):
        term.inflation = 1e-3 * (k + 1)
    banded = problem.with_rod_bands()
    assert banded.n == problem.n and banded.structure_key() != problem.structure_key()
    assert len(banded.inequality_terms) == len(problem.inequality_terms) + 1
    assert [t.inflation for t in banded.inequality_terms[:-1]] == [
        t.inflation for t in problem.inequality_terms
    ]
    assert banded.with_rod_bands() is banded
    z = problem.initial_guess()
    np.testing.assert_array_equal(banded.unpack(z)["p"], problem.unpack(z)["p"])


def test_a_rod_off_its_length_between_the_nodes_is_planned_again_within_its_band(monkeypatch):
    """The first solve's plan is off by more than the verifier allows between the nodes; the
    refinement round adds the band, in a subproblem built in place of the first (the cache
    keeps one per group), and the plan that comes back meets the length between the nodes."""
    solves = []
    real = solver.solve

    def spy(problem, settings, z0=None, **kwargs):
        result = real(problem, settings, z0=z0, **kwargs)
        solves.append((problem, result, settings, z0))
        return result

    monkeypatch.setattr(solver, "solve", spy)
    subproblem.clear_cache()
    mission = parse_mission(ROD_BULGE, "<rod_bulge>")
    plan = planner.plan_mission(mission)
    link = mission.links[0]
    allowed = Tolerances().rod_dense_rel
    first_problem, first, _, _ = solves[0]
    assert not first_problem.spec.rod_mid_bands
    unbanded = planner.trajectories_from(first_problem, first.z, mission.vehicles)
    t = np.linspace(0.0, unbanded["a"].final_time, 20000)
    gap = np.linalg.norm(unbanded["a"].sample(t).position - unbanded["b"].sample(t).position, axis=1)
    assert np.abs(gap - link.length).max() > allowed * link.length  # what the band is for
    assert plan.feasible and plan.verification.feasible
    assert plan.groups[0].problem.spec.rod_mid_bands
    assert _dense_length_error(plan, "a", "b", link.length) <= allowed
    assert len(subproblem.default_cache()) == 1  # the banded one, in place of the first
    # the round, on the banded problem: a restoration at a fixed, 0.1 % longer time step that
    # takes the violation most of the way (repair.SECOND_RESTORATION), and a second from its
    # point that meets it: two solves, no resumed solve with dt free
    assert [p.spec.rod_mid_bands for p, _, _, _ in solves] == [False, True, True]
    (_, once, s1, z1), (_, twice, s2, z2) = solves[1:]
    assert s1.restore_first and s2.restore_first and s1.max_iterations == s2.max_iterations == 1
    assert not once.converged and twice.converged
    np.testing.assert_array_equal(z2, once.iterates[-1])
    stretch = repair.ROUND_TIME_STRETCHES[0]
    t_first = first_problem.unpack(first.z)["t"][-1]
    assert plan.final_time == pytest.approx((1 + stretch) * t_first, rel=1e-9)
    assert plan.iterations == len(first.history) + 2


def test_an_ordinary_rod_flight_gets_no_band():
    """The bench's rod pair is off its length by well under the band between the nodes: its
    problem is built once, without the band's rows."""
    mission = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    plan = planner.plan_mission(mission)
    assert plan.feasible and not plan.groups[0].problem.spec.rod_mid_bands
    link = mission.links[0]
    a, b = link.between
    assert _dense_length_error(plan, a, b, link.length) < plan.groups[0].problem.spec.rod_mid_band_rel
