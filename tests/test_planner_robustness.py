"""Planner reliability (issue 9): sane missions it used to fail, hints that must not matter, and
a seeded sweep in which no plan may claim a feasibility that an independent re-check refutes.

The sweep and the re-check are tools/robustness.py's (loaded from the tools folder), so the
benchmark and this test judge plans the same way.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.mission import parse_mission
from companion.mission.model import Cylinder
from companion.plan.planner import plan_mission, vehicle_spec
from companion.plan.trajectory import VehicleTrajectory
from companion.plan.verify import ZOOM_INTERVALS, continuous_minimum, verify
from companion.scvx.problems.trajectory import G_NED, time_lower_bound
from tests.helpers import bisect_min_time, mission, vehicle

_TOOL = Path(__file__).resolve().parents[1] / "tools" / "robustness.py"


def _load_tool():
    spec = importlib.util.spec_from_file_location("companion_tools_robustness", _TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    return module


robustness = _load_tool()

MIN_TIME = """\
name: {name}
origin: {{lat: 47.397742, lon: 8.545594, alt: 488.0}}
defaults:
  limits: {{max_speed: 8.0, max_thrust_accel: 15.0}}
planner: {{final_time: free, nodes: 40{extra}}}
vehicles:
  - name: alpha
    start: {{position: [0, 0, -2], velocity: [0, 0, 0]}}
    goal:  {{position: {goal}, velocity: {vf}}}
"""
#: The hint tests arrive at 1 m/s: from rest to rest a lone vehicle starts at its exact optimum
#: (companion.plan.exact) and no hint reaches SCvx.
ARRIVING = "[1, 0, 0]"

ROD = """\
name: rod
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 3.0, max_thrust_accel: 15.0, max_tilt_deg: 35}
planner: {final_time: free, nodes: 40}
vehicles:
  - name: alpha
    start: {position: [0, -1, -3]}
    goal:  {position: [20, -1, -3]}
  - name: bravo
    start: {position: [0, 1, -3]}
    goal:  {position: [20, 1, -3]}
links:
  - {between: [alpha, bravo], length: 2.0, max_slope_deg: 15}
obstacles:
  - {type: cylinder, center: [10, 0], radius: 1.5, margin: 0.3}
