"""The planner's repair rounds (lambda escalation, dense refinement) resume SCvx from a converged
point; a round that fails must not lose that point (issue 11, item 5). And the history rows
the rounds write say their units."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.mission import load_mission
from companion.mission.model import Cylinder
from companion.plan import planner, repair
from companion.plan.output import plan_to_dict
from companion.scvx import solver
from companion.scvx.records import ScvxResult
from tests.helpers import MISSION_CONFIGS, mission, vehicle


def _cage():
    """A goal ringed by pillars too close for the keep-outs: SCvx converges with virtual control
    left, and the planner raises lambda."""
    ring = [
        Cylinder((10 + 3 * np.cos(t), 3 * np.sin(t)), 1.0, 0.3) for t in np.linspace(0, 2 * np.pi, 9)[:-1]
    ]
    return mission([vehicle("a", (0, 0, -3), (10, 0, -3))], obstacles=ring)


FAILED = "no convergence in 50 iterations (forced by the test)"


class FailingResumes:
    """scvx.solve as the planner calls it, every solve after the first reported as not
    converged (its rows, iterates and point as they were): a repair round that fails."""

    def __init__(self):
        self.real = solver.solve
        self.results: list[ScvxResult] = []
        self.problem = None

    def __call__(self, problem, *args, **kwargs):
        result = self.real(problem, *args, **kwargs)
        if self.results:
            result = dataclasses.replace(result, converged=False, reason=FAILED)
        else:
            self.problem = problem
        self.results.append(result)
        return result


@pytest.mark.parametrize(
    "case, stage",
    [("rod_around_pillar", "dense refinement round 1"), ("cage", "lambda escalation 1")],
)
def test_a_repair_round_that_fails_keeps_the_converged_plan(monkeypatch, case, stage):
    m = _cage() if case == "cage" else load_mission(MISSION_CONFIGS / f"{case}.yaml")
    solves = FailingResumes()
    monkeypatch.setattr(solver, "solve", solves)
    plan = planner.plan_mission(m)
    # (a refinement round of a flight from rest to rest first tries its one-solve attempts at
    # fixed, stretched time steps: repair.ROUND_TIME_STRETCHES; they fail too)
    first, *resumed = solves.results
    assert first.converged and not any(r.converged for r in resumed)  # the round really failed
    group = plan.groups[0]
    # the converged point survives: the group is converged, its plan is the first solve's
    assert group.converged and plan.converged and plan.status == "infeasible"
    assert group.feasible_point == first.feasible
    vehicles = planner.coupled_groups(m)[0]
    expected = planner.trajectories_from(solves.problem, first.z, vehicles)
    for v in vehicles:
        assert np.array_equal(plan.trajectories[v.name].position, expected[v.name].position)
    assert group.reason.startswith(first.reason)
    assert f"the resumed solve of {stage} did not converge ({FAILED})" in group.reason
    assert "the converged point of the first solve is kept" in group.reason
    # history and iterates keep every round's rows, numbered across the rounds
    assert group.iterations == sum(len(r.history) for r in solves.results)
    assert [row["iteration"] for row in group.history] == list(range(1, group.iterations + 1))
    assert len(group.iterate_positions) == sum(len(r.iterates) for r in solves.results)


def test_without_the_failure_the_same_missions_repair_and_converge():
    """The real rounds of the two missions above converge: nothing is kept from before."""
    plan = planner.plan_mission(load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml"))
    assert plan.feasible and plan.groups[0].reason == "converged"
    cage = planner.plan_mission(_cage())
    assert cage.converged and "kept" not in cage.groups[0].reason


@dataclasses.dataclass
class _Line:
    """A problem whose cost is z[0]: all _kept needs of one."""

    def cost(self, z):
        return float(z[0])


def _result(cost: float, converged: bool = True, reason: str = "converged") -> ScvxResult:
    return ScvxResult(np.array([cost]), converged, reason, 1)


def _candidate(cost: float, feasible: bool, stage: str) -> repair._Candidate:
    return repair._Candidate(_result(cost), feasible, stage)


def test_kept_is_the_feasible_candidate_of_least_cost():
    problem = _Line()
    a, b = _candidate(5.0, True, "the first solve"), _candidate(4.0, True, "dense refinement round 1")
    last = _candidate(3.0, False, "dense refinement round 2")
    kept = repair._kept(problem, [a, b, last], last.result, last.stage)
    assert kept.z[0] == 4.0 and "the converged point of dense refinement round 1 is kept" in kept.reason
    assert "a later round converged to a worse point" in kept.reason
    # a cheaper infeasible point does not beat a feasible one
    c = _candidate(1.0, False, "the first solve")
    assert repair._kept(problem, [c, a], a.result, a.stage) is a.result


def test_kept_without_a_feasible_candidate_is_the_latest():
    problem = _Line()
    a, b = _candidate(1.0, False, "the first solve"), _candidate(2.0, False, "lambda escalation 1")
    assert repair._kept(problem, [a, b], b.result, b.stage) is b.result
    failed = _result(0.5, converged=False, reason="no convergence in 50 iterations")
    kept = repair._kept(problem, [a, b], failed, "lambda escalation 2")
    assert kept.z[0] == 2.0 and kept.converged
    assert kept.reason == (
        "converged; the resumed solve of lambda escalation 2 did not converge (no convergence in"
        " 50 iterations): the converged point of lambda escalation 1 is kept"
    )
    # nothing converged: the first solve's result as it is
    assert repair._kept(problem, [], failed, "the first solve") is failed


def test_history_rows_say_their_units():
    plan = planner.plan_mission(load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml"))
    out = plan_to_dict(plan)["scvx"]
    units = out["history_units"]
    assert units["cost"] == "s"  # free final time: the cost is T
    for key in ("virtual_control", "trust_region", "predicted_decrease", "defect"):
        assert units[key] == "scaled"
    numeric = {k for row in out["history"] for k, v in row.items() if isinstance(v, float)}
    assert numeric <= set(units), numeric - set(units)
    # the cost is the flight time in seconds: the last accepted row's is the plan's
    accepted = [row for row in out["history"] if row["accepted"]]
    assert accepted[-1]["cost"] == pytest.approx(plan.final_time, rel=1e-9)
