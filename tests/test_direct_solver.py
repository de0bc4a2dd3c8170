"""The direct Clarabel path solves the same subproblems as the cvxpy reference (issue 10).

Both backends must give the same plan — final time within 1e-6 relative, positions within 1e-5 m
(or within ten times what the reference itself moves under a hair's change of a Clarabel setting,
where it does not pin the plan down to 1e-5 m), the same SCvx iteration count and verdict — on
every ready mission and on random ones, and the direct path must never build a cvxpy problem.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest

from companion.mission import load_mission
from companion.mission.model import Cylinder, Link
from companion.plan.planner import build_problem, plan_mission
from companion.scvx import subproblem
from companion.scvx.convex import assembly
from companion.scvx.convex.direct import DirectSubproblem
from companion.scvx.problem import Evaluation, ScvxProblem, SparsityPattern, TrustGroup
from companion.scvx.settings import ScvxSettings
from tests.helpers import MISSION_CONFIGS, mission, vehicle

CONFIGS = sorted(Path(MISSION_CONFIGS).glob("*.yaml"))

_rng = np.random.default_rng(20260610)


def _random_missions() -> dict:
    r = _rng
    single = [
        vehicle(
            f"r{i}",
            r.uniform(-10, 10, 3),
            r.uniform(-10, 10, 3),
            v0=r.uniform(-2, 2, 3),
            vmax=float(r.uniform(3, 8)),
            amax=float(r.uniform(11, 20)),
        )
        for i in range(2)
    ]
    out = {f"random_single_{i}": mission([v], nodes=int(r.integers(20, 41))) for i, v in enumerate(single)}
    out["random_fixed_time"] = mission([single[0]], nodes=30, final_time=float(r.uniform(6, 9)))
    crossing = [
        vehicle("a", (0, 0, -3), (12, 0, -3), vmax=6.0),
        vehicle("b", (6, -6, -3), (6, 6, -3), vmax=6.0),
    ]
    out["random_fixed_time_crossing"] = mission(
        crossing, nodes=25, final_time=float(r.uniform(5, 7)), separation=1.5
    )
    out["random_single_norm2"] = mission([single[1]], nodes=30, scvx=ScvxSettings(trust_region_norm="2"))
    east = float(r.uniform(-0.6, 0.6))
    pair = [vehicle("a", (0, -1, -3), (18, -1 + east, -3)), vehicle("b", (0, 1, -3), (18, 1 + east, -3))]
    out["random_rod_pillar"] = mission(
        pair,
        nodes=30,
        links=[Link(("a", "b"), 2.0, 15.0)],
        obstacles=[Cylinder((9.0, float(r.uniform(-0.4, 0.4))), 1.2, 0.3)],
    )
    return out


RANDOM = _random_missions()
#: A rod pair that also changes height on its way round a pillar: the minimum-time cost does not
#: see how the height goes, and the plan is not determined beyond the solver's arithmetic. The
#: reference against itself, with one Clarabel setting moved by a hair (static regularisation
#: 2e-8 for 1e-8, max_step_fraction 0.98 for 0.99), converges to points 2 mm to 1 cm apart (the
#: direct path: 1.4 mm from it); on a neighbouring mission in 15 to 19 SCvx iterations, as the
#: setting varied. Only T and the verdict are compared.
ILL_DETERMINED = mission(
    [vehicle("a", (0, -1, -3), (18, -1.3, -4)), vehicle("b", (0, 1, -3), (18, 0.7, -4))],
    nodes=30,
    links=[Link(("a", "b"), 2.0, 15.0)],
    obstacles=[Cylinder((9.0, 0.2), 1.2, 0.3)],
)
#: Positions agree within 1e-5 m, unless the reference itself does not pin the plan down that
#: far: some plans have directions the cost does not see (a rigid triangle's attitude on a
#: minimum-time flight; minimum energy, sum |a|, is not strictly convex either), and there any
#: change in the solver's arithmetic moves the converged point. Then the bound is ten times the
#: reference's own spread under a change of Clarabel settings that no one would call a different
#: problem (measured: on triangle_payload the reference moves 1.1 mm with the static
#: regularisation 2e-8 for 1e-8, the direct path is 0.8-1.2 mm from it; on
#: random_fixed_time_crossing 3.1 mm and 0.35 mm).
POSITION_TOL = 1e-5
PERTURBATIONS = ({"static_regularization_constant": 2e-8}, {"max_step_fraction": 0.98})


def _max_position_difference(a, b) -> float:
    return max(
        float(np.abs(a.trajectories[k].position - b.trajectories[k].position).max()) for k in a.trajectories
    )


def _reference_spread(m, monkeypatch) -> float:
    from companion.scvx.convex import reference

    base = _plan(m, "cvxpy")
    spread = 0.0
    for change in PERTURBATIONS:
        monkeypatch.setitem(
            reference.SOLVER_OPTIONS, "CLARABEL", {**reference.SOLVER_OPTIONS["CLARABEL"], **change}
        )
        spread = max(spread, _max_position_difference(base, _plan(m, "cvxpy")))
        monkeypatch.undo()
    return spread


def _plan(m, backend: str):
    with subproblem.use_backend(backend):
        subproblem.clear_cache()
        return plan_mission(m)


@pytest.fixture(scope="module")
def missions():
    return {**{p.stem: load_mission(p) for p in CONFIGS}, **RANDOM}


@pytest.fixture(scope="module")
def plans(missions):
    return {name: (_plan(m, "cvxpy"), _plan(m, "direct")) for name, m in missions.items()}


@pytest.mark.parametrize("name", [p.stem for p in CONFIGS] + list(RANDOM))
def test_both_backends_give_the_same_plan(plans, missions, name, monkeypatch):
    ref, direct = plans[name]
    assert direct.iterations == ref.iterations
    assert (direct.converged, direct.feasible, direct.status) == (ref.converged, ref.feasible, ref.status)
    assert direct.final_time == pytest.approx(ref.final_time, rel=1e-6)
    difference = _max_position_difference(ref, direct)
    if difference > POSITION_TOL:
        spread = _reference_spread(missions[name], monkeypatch)
        assert difference <= 10 * spread, (difference, spread)
    if ref.feasible:  # the direct plan is checked by the same verifier
        assert direct.verification.feasible


def test_an_ill_determined_plan_has_the_same_final_time():
    ref, direct = _plan(ILL_DETERMINED, "cvxpy"), _plan(ILL_DETERMINED, "direct")
    assert ref.feasible and direct.feasible, (ref.reasons, direct.reasons)
    assert direct.final_time == pytest.approx(ref.final_time, rel=1e-6)


def test_the_ready_missions_plan_feasibly_on_the_direct_path(plans):
    for p in CONFIGS:
        assert plans[p.stem][1].feasible, (p.stem, plans[p.stem][1].reasons)


@pytest.fixture
def cvxpy_builds(monkeypatch):
    """Counts cvxpy Problems constructed and canonicalisations (solving chains built)."""
    calls = {"problem": 0, "chain": 0}
    init, chain = cp.Problem.__init__, cp.Problem._construct_chain

    def counting_init(self, *args, **kwargs):
        calls["problem"] += 1
        init(self, *args, **kwargs)

    def counting_chain(self, *args, **kwargs):
        calls["chain"] += 1
        return chain(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "__init__", counting_init)
    monkeypatch.setattr(cp.Problem, "_construct_chain", counting_chain)
    return calls


@pytest.mark.parametrize("name", ["min_time_single", "fixed_time_single", "rod_around_pillar"])
def test_the_direct_path_never_builds_a_cvxpy_problem(cvxpy_builds, name):
    m = load_mission(MISSION_CONFIGS / f"{name}.yaml")
    direct_before, cvxpy_before = subproblem.BUILDS["direct"], subproblem.BUILDS["cvxpy"]
    plan = _plan(m, "direct")
    assert plan.feasible
    assert subproblem.BUILDS["direct"] - direct_before == 1 and subproblem.BUILDS["cvxpy"] == cvxpy_before
    again = plan_mission(m)  # default backend, the cache's subproblem
    assert again.final_time == pytest.approx(plan.final_time, rel=1e-12)
    assert cvxpy_builds == {"problem": 0, "chain": 0}
    assert subproblem.BUILDS["direct"] - direct_before == 1


def test_direct_is_the_default_backend():
    assert subproblem.DEFAULT_BACKEND == "direct" and subproblem.current_backend() == "direct"
    m = load_mission(MISSION_CONFIGS / "min_time_single.yaml")
    sub = subproblem.SubproblemCache().subproblem_for(build_problem(m, m.vehicles))
    assert isinstance(sub, DirectSubproblem)


@pytest.mark.parametrize("norm", ["inf", "1", "2"])
def test_one_subproblem_solve_agrees_with_the_reference(norm):
    """The same conic program: one solve from the same reference point, every trust-region norm,
    with the loop's proximal term (without it the optimum can be a face, and the two paths stop
    at different points of it: 1e-3 apart in a thrust)."""
    m = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    problem = build_problem(m, m.vehicles)
    z = problem.initial_guess()
    ev = (problem.equalities(z), problem.inequalities(z))
    ref = subproblem.ConvexSubproblem(problem, norm=norm)
    direct = DirectSubproblem(problem, norm=norm)
    w = ScvxSettings().proximal_weight
    # a second and third solve: values updated in place, the proximal weight changed too
    for radius, weight, prox in ((1.0, 10.0, w), (0.3, 100.0, w), (0.3, 100.0, 10 * w)):
        a = ref.solve(z, *ev, radius, weight, proximal=prox)
        b = direct.solve(z, *ev, radius, weight, proximal=prox)
        assert a.status == b.status == "optimal"
        assert b.linear_cost == pytest.approx(a.linear_cost, rel=1e-7)
        assert np.abs(b.z - a.z).max() < 1e-5
        assert np.abs(b.nu_eq - a.nu_eq).max() < 1e-6 and np.abs(b.nu_ineq - a.nu_ineq).max() < 1e-6
        assert b.assembly_time_s < b.wall_time_s and b.solver_time_s < b.wall_time_s


@pytest.mark.parametrize("formulation", ["reduced", "compact"])
def test_the_other_formulations_solve_the_same_subproblem(formulation):
    m = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    problem = build_problem(m, m.vehicles)
    z = problem.initial_guess()
    ev = (problem.equalities(z), problem.inequalities(z))
    a = DirectSubproblem(problem).solve(z, *ev, 1.0, 10.0)
    b = DirectSubproblem(problem, formulation=formulation).solve(z, *ev, 1.0, 10.0)
    assert b.status == "optimal" and b.linear_cost == pytest.approx(a.linear_cost, rel=1e-7)


def test_partial_updates_solve_exactly_what_full_updates_solve(monkeypatch):
    """After its first push the direct path hands Clarabel only the entries a solve changes;
    the plans must be those of pushing everything every time, to the bit (rods, keep-outs and
    the dense-refinement round of rod_around_pillar; the separation rows of swap4)."""
    missions = [load_mission(MISSION_CONFIGS / f"{n}.yaml") for n in ("rod_around_pillar", "swap4")]

    def plans():
        subproblem.clear_cache()
        return [plan_mission(m) for m in missions for _ in range(2)]  # a first plan and a re-plan

    partial = plans()
    original = DirectSubproblem._push

    def always_full(self):
        self._full_push = True
        return original(self)

    monkeypatch.setattr(DirectSubproblem, "_push", always_full)
    full = plans()
    for a, b in zip(partial, full):
        assert a.iterations == b.iterations and a.feasible and b.feasible
        for name, tr in a.trajectories.items():
            assert np.array_equal(tr.position, b.trajectories[name].position)
            assert np.array_equal(tr.thrust_accel, b.trajectories[name].thrust_accel)


def test_both_backends_give_clarabel_one_thread():
    """The companion computer's other core belongs to the setpoint stream: faer's supernodal
    factorisation (Clarabel's pick for large fleets) must not take every core."""
    from companion.scvx.convex.direct import SETTINGS
    from companion.scvx.convex.reference import SOLVER_OPTIONS

    assert SETTINGS["max_threads"] == 1 and SOLVER_OPTIONS["CLARABEL"]["max_threads"] == 1


def test_rebinding_changes_every_instance_number_including_matrix_values():
    """A fixed-time problem's dynamics coefficients (dt) are values of A: a cached subproblem
    rebound to another final time and other limits solves that problem, not the first one."""
    base = load_mission(MISSION_CONFIGS / "fixed_time_single.yaml")
    (v,) = base.vehicles
    other = dataclasses.replace(
        base,
        planner=dataclasses.replace(base.planner, final_time=10.0),
        vehicles=(
            dataclasses.replace(
                v,
                limits=dataclasses.replace(v.limits, max_speed=5.0, max_thrust_accel=13.0),
                goal=dataclasses.replace(v.goal, position=(18.0, 6.0, -5.0)),
            ),
        ),
    )
    cache = subproblem.SubproblemCache()
    sub = cache.subproblem_for(build_problem(base, base.vehicles))
    problem = build_problem(other, other.vehicles)
    assert cache.subproblem_for(problem) is sub and cache.builds == 1
    z = problem.initial_guess()
    ev = (problem.equalities(z), problem.inequalities(z))
    # (with the loop's proximal term: the minimum-energy optimum is a face, whose points the
    # two solves could stop at apart)
    w = ScvxSettings().proximal_weight
    rebound = sub.solve(z, *ev, 1e6, 10.0, proximal=w)
    fresh = subproblem.ConvexSubproblem(problem).solve(z, *ev, 1e6, 10.0, proximal=w)
    assert rebound.status == fresh.status == "optimal"
    assert rebound.linear_cost == pytest.approx(fresh.linear_cost, rel=1e-7)
    assert np.abs(rebound.z - fresh.z).max() < 1e-5


@pytest.mark.parametrize("formulation", ["mirror", "compact"])
def test_a_rebind_writes_the_program_a_fresh_write_would(formulation):
    """bind() rewrites only the convex rows' values, their constants and the cost: the result is
    the program write() makes of the other instance, to the bit, and a description of another
    sparsity is refused."""
    base = load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml")
    a, b = base.vehicles
    slower = dataclasses.replace(a.limits, max_speed=a.limits.max_speed - 1.0, max_tilt_deg=30.0)
    other = dataclasses.replace(
        base,
        vehicles=(dataclasses.replace(a, limits=slower), dataclasses.replace(b, limits=slower)),
        obstacles=(dataclasses.replace(base.obstacles[0], radius=base.obstacles[0].radius + 0.3),),
    )
    first, second = build_problem(base, base.vehicles), build_problem(other, other.vehicles)
    assert first.structure_key() == second.structure_key()
    lay = assembly.write(first, first.convex_description(), "inf", formulation)
    fresh = assembly.write(second, second.convex_description(), "inf", formulation)
    vals, b_vec, q = assembly.instance_values(second, second.convex_description(), lay)
    assert not np.array_equal(vals, lay.vals) and not np.array_equal(b_vec, lay.b)  # it changed
    assert np.array_equal(vals, fresh.vals) and np.array_equal(b_vec, fresh.b) and np.array_equal(q, fresh.q)
    d = second.convex_description()
    moved = d.nonneg[0]
    d.nonneg[0] = dataclasses.replace(moved, cols=np.roll(moved.cols, 1))  # an entry elsewhere
    with pytest.raises(ValueError, match="sparsity"):
        assembly.instance_values(second, d, lay)


def test_an_infeasible_convex_part_is_reported_alike():
    too_short = mission([vehicle("a", (0, 0, -2), (20, 8, -6), vmax=8.0)], nodes=20, final_time=1.0)
    ref, direct = _plan(too_short, "cvxpy"), _plan(too_short, "direct")
    assert not ref.converged and not direct.converged
    assert (
        ref.groups[0].reason
        == direct.groups[0].reason
        == "convex subproblem failed at iteration 1: infeasible"
    )


def test_a_numerical_failure_is_a_status_and_the_next_solve_recovers():
    m = load_mission(MISSION_CONFIGS / "min_time_single.yaml")
    problem = build_problem(m, m.vehicles)
    z = problem.initial_guess()
    eq, ineq = problem.equalities(z), problem.inequalities(z)
    sub = DirectSubproblem(problem)
    good = sub.solve(z, eq, ineq, 1.0, 10.0)
    broken = Evaluation(eq.values, np.where(np.arange(eq.jacobian.size) == 5, np.nan, eq.jacobian), eq.shared)
    failed = sub.solve(z, broken, ineq, 1.0, 10.0)
    assert failed.status.startswith("solver_error") and not np.isfinite(failed.z).any()
    again = sub.solve(z, eq, ineq, 1.0, 10.0)
    assert again.status == "optimal" and np.abs(again.z - good.z).max() < 1e-9


@dataclass
class _Circle(ScvxProblem):
    """A problem described in cvxpy only (no convex_description)."""

    def __post_init__(self):
        self.n = 2
        self.equality_pattern = SparsityPattern(np.zeros(2, int), np.arange(2), 1)

    def cost_expression(self, z):
        return z[0]

    def cost(self, z):
        return float(z[0])

    def convex_constraints(self, z, data):
        return [z >= -3, z <= 3]

    def equalities(self, z):
        return Evaluation(np.array([z @ z - 1.0]), 2 * z)

    def trust_groups(self):
        return [TrustGroup("x", np.array([[0, 1]]))]

    def initial_guess(self):
        return np.array([2.0, 2.0])


def test_a_problem_without_a_description_is_solved_through_cvxpy():
    assert isinstance(subproblem.build(_Circle(), backend="direct"), subproblem.ConvexSubproblem)
    with pytest.raises(ValueError):
        DirectSubproblem(_Circle())


def test_caches_belong_to_their_callers_and_threads():
    m = load_mission(MISSION_CONFIGS / "min_time_single.yaml")
    problem = build_problem(m, m.vehicles)
    one, two = subproblem.SubproblemCache(), subproblem.SubproblemCache()
    a = one.subproblem_for(problem)
    assert one.subproblem_for(problem) is a and two.subproblem_for(problem) is not a
    assert one.subproblem_for(problem, backend="cvxpy") is not a  # the backend is part of the key
    subproblem.clear_cache()
    mine = subproblem.subproblem_for(problem)
    theirs = []
    worker = threading.Thread(target=lambda: theirs.append(subproblem.subproblem_for(problem)))
    worker.start()
    worker.join()
    assert theirs[0] is not mine  # each thread plans on its own subproblem
    assert subproblem.subproblem_for(problem) is mine
    subproblem.clear_cache()  # every thread's default cache
    assert subproblem.subproblem_for(problem) is not mine
    with pytest.raises(ValueError):
        with subproblem.use_backend("osqp"):
            pass