separation: 1.0
"""


def _plan(text: str, time_guess=None):
    m = parse_mission(text, "<test>")
    if time_guess is not None:  # the loader bounds the hint; the planner's API does not
        m = dataclasses.replace(m, planner=dataclasses.replace(m.planner, time_guess=time_guess))
    return m, plan_mission(m)


def _sound(m, plan) -> None:
    """feasible, and an independent dense re-check (the robustness tool's) agrees"""
    assert plan.status == "feasible", plan.reasons
    assert robustness.recheck(m, plan) == []


def test_a_1_mm_leg_is_a_short_feasible_flight():
    """It used to "converge" to T = 5e-14 s with the leg flown by virtual control (the position
    scale was floored at 1 m, so teleporting 1 mm cost 1/1000 of flying it)."""
    m, exact_start = _plan(MIN_TIME.format(name="one_mm", extra="", goal="[0.001, 0, -2]", vf="[0, 0, 0]"))
    # and SCvx from its own straight-line guess (where the scale bug was), not the exact start
    own = plan_mission(m, initial_guess=lambda problem, vehicles: problem.initial_guess())
    t_star = bisect_min_time(m.vehicles[0], m.planner.nodes)
    for plan in (exact_start, own):
        _sound(m, plan)
        assert 0.0 < plan.final_time <= 1.005 * t_star
        assert plan.final_time >= t_star * (1 - 2e-4)
        assert plan.iterations <= 10


def test_a_sub_millimetre_leg_far_from_the_origin_is_flown_not_hovered():
    """A 0.1 mm leg 36 m from the origin passed np.allclose's relative tolerance as 'already at
    the goal' and got a hover plan that ended 0.1 mm off (reported infeasible)."""
    m, plan = _plan(
        MIN_TIME.format(name="far", extra="", goal="[20.0001, 30, -2]", vf="[0, 0, 0]").replace(
            "position: [0, 0, -2]", "position: [20, 30, -2]"
        )
    )
    _sound(m, plan)
    assert plan.final_time > 0.0


@pytest.fixture(scope="module")
def unhinted():
    return {
        "single": _plan(MIN_TIME.format(name="nohint", extra="", goal="[20, 8, -6]", vf=ARRIVING))[1],
        "rod": _plan(ROD)[1],
    }


@pytest.mark.parametrize("hint", [1e-12, 1e6])
def test_a_time_guess_is_only_a_hint(unhinted, hint):
    """time_guess 1e-12 s used to converge to T ~ 1e-21 s with metre-sized defects, and 1e6 s
    to a failed subproblem: the hint was the time scale itself. Now the scale is physical and
    the hint is clamped into [lower bound, 2 x estimate]: same answer as without it."""
    m, plan = _plan(MIN_TIME.format(name="hint", extra="", goal="[20, 8, -6]", vf=ARRIVING), time_guess=hint)
    _sound(m, plan)
    assert plan.final_time == pytest.approx(unhinted["single"].final_time, rel=5e-3)
    assert plan.iterations <= 10


@pytest.mark.parametrize("hint", [1e-12, 1e6])
def test_a_time_guess_is_only_a_hint_for_a_rod_pair(unhinted, hint):
    m, plan = _plan(ROD, time_guess=hint)
    _sound(m, plan)
    assert plan.final_time == pytest.approx(unhinted["rod"].final_time, rel=5e-3)


def test_boundary_velocities_that_force_a_turn_round():
    """Moving down at 1.1 m/s, to end 3 cm away moving down again: the vehicle must stop, climb
    and come back. The straight-line estimate said 0.09 s (10x short, so SCvx sat at T ~ 0.02 s
    on virtual control); the per-axis bound sees the turn-round and the plan is the optimum."""
    v = vehicle("a", (0, 0, -5), (0.02, -0.02, -5), v0=(0, 0, 1.1), vf=(0, 0.3, 1.3), vmax=5.0, amax=13.5)
    m = mission([v], nodes=30)
    plan = plan_mission(m)
    _sound(m, plan)
    t_star = bisect_min_time(v, 30)
    assert time_lower_bound(vehicle_spec(v)) <= t_star
    assert t_star * (1 - 2e-4) <= plan.final_time <= 1.005 * t_star


@pytest.mark.parametrize("hint", [0.05, 600.0])
def test_the_loaders_extreme_hints_are_harmless(unhinted, hint):
    m, plan = _plan(
        MIN_TIME.format(name="hint", extra=f", time_guess: {hint:g}", goal="[20, 8, -6]", vf=ARRIVING)
    )
    _sound(m, plan)
    assert plan.final_time == pytest.approx(unhinted["single"].final_time, rel=5e-3)


def test_an_impossible_mission_is_reported_never_passed_off():
    """A goal inside a pillar: never feasible; the status and the reasons say so."""
    m = mission([vehicle("a", (0, 0, -3), (10, 0.5, -3))], obstacles=[Cylinder((10.0, 0.0), 1.5, 0.3)])
    plan = plan_mission(m)
    assert not plan.feasible and plan.status in ("infeasible", "not_converged")
    assert any("a enters obstacle 0 keep-out" in r for r in plan.reasons), plan.reasons


def _flyby(offset: float) -> tuple:
    """A vehicle at 10 m/s flying straight past a pillar whose axis lies 0.1 m after a 50 Hz
    sample, `offset` metres inside the keep-out at closest approach."""
    speed, keep_out = 10.0, 1.0
    v = vehicle("a", (-10, 0, -3), (10, 0, -3), v0=(speed, 0, 0), vf=(speed, 0, 0), vmax=12.0)
    m = mission([v], obstacles=[Cylinder((0.1, keep_out - offset), keep_out, 0.0)])
    t = np.linspace(0.0, 2.0, 3)
    tr = VehicleTrajectory(
        "a",
        t,
        np.array([[-10.0 + speed * s, 0.0, -3.0] for s in t]),
        np.tile([speed, 0.0, 0.0], (3, 1)),
        np.tile(-G_NED, (3, 1)),
    )
    return m, tr


def test_verify_catches_a_keep_out_cut_between_its_samples():
    m, tr = _flyby(0.001)
    # every 50 Hz sample (every 0.2 m) stays clear of the keep-out ...
    s = tr.sample(np.arange(0.0, 2.0, 0.02)).position
    assert (np.linalg.norm(s[:, :2] - [0.1, 0.999], axis=1) > 1.0).all()
    # ... but the flight between them does not: the check is continuous in time
    result = verify(m, {"a": tr})
    assert not result.feasible
    assert result.margins["obstacle_clearance_dense_m"] == pytest.approx(-0.001, abs=1e-6)
    m, tr = _flyby(-0.001)  # clear by 1 mm: feasible
    assert verify(m, {"a": tr}).feasible


def test_continuous_minimum_finds_the_dip_between_samples_and_skips_plateaus():
    grid = np.linspace(0.0, 1.0, 11)
    value, at = continuous_minimum(lambda t: np.abs(np.asarray(t) - 0.123456) - 0.01, grid)
    assert value == pytest.approx(-0.01, abs=1e-8) and at == pytest.approx(0.123456, abs=1e-8)
    # a hold (constant margin) is one plateau, not a thousand minima to refine
    calls = []

    def hold(t):
        calls.append(np.size(t))
        return np.maximum(np.asarray(t, float) - 0.5, 0.0) + 1.0

    value, _ = continuous_minimum(hold, np.linspace(0.0, 1.0, 2001))
    # (each refining call samples one bracket)
    assert value == pytest.approx(1.0) and max(calls[1:]) == ZOOM_INTERVALS + 1


def test_seeded_sweep_has_no_silently_wrong_plan_and_no_crash():
    drafts = robustness.generate(12, seed=20260209)
    outcomes = [robustness.run_one(d) for d in drafts]
    bad = [(o.name, o.result, o.detail) for o in outcomes if o.result in ("SILENT", "CRASH")]
    assert not bad
    assert {o.result for o in outcomes} <= {"feasible", "infeasible", "not_converged"}
    assert sum(o.result == "feasible" for o in outcomes) >= 9, [
        (o.name, o.result, o.detail) for o in outcomes
    ]


def test_a_fleet_swap_that_crawled_converges_in_few_iterations():
    """Six vehicles trading places through the centre with separation (the robustness sweep's
    seed 0, fleet_059) used to end unconverged after 50 iterations: rejected steps halved a
    radius the step never reached, then accepted steps at rho ~ 0.4 held it at 0.004 while the
    flight time crawled. Restoration steps (the time step held: exact dynamics) keep each
    step's gain, and the radius is cut from the step's own length."""
    draft = next(d for d in robustness.generate(60, seed=0) if d.name == "fleet_059")
    plan = plan_mission(draft.mission)
    _sound(draft.mission, plan)
    assert plan.iterations <= 20


def test_a_slow_time_hint_costs_no_iteration(unhinted):
    """A hint slower than the physical estimate (10 s for a 3.3 s flight) only made the first
    guess hover; it is taken no slower than the estimate, so the plan is the unhinted one."""
    m, plan = _plan(MIN_TIME.format(name="hint", extra=", time_guess: 10", goal="[20, 8, -6]", vf=ARRIVING))
    _sound(m, plan)
    assert plan.iterations <= unhinted["single"].iterations
    # (the same plan, to the solver's rounding: the cached subproblem keeps the equilibration of
    # the mission it was built for, so bits differ with what was planned before)
    assert plan.final_time == pytest.approx(unhinted["single"].final_time, rel=1e-7)


OVERLAPPING_PILLARS = """\
name: pillars_097
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 7.636847, max_thrust_accel: 16.824493}
planner: {final_time: free, nodes: 30}
vehicles:
  - name: a
    start: {position: [-6.628999, 6.677544, -2.319534]}
    goal:  {position: [-25.480252, 20.021950, -3.006949]}
obstacles:
  - {type: cylinder, center: [-10.636990, 11.558126], radius: 1.684426, margin: 0.337890}
  - {type: cylinder, center: [-13.405452, 10.034098], radius: 1.365580, margin: 0.473993}
"""


def test_two_pillars_whose_keep_outs_overlap_are_passed_as_one_wall():
    """The random sweep's one failure (tools/robustness.py seed 0): the guess went round the
    first pillar into the second, and SCvx converged 0.7 m inside it (44 iterations)."""
    m, plan = _plan(OVERLAPPING_PILLARS)
    _sound(m, plan)
    assert plan.iterations <= 20


def _sweep_rod_planned_with_and_without(seed: int, name: str, **change):
    """A rod pair of the bench sweep (robustness.generate's rods, ``seed``) planned with the
    default SCvx settings and with ``change`` made to them: (default plan, changed plan)."""
    count = int(name.split("_")[1]) + 1
    m = [d for d in robustness.generate(count, seed, kinds=("rod",)) if d.name == name][0].mission
    scvx = dataclasses.replace(m.planner.scvx, **change)
    changed = dataclasses.replace(m, planner=dataclasses.replace(m.planner, scvx=scvx))
    return plan_mission(m), plan_mission(changed)


def test_the_proximal_term_keeps_steps_off_the_optimal_face():
    """rod_045 of the bench's sweep (seed 0): without the proximal term every step from the
    fourth on walks along the subproblem's optimal face into the rod's curvature and is
    rejected (21 iterations); with it the plan converges in a few and flies no longer."""
    with_term, without = _sweep_rod_planned_with_and_without(0, "rod_045", proximal_weight=0.0)
    assert with_term.feasible and with_term.converged and without.feasible
    assert with_term.iterations <= 10 < 15 <= without.iterations
    assert with_term.final_time <= without.final_time * (1 + 1e-6)


def test_the_proximal_term_keeps_steps_off_the_face_at_small_radii_too():
    """rod_033 of the sweep's third seed: its flight time settles in three steps, then its
    restoring steps run at radii of 0.01-0.05, where 1e-5 x r^2 is at Clarabel's tolerances: the
    solver returned the face's centre, on the boundary, rejected at rho -0.7 to -3.7 (22
    iterations). With the weight kept at resolution / r^2 (ScvxSettings.proximal_resolution)
    the steps stay short and are taken, and the flight is no longer."""
    resolved, unresolved = _sweep_rod_planned_with_and_without(2, "rod_033", proximal_resolution=0.0)
    assert resolved.feasible and resolved.converged and unresolved.feasible
    assert resolved.iterations <= 15 < 20 <= unresolved.iterations
    assert resolved.final_time <= unresolved.final_time * (1 + 1e-6)


def test_the_exact_model_stop_needs_a_point_that_meets_the_constraints():
    """pillars_067 (seed 2): stopping on an exact-model step whose point still missed the
    constraints left it to a finishing restoration, whose residue, of one sign, re-integrated
    4.5e-5 m off the plan; the independent re-check flagged it. It must pass the re-check."""
    draft = [d for d in robustness.generate(100, 2, kinds=("pillars",)) if d.name == "pillars_067"][0]
    outcome = robustness.run_one(draft)
    assert outcome.result == "feasible", outcome.detail
