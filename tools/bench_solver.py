#!/usr/bin/env python3
"""Convex-solver benchmark: the cvxpy reference against the direct Clarabel path (issue 10).

    python tools/bench_solver.py                    # every case, both backends
    python tools/bench_solver.py --repeats 9 --formulation compact
    python tools/bench_solver.py --skip-swap8       # without the 8-vehicle swap (cvxpy: ~7 s, 2 GB cold)

For each case and backend: the end-to-end plan time (``plan_mission``), cold (first plan of its
shape: the subproblem is built) and warm (a re-plan: the cached subproblem is rebound), and where
a warm plan's time goes, per SCvx iteration:

* assembly: our work before the solver runs (direct: Jacobian scatter, offsets, trust-region
  bounds; cvxpy: parameter values and cvxpy's parameter-to-data mapping, its "compilation");
* Clarabel: the solver's own time (direct: the ``solve()`` call on the persistent solver;
  cvxpy: Clarabel's reported time, which includes the setup of the new solver cvxpy builds for
  every solve: equilibration and KKT symbolic factorisation);
* rest of the solve: the remainder of the subproblem's solve (direct: handing the new values to
  Clarabel, unpacking; cvxpy: building the Clarabel solver objects, unpacking the solution);
* outside: the rest of the plan, per iteration (the SCvx loop's function and Jacobian
  evaluations and merit tests, building the problem, the dense chord check and the final
  verification; for a lone rest-to-rest vehicle also writing its exact start's SOCP and
  handing it to Clarabel).

The exact start's solve (companion.plan.exact) counts as a solve: "solves" includes it, and its
Clarabel time is in the Clarabel column (per solve) and in the share.

"non-solver share" = 1 - Clarabel / plan wall time, for the median warm plan. Warm plans of the
two backends are interleaved, so that the load of a shared machine falls on both alike; the
minimum is printed too. The floor is one re-solve
of an already-built fixed-time SOCP (fixed_time_single, N=40) through cvxpy + Clarabel. Prints
figures; not a test.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.mission import load_mission  # noqa: E402
from companion.mission.model import BoundaryState, Limits, Mission, PlannerSettings, Vehicle  # noqa: E402
from companion.plan.planner import build_problem, plan_mission  # noqa: E402
from companion.scvx import subproblem  # noqa: E402
from companion.scvx.convex import direct  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BACKENDS = ("cvxpy", "direct")

#: The issue's targets (ms): case -> (warm, cold)
TARGETS = {
    "free final time, 1 vehicle": (10.0, 50.0),
    "rod_around_pillar": (60.0, 150.0),
    "8-vehicle swap": (500.0, 2000.0),
}
NON_SOLVER_SHARE = 0.25


def swap_mission(k: int, nodes: int, radius: float = 8.0) -> Mission:
    """k vehicles on a circle, each to the opposite point, separation 1.5 m (swap4's limits).
    Built in code: the mission loader refuses 8 separated vehicles at N=40 (its memory estimate
    is cvxpy's canonicalisation), so N=30."""
    base = load_mission(ROOT / "mission_configs" / "swap4.yaml")
    limits = base.vehicles[0].limits
    vehicles = []
    for i in range(k):
        a = 2 * math.pi * i / k
        p = (radius * math.cos(a), radius * math.sin(a), -4.0)
        vehicles.append(
            Vehicle(
                f"v{i + 1}",
                BoundaryState(p, (0.0, 0.0, 0.0)),
                BoundaryState((-p[0], -p[1], -4.0), (0.0, 0.0, 0.0)),
                Limits(limits.max_speed, limits.max_thrust_accel, limits.max_tilt_deg),
            )
        )
    planner = PlannerSettings(final_time=None, nodes=nodes, time_guess=None, scvx=base.planner.scvx)
    return Mission(f"swap{k}", base.origin, planner, tuple(vehicles), (), (), base.separation)


class Recorder:
    """Wraps every cached subproblem's solve() to keep its SubproblemSolutions, per backend."""

    def __init__(self) -> None:
        self.solutions = {b: [] for b in BACKENDS}

    def attach(self) -> None:
        for sub in list(subproblem.default_cache()._items.values()):
            if not getattr(sub, "_bench_wrapped", False):
                original, kept = sub.solve, self.solutions[sub.name]

                def solve(*args, _original=original, _kept=kept, **kwargs):
                    sol = _original(*args, **kwargs)
                    _kept.append(sol)
                    return sol

                sub.solve = solve
                sub._bench_wrapped = True


def bench(mission: Mission, repeats: int, cold_repeats: dict) -> dict:
    """Both backends on one mission, warm plans interleaved (the machine's load hits both alike)."""
    cold = {b: [] for b in BACKENDS}
    for b in BACKENDS:
        with subproblem.use_backend(b):
            for _ in range(cold_repeats[b]):
                subproblem.clear_cache()
                start = time.perf_counter()
                plan_mission(mission)
                cold[b].append(time.perf_counter() - start)
    subproblem.clear_cache()
    for b in BACKENDS:  # both subproblems in the cache (untimed)
        with subproblem.use_backend(b):
            plan_mission(mission)
    recorder = Recorder()
    recorder.attach()
    runs = {b: [] for b in BACKENDS}
    for _ in range(repeats):
        for b in BACKENDS:
            recorder.solutions[b].clear()
            with subproblem.use_backend(b):
                start = time.perf_counter()
                plan = plan_mission(mission)
                wall = time.perf_counter() - start
            runs[b].append((wall, list(recorder.solutions[b]), plan))
    out = {}
    for b in BACKENDS:
        walls = [w for w, _, _ in runs[b]]
        wall, sols, plan = sorted(runs[b], key=lambda run: run[0])[len(walls) // 2]  # the median plan's split
        n = max(len(sols), 1)
        assembly = sum(s.assembly_time_s for s in sols)
        scvx_solver = sum(s.solver_time_s for s in sols if math.isfinite(s.solver_time_s))
        # the convex solve of a lone rest-to-rest vehicle's exact start (companion.plan.exact)
        # is a solve too: Clarabel's time, its setup outside
        starts = [g.guess_solver_time_s for g in plan.groups if g.guess_solver_time_s > 0]
        solver = scvx_solver + sum(starts)
        solves = len(sols) + len(starts)
        sub_wall = sum(s.wall_time_s for s in sols)
        out[b] = {
            "cold_ms": 1e3 * statistics.median(cold[b]),
            "warm_ms": 1e3 * statistics.median(walls),
            "warm_min_ms": 1e3 * min(walls),
            "iterations": plan.iterations,
            "solves": solves,
            "T": plan.final_time,
            "feasible": plan.feasible,
            "assembly_ms": 1e3 * assembly / n,
            "clarabel_ms": 1e3 * solver / max(solves, 1),
            "rest_ms": 1e3 * (sub_wall - assembly - scvx_solver) / n,
            "outside_ms": 1e3 * (wall - sub_wall - sum(starts)) / n,
            "non_solver_share": 1.0 - solver / wall,
        }
    return out


def floor_ms(backend: str, repeats: int) -> float:
    """One re-solve of an already-built fixed-time SOCP (fixed_time_single, N=40)."""
    m = load_mission(ROOT / "mission_configs" / "fixed_time_single.yaml")
    problem = build_problem(m, m.vehicles)
    sub = subproblem.build(problem, backend=backend)
    z = problem.initial_guess()
    ev = (problem.equalities(z), problem.inequalities(z))
    sub.solve(z, *ev, 1e6, 10.0)
    times = []
    for _ in range(max(repeats, 5) * 3):
        start = time.perf_counter()
        sub.solve(z, *ev, 1e6, 10.0)
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="warm plans per case (median)")
    parser.add_argument("--cold-repeats", type=int, default=3, help="cold plans per case (median)")
    parser.add_argument(
        "--formulation",
        choices=direct.FORMULATIONS,
        default=direct.DEFAULT_FORMULATION,
        help="the direct path's conic formulation",
    )
    parser.add_argument("--skip-swap8", action="store_true", help="leave out the 8-vehicle swap")
    args = parser.parse_args()
    direct.DEFAULT_FORMULATION = args.formulation

    single = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    cases = [("free final time, 1 vehicle", single)]
    for name in ("rod_around_pillar", "swap4"):
        cases.append((name, load_mission(ROOT / "mission_configs" / f"{name}.yaml")))
    if not args.skip_swap8:
        cases.append(("8-vehicle swap", swap_mission(8, 30)))

    print(
        f"# convex-solver benchmark — {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}; warm: median of {args.repeats}, cold: median of "
        f"{args.cold_repeats}; direct formulation: {args.formulation}"
    )
    plan_mission(single)  # import / first-call warm-up, not counted
    floors = {b: floor_ms(b, args.repeats) for b in BACKENDS}
    print(
        f"\nfloor (one re-solve of a built fixed-time SOCP, N=40): cvxpy {floors['cvxpy']:.2f} ms, "
        f"direct {floors['direct']:.2f} ms\n"
    )
    print(
        "| case | N | backend | iterations (solves) | T [s] | cold [ms] | warm [ms] (min) | per solve: assembly | "
        "Clarabel | rest of solve | outside [ms] | non-solver share |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    results = {}
    for label, m in cases:
        cold_repeats = {b: args.cold_repeats for b in BACKENDS}
        if label == "8-vehicle swap":
            cold_repeats["cvxpy"] = 1
        both = bench(m, args.repeats, cold_repeats)
        for backend in BACKENDS:
            r = results[(label, backend)] = both[backend]
            flag = "" if r["feasible"] else " (infeasible!)"
            print(
                f"| {label}{flag} | {m.planner.nodes} | {backend} | {r['iterations']} ({r['solves']}) | {r['T']:.6f} | "
                f"{r['cold_ms']:.1f} | {r['warm_ms']:.1f} ({r['warm_min_ms']:.1f}) | {r['assembly_ms']:.2f} | "
                f"{r['clarabel_ms']:.2f} | {r['rest_ms']:.2f} | {r['outside_ms']:.2f} | "
                f"{100 * r['non_solver_share']:.0f} % |"
            )
    print("\ntargets (issue 10):")
    for label, (warm, cold) in TARGETS.items():
        for backend in BACKENDS:
            r = results.get((label, backend))
            if r is None:
                continue
            checks = [
                f"warm {r['warm_ms']:.1f} <= {warm:.0f} ms: {'ok' if r['warm_ms'] <= warm else 'MISSED'}",
                f"cold {r['cold_ms']:.1f} <= {cold:.0f} ms: {'ok' if r['cold_ms'] <= cold else 'MISSED'}",
            ]
            if label.startswith("free final time"):
                limit = 2 * floors["cvxpy"]
                checks.append(
                    f"warm <= 2 x floor = {limit:.1f} ms: {'ok' if r['warm_ms'] <= limit else 'MISSED'}"
                )
            share = r["non_solver_share"]
            checks.append(
                f"non-solver share {100 * share:.0f} % <= 25 %: {'ok' if share <= NON_SOLVER_SHARE else 'MISSED'}"
            )
            print(f"  {label}, {backend}: " + "; ".join(checks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
