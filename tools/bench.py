#!/usr/bin/env python3
"""Planner benchmark: plan wall time (median of repeats), SCvx iterations, and where the time
goes per iteration (solver vs. the rest: cvxpy parameter mapping, linearisation, merit); then
the iteration count as a measured quantity: a sweep of seeded random missions of each kind.

    python tools/bench.py                          # all figures
    python tools/bench.py --repeats 9
    python tools/bench.py --sweep-only --sweep-count 20 --sweep-seed 3
    python tools/bench.py --sweep-count 0          # the timing table only

"cold" is the first plan of its shape in the process (it includes cvxpy's one-off
canonicalisation of the subproblem); "warm" is a re-plan of a mission of the same shape, which
reuses the canonicalised subproblem from the cache (companion.scvx.subproblem.subproblem_for).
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
        "wall_per_iter_ms": 1e3 * sum(r["wall_time_s"] for r in later) / max(len(later), 1),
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
    args = parser.parse_args()
    print(
        f"# companion planner benchmark — {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, python {platform.python_version()}, median of {args.repeats}"
    )
    print()
    if not args.sweep_only:
        timing_table(args.repeats)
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
            f"{1e3 * r['median_s']:.0f} | {r['solver_per_iter_ms']:.1f} | {r['wall_per_iter_ms']:.1f} |"
        )
    print()
    print("cold = the first plan of its shape in the process (includes cvxpy's canonicalisation);")
    print("warm = a re-plan of the same shape (the subproblem cache skips canonicalisation);")
    print("solver/iter = Clarabel's own time per subproblem;")
    print("wall/iter = one later iteration end to end (parameter update, cvxpy data mapping, solve, merit).")


if __name__ == "__main__":
    sys.exit(main())
