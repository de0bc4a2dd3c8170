#!/usr/bin/env python3
"""Planner benchmark: plan wall time (median of repeats), SCvx iterations, and where the time
goes per iteration (solver vs. the rest: cvxpy parameter mapping, linearisation, merit).

    python tools/bench.py              # all figures
    python tools/bench.py --repeats 9

"cold" is the first plan of its shape in the process (it includes cvxpy's one-off
canonicalisation of the subproblem); "warm" is a re-plan of a mission of the same shape, which
reuses the canonicalised subproblem from the cache (companion.scvx.subproblem.subproblem_for).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.mission import load_mission  # noqa: E402
from companion.plan.planner import plan_mission  # noqa: E402
from companion.scvx import subproblem  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    print(f"# companion planner benchmark — {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, python {platform.python_version()}, median of {args.repeats}")
    print()
    print("| case | N | iterations | T [s] | plan, cold [ms] | plan, warm [ms] | solver/iter [ms] | wall/iter [ms] |")
    print("|---|---|---|---|---|---|---|---|")
    single = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    cases = []
    for n in (20, 40, 80):
        cases.append(("free final time, 1 vehicle", n,
                      dataclasses.replace(single, planner=dataclasses.replace(single.planner, nodes=n))))
    for name in ("rod_around_pillar", "swap4", "triangle_payload"):
        m = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
        cases.append((name, m.planner.nodes, m))
    plan_mission(cases[0][2])  # import / first-call warm-up, not counted
    for label, n, m in cases:
        r = bench(m, args.repeats)
        flag = "" if r["feasible"] else " (infeasible!)"
        print(f"| {label}{flag} | {n} | {r['iterations']} | {r['final_time']:.3f} | {1e3 * r['cold_s']:.0f} | "
              f"{1e3 * r['median_s']:.0f} | {r['solver_per_iter_ms']:.1f} | {r['wall_per_iter_ms']:.1f} |")
    print()
    print("cold = the first plan of its shape in the process (includes cvxpy's canonicalisation);")
    print("warm = a re-plan of the same shape (the subproblem cache skips canonicalisation);")
    print("solver/iter = Clarabel's own time per subproblem;")
    print("wall/iter = one later iteration end to end (parameter update, cvxpy data mapping, solve, merit).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
