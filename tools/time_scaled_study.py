#!/usr/bin/env python3
"""A study, not the planner: what the free-final-time problem looks like in time-scaled
variables, measured against companion's planner on the same missions.

companion's free-time subproblem keeps (p, v, a, dt) and linearises the dynamics, which are
bilinear in dt and a (``v[i] = v[i-1] + (a[i] + g) dt``). In the variables

    w = v dt,   u = (a + g) dt^2,   sigma = dt^2

the zero-order-hold dynamics are linear, ``p[i] = p[i-1] + w[i-1] + u[i]/2`` and
``w[i] = w[i-1] + u[i]``, and so are the limits' cones:

    |a| <= amax      <=>  |u - g sigma| <= amax sigma           (a second-order cone)
    tilt <= theta    <=>  |u_xy| <= tan(theta) (g sigma - u_z)  (a second-order cone)
    |v| <= vmax      <=>  |w|^2 <= vmax^2 sigma                 (a rotated cone)

and minimising T = (N-1) sqrt(sigma) is minimising sigma. A rest-to-rest flight without
keep-outs, rods or separation is then ONE second-order cone program, exactly; with nonzero
boundary velocities ``w[0] = v0 sqrt(sigma)`` is the only non-linearity. Rods, keep-outs and
separation stay what they are (functions of p alone).

Two measurements (convex solves through cvxpy + Clarabel, as the reference backend does):

1. one vehicle, rest to rest, N = 20/40/80: the exact SOCP's T and solve count against the
   planner's (3 SCvx solves: a step, the bilinear linearisation error it leaves, a confirmation);
2. 4-8 vehicle separated swaps (tools/robustness.py's generator, the bench sweep's seed):
   a plain SCvx in these variables (halfspace separation with an exact-penalty slack, an
   infinity-norm trust region on positions, rho from the true violation), node constraints
   only, against the solves of the planner's first SCvx run (before any dense-refinement round).
   It prints the iterations and the smallest rho seen: with linear dynamics and halfspaces that
   are inner approximations of the separation, no step can be worse than its model predicts.
   Two stops: the absolute tolerance alone, and companion's relative test as well.

Measured (2026-12-13, 10 swaps): one vehicle, the planner's T to 1e-6 s in one solve instead
of three; swaps, rho = 1.000 on every step, iterations (median / p90 / max) 5 / 14 / 20 with the
absolute stop, 3.5 / 5 / 6 with the relative stop but T up to 2.5 % longer, against the
planner's first run at 6 / 11 / 12 with T within 0.7 % of the absolute stop's. The swaps'
crawl is the halfspace linearisation of the separation turning a little per step, whatever
the dynamics' form; the time-scaled form removes the rejected steps and, for obstacle-free
rest-to-rest flights, the iterations altogether. (The planner now starts a lone rest-to-rest
vehicle at that exact optimum: companion/plan/exact.py; the single-vehicle rows below are
measured against its SCvx from the straight-line guess.)

    python tools/time_scaled_study.py [--swaps 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

import cvxpy as cp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import robustness  # noqa: E402  (the mission generator)

from companion.mission import load_mission  # noqa: E402
from companion.plan import repair  # noqa: E402
from companion.plan.planner import build_problem, coupled_groups, plan_mission  # noqa: E402
from companion.scvx.problems.trajectory import G_NED  # noqa: E402
from companion.scvx.settings import ScvxSettings  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: The exact penalty on separation slack (scaled units) and the iteration cap; the stopping
#: test is companion's (a predicted decrease within tolerance + relative_tolerance x |J|).
PENALTY, MAX_ITERATIONS = 1e3, 50
TOLERANCE, RELATIVE_TOLERANCE = ScvxSettings.tolerance, ScvxSettings.relative_tolerance


def _limit_cones(U, W, s, g, amax, vmax2, tilt):
    """The limits of one vehicle's (N-1) thrusts U and N velocities W, in scaled units."""
    cons = [cp.norm(U[i] - g * s, 2) <= amax * s for i in range(U.shape[0])]
    if tilt is not None:
        cons += [cp.norm(U[i, :2], 2) <= tilt * (g[2] * s - U[i, 2]) for i in range(U.shape[0])]
    cons += [cp.sum_squares(W[i]) <= vmax2 * s for i in range(W.shape[0])]
    return cons


