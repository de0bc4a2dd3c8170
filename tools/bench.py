#!/usr/bin/env python3
"""Planner benchmark: plan wall time (median of repeats), SCvx iterations, and where the time
goes per iteration (solver vs. the rest: cvxpy parameter mapping, linearisation, merit); then
the iteration count as a measured quantity: a sweep of seeded random missions of each kind.

    python tools/bench.py                          # all figures
    python tools/bench.py --repeats 9
    python tools/bench.py --sweep-only --sweep-count 20 --sweep-seed 3
    python tools/bench.py --sweep-count 0          # the timing table, replan and scaling only
    python tools/bench.py --skip-scaling           # without the scaling sweeps and their plots

"cold" is the first plan of its shape in the process (it includes the one-off build of the
subproblem: the direct path's Clarabel data, or cvxpy's canonicalisation on the reference
path); "warm" is a re-plan of a mission of the same shape, which reuses the built subproblem
from the cache (companion.scvx.subproblem.subproblem_for).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.mission import load_mission  # noqa: E402
from companion.plan.planner import plan_mission  # noqa: E402
from companion.scvx import subproblem  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import robustness  # noqa: E402  (tools/robustness.py: the mission generator and the re-check)
from bench_solver import swap_mission  # noqa: E402  (k vehicles across a circle, separation)

from companion.plan.warm import MeasuredState, mission_from_states, replan  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: The sweep's kinds (tools/robustness.py generators) and their labels.
SWEEP_KINDS = (
    ("single", "single vehicle"),
    ("rod", "rod pair around one pillar"),
    ("swap", "4-8 vehicle swap, separation"),
)


def bench(mission, repeats: int) -> dict:
    cold = []
    for _ in range(repeats):
        subproblem.clear_cache()
        start = time.perf_counter()
        plan_mission(mission)
        cold.append(time.perf_counter() - start)
    walls, plans = [], []
    for _ in range(repeats):  # the cache now holds this shape's subproblem
        start = time.perf_counter()
        plan = plan_mission(mission)
        walls.append(time.perf_counter() - start)
        plans.append(plan)
    plan = plans[-1]
    rows = [row for g in plan.groups for row in g.history]
    solver = sum(r["solver_time_s"] or 0.0 for r in rows)
    wall_it = sum(r["wall_time_s"] or 0.0 for r in rows)
    first = rows[0]["wall_time_s"] if rows else 0.0
    later = rows[1:]
    return {
        "median_s": statistics.median(walls),
        "cold_s": statistics.median(cold),
        "min_s": min(walls),
        "iterations": plan.iterations,
        "final_time": plan.final_time,
        "feasible": plan.feasible,
        "solver_per_iter_ms": 1e3 * solver / max(len(rows), 1),
        # (none after the first: a lone rest-to-rest vehicle, confirmed in one solve)
        "wall_per_iter_ms": 1e3 * sum(r["wall_time_s"] for r in later) / len(later) if later else math.nan,
        "first_solve_ms": 1e3 * first,
        "subproblem_share": solver / wall_it if wall_it else 0.0,
    }


def _pct(values, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan


def sweep(count: int, seed: int, out=sys.stdout) -> dict:
    """``count`` seeded random missions of each SWEEP_KINDS kind (robustness.generate, the same
    seed for each kind), each planned once and judged by robustness.run_one (feasible means the
    planner says so and the independent re-check agrees). Prints one table row per kind and
    returns {kind: [Outcome, ...]}."""
    print(
        "| kind | n | iterations median | p90 | max | converged | feasible | plan s median | max |", file=out
    )
    print("|---|---|---|---|---|---|---|---|---|", file=out)
    outcomes = {}
    for kind, label in SWEEP_KINDS:
        rows = [robustness.run_one(d) for d in robustness.generate(count, seed, kinds=(kind,))]
        outcomes[kind] = rows
        its = [o.iterations for o in rows]
        secs = [o.seconds for o in rows]
        converged = sum(o.result in ("feasible", "infeasible", "SILENT") for o in rows)
        feasible = sum(o.result == "feasible" for o in rows)
        print(
            f"| {label} | {len(rows)} | {_pct(its, 50):.0f} | {_pct(its, 90):.0f} | {max(its)} | "
            f"{100.0 * converged / len(rows):.0f} % | {100.0 * feasible / len(rows):.0f} % | "
            f"{_pct(secs, 50):.2f} | {max(secs):.2f} |",
            file=out,
            flush=True,
        )
    worst = sorted((o for rows in outcomes.values() for o in rows), key=lambda o: -o.iterations)[:5]
    print(file=out)
    print(
        "slowest to converge: " + ", ".join(f"{o.name} ({o.iterations} it, {o.result})" for o in worst),
        file=out,
    )
    bad = [o for rows in outcomes.values() for o in rows if o.result != "feasible"]
    for o in bad:
        print(f"  {o.name}: {o.result}: {'; '.join(o.detail)[:200]}", file=out)
    return outcomes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--sweep-count", type=int, default=50, help="random missions per kind (0: no sweep)")
    parser.add_argument("--sweep-seed", type=int, default=0)
    parser.add_argument("--sweep-only", action="store_true", help="skip the timing table")
    parser.add_argument("--skip-scaling", action="store_true", help="skip the scaling sweeps")
    parser.add_argument(
        "--plots", type=Path, default=ROOT / "docs" / "figures", help="where the scaling plots go"
    )
    args = parser.parse_args()
    print(
        f"# companion planner benchmark — {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, python {platform.python_version()}, median of {args.repeats}"
    )
    print()
    if not args.sweep_only:
        timing_table(args.repeats)
        print()
        replan_table(args.repeats)
        if not args.skip_scaling:
            print()
            scaling(max(3, args.repeats // 2), args.plots)
    if args.sweep_count > 0:
        print()
        print(
            f"## SCvx iterations over {args.sweep_count} seeded random missions per kind (seed {args.sweep_seed})"
        )
        print()
        start = time.perf_counter()
        sweep(args.sweep_count, args.sweep_seed)
        print(f"(sweep: {time.perf_counter() - start:.0f} s wall)")
    return 0


def timing_table(repeats: int) -> None:
    print(
        "| case | N | iterations | T [s] | plan, cold [ms] | plan, warm [ms] | solver/iter [ms] | wall/iter [ms] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    single = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    cases = []
    for n in (20, 40, 80):
        cases.append(
            (
                "free final time, 1 vehicle",
                n,
                dataclasses.replace(single, planner=dataclasses.replace(single.planner, nodes=n)),
            )
        )
    for name in ("rod_around_pillar", "swap4", "triangle_payload"):
        m = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
        cases.append((name, m.planner.nodes, m))
    plan_mission(cases[0][2])  # import / first-call warm-up, not counted
    for label, n, m in cases:
        r = bench(m, repeats)
        flag = "" if r["feasible"] else " (infeasible!)"
        print(
            f"| {label}{flag} | {n} | {r['iterations']} | {r['final_time']:.3f} | {1e3 * r['cold_s']:.0f} | "
            f"{1e3 * r['median_s']:.0f} | {r['solver_per_iter_ms']:.1f} | "
            + (f"{r['wall_per_iter_ms']:.1f} |" if math.isfinite(r["wall_per_iter_ms"]) else "– |")
        )
    print()
    bisection_line(cases[1][2], repeats)
    print()
    print("cold = the first plan of its shape in the process (includes building the subproblem);")
    print("warm = a re-plan of the same shape (the subproblem cache skips the build);")
    print("solver/iter = Clarabel's own time per subproblem (SCvx's; a lone rest-to-rest vehicle's")
    print("  exact start, one more convex solve before them, is in the plan times only);")
    print("wall/iter = one later iteration end to end (data update, solve, linearisation, merit).")


#: Bisection on T stops when its bracket is this narrow (relative): SCvx's plan is within 1e-6
#: of the discretised optimum (tests/test_min_time.py), so this is a looser bisection than that.
BISECTION_REL_TOL = 1e-4


def bisect_final_time(mission) -> tuple[float, int]:
    """The free-time mission's discretised minimum time by bisection on a fixed final time: the
    fixed-T problem is convex (one solve, on the cached subproblem of its shape: only values
    change between steps) and feasibility is monotone in T. Returns (T, solves)."""
    from companion.plan.planner import build_problem
    from companion.scvx import solver as scvx

    def feasible(T: float) -> bool:
        fixed = dataclasses.replace(mission, planner=dataclasses.replace(mission.planner, final_time=T))
        problem = build_problem(fixed, fixed.vehicles)
        result = scvx.solve(problem, fixed.planner.scvx, subproblem=subproblem.subproblem_for(problem))
        return result.converged and result.feasible

    solves, lo, hi = 0, 0.0, 1.0
    while not feasible(hi):
        solves += 1
        lo, hi = hi, 2 * hi
    solves += 1
    while hi - lo > BISECTION_REL_TOL * hi:
        mid = 0.5 * (lo + hi)
        solves += 1
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return hi, solves


def bisection_line(mission, repeats: int) -> None:
    """Issue 10's "50x faster than bisection on T", against an efficient bisection (the fixed-T
    subproblem built once, re-solved with new values), both paths warm."""
    bisect_final_time(mission)  # builds and caches the fixed-time subproblem
    walls, found = [], (math.nan, 0)
    for _ in range(max(3, repeats // 2)):
        start = time.perf_counter()
        found = bisect_final_time(mission)
        walls.append(time.perf_counter() - start)
    plans = []
    for _ in range(repeats):
        start = time.perf_counter()
        plan = plan_mission(mission)
        plans.append(time.perf_counter() - start)
    b, w = statistics.median(walls), statistics.median(plans)
    print(
        f"bisection on T (1 vehicle, N={mission.planner.nodes}, to {BISECTION_REL_TOL:g} relative, "
        f"{found[1]} fixed-T solves on a cached subproblem): {1e3 * b:.0f} ms, T = {found[0]:.4f} s; "
        f"the SCvx plan: {1e3 * w:.1f} ms, T = {plan.final_time:.4f} s: {b / w:.1f}x faster"
    )


#: The disturbance the replan benchmark applies: 0.5 m, horizontal, to every vehicle at once.
DISTURBANCE_M = np.array([0.3, 0.4, 0.0])


def replan_table(repeats: int) -> None:
    """A replan in flight: at a third of the plan, every vehicle is DISTURBANCE_M off its plan
    (at its planned velocity); the plan from there to the goals, warm-started from the rest of
    the flown plan and its dense repairs (companion.plan.warm.replan), against the cold plan of
    the mission (first of its shape) and a replan from the planner's own initial guess (same
    cached subproblem)."""
    print("## Replanning after a 0.5 m disturbance (at T/3; warm start from the rest of the plan)")
    print()
    print(
        "| case | cold plan [ms] | replan, warm start [ms] | iterations | replan, no warm start [ms] "
        "| iterations | warm / cold |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in ("min_time_single", "rod_around_pillar", "swap4"):
        mission = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
        colds = []
        for _ in range(repeats):
            subproblem.clear_cache()
            start = time.perf_counter()
            first = plan_mission(mission)
            colds.append(time.perf_counter() - start)
        at = first.final_time / 3
        states = {}
        for vname, tr in first.trajectories.items():
            s = tr.sample([at])
            states[vname] = MeasuredState(tuple(s.position[0] + DISTURBANCE_M), tuple(s.velocity[0]))
        moved = mission_from_states(mission, states)
        warm, scratch = [], []
        for _ in range(repeats):  # interleaved: a shared machine's load falls on both alike
            start = time.perf_counter()
            again = replan(mission, first, at, states)
            warm.append(time.perf_counter() - start)
            start = time.perf_counter()
            fresh = plan_mission(moved)
            scratch.append(time.perf_counter() - start)
        ok = "" if again.feasible else " (infeasible!)"
        cold, w = statistics.median(colds), statistics.median(warm)
        print(
            f"| {name}{ok} | {1e3 * cold:.0f} | {1e3 * w:.0f} | {again.iterations} | "
            f"{1e3 * statistics.median(scratch):.0f} | {fresh.iterations} | {w / cold:.0%} |"
        )


def _timed(mission, repeats: int) -> tuple[float, float, object]:
    """(cold s, warm median s, last plan)."""
    subproblem.clear_cache()
    start = time.perf_counter()
    plan = plan_mission(mission)
    cold = time.perf_counter() - start
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        plan = plan_mission(mission)
        walls.append(time.perf_counter() - start)
    return cold, statistics.median(walls), plan


def scaling(repeats: int, out_dir: Path) -> None:
    """Plan time against nodes (one vehicle, free final time, N = 20..160) and against vehicles
    (an antipodal swap across an 8 m circle with 1.5 m separation, 1..16 vehicles, N = 30: 16
    separated vehicles at N = 30 are 3600 pair-nodes, within the loader's 4000), with plots."""
    single = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    by_nodes = []
    print("## Scaling: plan time against nodes (1 vehicle, free final time)")
    print()
    print("| N | iterations | cold [ms] | warm [ms] |")
    print("|---|---|---|---|")
    for n in (20, 40, 60, 80, 120, 160):
        m = dataclasses.replace(single, planner=dataclasses.replace(single.planner, nodes=n))
        cold, warm, plan = _timed(m, repeats)
        by_nodes.append((n, cold, warm))
        print(f"| {n} | {plan.iterations} | {1e3 * cold:.0f} | {1e3 * warm:.0f} |", flush=True)
    by_vehicles = []
    print()
    print("## Scaling: plan time against vehicles (antipodal swap, separation 1.5 m, N = 30)")
    print()
    print("| vehicles | iterations | feasible | cold [ms] | warm [ms] |")
    print("|---|---|---|---|---|")
    for k in (1, 2, 4, 8, 12, 16):
        cold, warm, plan = _timed(swap_mission(k, 30), max(1, repeats // 2) if k > 8 else repeats)
        by_vehicles.append((k, cold, warm))
        print(
            f"| {k} | {plan.iterations} | {'yes' if plan.feasible else 'NO'} | {1e3 * cold:.0f} | "
            f"{1e3 * warm:.0f} |",
            flush=True,
        )
    _plot(by_nodes, "nodes N", "plan time vs nodes (1 vehicle)", out_dir / "plan_time_vs_nodes.png")
    _plot(
        by_vehicles,
        "vehicles",
        "plan time vs vehicles (swap, separation, N=30)",
        out_dir / "plan_time_vs_vehicles.png",
    )
    print()
    print(f"plots: {out_dir / 'plan_time_vs_nodes.png'}, {out_dir / 'plan_time_vs_vehicles.png'}")


def _plot(rows, xlabel: str, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    x = [r[0] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.plot(x, [1e3 * r[1] for r in rows], "o-", label="cold (first plan of its shape)")
    ax.plot(x, [1e3 * r[2] for r in rows], "s-", label="warm (re-plan, cached subproblem)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("plan time [ms]")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