def _scaled(mission, N: int, T0: float):
    """Scales (L, sigma scale S) and the limits in scaled units, from the first vehicle."""
    L = max(1.0, max(float(np.abs(np.array(v.start.position)).max()) for v in mission.vehicles))
    L = max(L, max(float(np.abs(np.array(v.goal.position)).max()) for v in mission.vehicles))
    S = (T0 / (N - 1)) ** 2
    lim = mission.vehicles[0].limits
    tilt = None if lim.max_tilt_deg is None else float(np.tan(np.radians(lim.max_tilt_deg)))
    return L, S, G_NED / L * S, lim.max_thrust_accel / L * S, (lim.max_speed / L) ** 2 * S, tilt


def single_exact(mission) -> tuple[float, float, float]:
    """(T, Clarabel ms of a re-solve, build+first solve ms) of the one-vehicle rest-to-rest
    minimum-time problem as one SOCP."""
    (v,) = mission.vehicles
    if any(np.any(np.array(x) != 0.0) for x in (v.start.velocity, v.goal.velocity)):
        raise ValueError("the single-SOCP form needs rest-to-rest boundary velocities")
    N = mission.planner.nodes
    L, S, g, amax, vmax2, tilt = _scaled(mission, N, 3.0)
    p, w = cp.Variable((N, 3)), cp.Variable((N, 3))
    u, s = cp.Variable((N - 1, 3)), cp.Variable(nonneg=True)
    cons = [p[0] == np.array(v.start.position) / L, p[-1] == np.array(v.goal.position) / L]
    cons += [w[0] == 0, w[-1] == 0, p[1:] == p[:-1] + w[:-1] + u / 2, w[1:] == w[:-1] + u]
    cons += _limit_cones(u, w, s, g, amax, vmax2, tilt)
    problem = cp.Problem(cp.Minimize(s), cons)
    start = time.perf_counter()
    problem.solve(solver="CLARABEL")
    first = time.perf_counter() - start
    again = []
    for _ in range(5):
        problem.solve(solver="CLARABEL")
        again.append(problem.solver_stats.solve_time)
    return (N - 1) * float(np.sqrt(S * s.value)), 1e3 * statistics.median(again), 1e3 * first


@dataclasses.dataclass
class SwapRun:
    iterations: int
    final_time: float
    min_rho: float
    converged: bool


def swap_scvx(mission) -> tuple[SwapRun, SwapRun]:
    """SCvx on a separated swap in time-scaled variables (see the module docstring): stopped
    on the absolute tolerance alone, and with companion's relative test too."""
    vehicles = coupled_groups(mission)[0]
    problem0 = build_problem(mission, vehicles)
    guess = problem0.unpack(problem0.initial_guess())  # the planner's own first reference
    K, N = len(vehicles), mission.planner.nodes
    L, S, g, amax, vmax2, tilt = _scaled(mission, N, float(guess["dt"]) * (N - 1))
    d = float(mission.separation) / L
    pairs = [(i, j) for i in range(K) for j in range(i + 1, K)]
    p, w = cp.Variable((K * N, 3)), cp.Variable((K * N, 3))
    u, s = cp.Variable((K * (N - 1), 3)), cp.Variable(nonneg=True)
    slack = cp.Variable(len(pairs) * N, nonneg=True)
    normal, reference = cp.Parameter((len(pairs) * N, 3)), cp.Parameter((K * N, 3))
    radius = cp.Parameter(nonneg=True)
    cons = []
    for k, v in enumerate(vehicles):
        P, W, U = p[k * N : (k + 1) * N], w[k * N : (k + 1) * N], u[k * (N - 1) : (k + 1) * (N - 1)]
        cons += [P[0] == np.array(v.start.position) / L, P[-1] == np.array(v.goal.position) / L]
        cons += [W[0] == 0, W[-1] == 0, P[1:] == P[:-1] + W[:-1] + U / 2, W[1:] == W[:-1] + U]
        cons += _limit_cones(U, W, s, g, amax, vmax2, tilt)
    for q, (i, j) in enumerate(pairs):
        rel = p[i * N : (i + 1) * N] - p[j * N : (j + 1) * N]
        rows = slice(q * N, (q + 1) * N)
        cons.append(cp.sum(cp.multiply(normal[rows], rel), axis=1) >= d - slack[rows])
    cons.append(cp.abs(p - reference) <= radius)
    subproblem = cp.Problem(cp.Minimize(s + PENALTY * cp.sum(slack)), cons)

    def relative(x: np.ndarray) -> np.ndarray:
        return np.stack([x[i * N : (i + 1) * N] - x[j * N : (j + 1) * N] for i, j in pairs])

    def violation(x: np.ndarray) -> float:
        return float(np.maximum(d - np.linalg.norm(relative(x), axis=2), 0.0).sum())

    def normals(x: np.ndarray) -> np.ndarray:
        r = relative(x)
        return (r / np.maximum(np.linalg.norm(r, axis=2, keepdims=True), 1e-12)).reshape(-1, 3)

    def run(relative_tolerance: float) -> SwapRun:
        zr = guess["p"].reshape(K * N, 3) / L
        sr, jr, r, min_rho = 1.0, math.inf, 1.0, math.inf
        for it in range(1, MAX_ITERATIONS + 1):
            normal.value, reference.value, radius.value = normals(zr), zr, r
            subproblem.solve(solver="CLARABEL")
            if subproblem.status not in ("optimal", "optimal_inaccurate"):
                r /= 2
                continue
            zn, sn = p.value, float(s.value)
            j_new = sn + PENALTY * violation(zn)
            if it == 1:  # the guess need not meet the convex constraints: take the first point
                zr, sr, jr = zn, sn, j_new
                continue
            predicted = jr - (sn + PENALTY * float(slack.value.sum()))
            rho = (jr - j_new) / predicted if predicted > 0 else 1.0
            min_rho = min(min_rho, rho)
            if rho >= 0:
                zr, sr, jr = zn, sn, j_new
            else:
                r /= 2
            # companion's stopping test: a predicted decrease within tolerance (+ relative part)
            if predicted <= TOLERANCE + relative_tolerance * abs(jr) and violation(zr) * L <= 1e-6 * len(
                pairs
            ):
                return SwapRun(it, (N - 1) * math.sqrt(S * sr), min_rho, True)
        return SwapRun(MAX_ITERATIONS, (N - 1) * math.sqrt(S * sr), min_rho, False)

    return run(0.0), run(RELATIVE_TOLERANCE)


def first_run_solves(mission) -> tuple[int, float, int, float]:
    """(solves of the planner's first SCvx run, its T, all solves, the plan's T)."""
    runs = []
    original = repair.scvx.solve

    def counting(problem, *args, **kwargs):
        result = original(problem, *args, **kwargs)
        runs.append((len(result.history), float(problem.unpack(result.z)["dt"]) * (problem.N - 1)))
        return result

    repair.scvx.solve = counting
    try:
        plan = plan_mission(mission)
    finally:
        repair.scvx.solve = original
    return runs[0][0], runs[0][1], plan.iterations, plan.final_time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--swaps", type=int, default=10, help="random swaps (the bench sweep's seed 0)")
    args = ap.parse_args()
    print("## One vehicle, rest to rest: one SOCP in time-scaled variables")
    print()
    print("| N | SOCP T [s] | planner T [s] | SOCP solves | planner solves | SOCP Clarabel re-solve [ms] |")
    print("|---|---|---|---|---|---|")
    single = load_mission(ROOT / "mission_configs" / "min_time_single.yaml")
    for n in (20, 40, 80):
        m = dataclasses.replace(single, planner=dataclasses.replace(single.planner, nodes=n))
        T, solve_ms, _ = single_exact(m)
        # SCvx from its own straight-line guess (plan_mission alone starts it at this optimum)
        plan = plan_mission(m, initial_guess=lambda problem, vehicles: problem.initial_guess())
        print(f"| {n} | {T:.6f} | {plan.final_time:.6f} | 1 | {plan.iterations} | {solve_ms:.1f} |")
    print()
    print(f"## Separated swaps, node constraints only ({args.swaps} missions, seed 0)")
    print()
    print(
        "| mission | vehicles | time-scaled, absolute stop: iterations | T [s] | time-scaled, relative "
        "stop: iterations | T [s] | min rho | planner, first run: solves | T [s] | planner, all solves |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    counts: dict[str, list[int]] = {"absolute": [], "relative": [], "planner": []}
    for draft in robustness.generate(args.swaps, 0, kinds=("swap",)):
        strict, loose = swap_scvx(draft.mission)
        first, first_T, total, _ = first_run_solves(draft.mission)
        counts["absolute"].append(strict.iterations)
        counts["relative"].append(loose.iterations)
        counts["planner"].append(first)
        cap = {True: "", False: " (cap)"}
        print(
            f"| {draft.name} | {len(draft.mission.vehicles)} | {strict.iterations}{cap[strict.converged]} "
            f"| {strict.final_time:.4f} | {loose.iterations}{cap[loose.converged]} | {loose.final_time:.4f} "
            f"| {min(strict.min_rho, loose.min_rho):.3f} | {first} | {first_T:.4f} | {total} |",
            flush=True,
        )
    print()
    for label, values in counts.items():
        print(
            f"{label}: median {statistics.median(values):g}, p90 {np.percentile(values, 90):.0f}, "
            f"max {max(values)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
