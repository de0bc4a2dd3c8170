"""The exact minimum-time flight of a lone vehicle from rest to rest, as one convex solve: SCvx's
starting point where it exists.

Pure numerics (no I/O). SCvx keeps (p, v, a, dt), in which the free-time dynamics are bilinear
(``v[i] = v[i-1] + (a[i] + g) dt``), so from the straight-line guess it takes three solves: a
step, one to remove what the step's linearisation left, and one to confirm. In time-scaled
variables

    w = v dt,   u = (a + g) dt^2,   sigma = dt^2

the zero-order-hold dynamics are linear, ``p[i] = p[i-1] + w[i-1] + u[i]/2`` and
``w[i] = w[i-1] + u[i]``, and so are the limits' cones, node by node as the planner imposes
them:

    |a| <= amax     <=>  |u - g sigma| <= amax sigma           (a second-order cone)
    tilt <= theta   <=>  |u_xy| <= tan(theta) (g sigma - u_z)  (a second-order cone)
    |v| <= vmax     <=>  |w|^2 <= vmax^2 sigma                 (a rotated cone)

Minimising T = (N-1) sqrt(sigma) is minimising sigma. For one vehicle at rest at both ends
(``w[0] = v0 dt`` is the only non-linearity otherwise) and nothing else to keep (keep-outs,
rods and separation are not convex), this is the planner's problem exactly: its optimum is the
discretised optimum, and SCvx started there (judged from its first step, see ScvxSettings.
initial_guess_feasible) confirms it in one solve, as its model sees nothing left to gain
(tools/time_scaled_study.py measured the form). Everything is in the TrajectoryProblem's
scales, so the numbers are order one: p^ = (p - centre)/L, w^ = w/(Vs tau), u^ = u/(As tau^2),
s = sigma/tau^2.

NED, SI, g = [0, 0, +9.80665]; the paper's a is specific thrust, recovered as u/sigma - g.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

from companion.scvx.convex.direct import SETTINGS as DIRECT_SETTINGS
from companion.scvx.convex.program import Program
from companion.scvx.problems.dynamics import G_NED
from companion.scvx.problems.trajectory import TrajectoryProblem
from companion.scvx.settings import SUBPROBLEM_CACHE_SIZE

#: Clarabel's options here: the direct SCvx path's (one thread; what data updates need, as a
#: solver is built once per shape and updated, :func:`_solver`), but with iterative refinement
#: on: without it this problem's last interior-point steps stall ("InsufficientProgress" at T
#: 1e-7 short); with it, 13 iterations to "Solved".
SETTINGS = {**DIRECT_SETTINGS, "iterative_refinement_enable": True}
#: Clarabel's answers whose point is taken.
SOLVED = ("Solved", "AlmostSolved")


def applies(problem: TrajectoryProblem) -> bool:
    """A free-final-time flight of one vehicle, at rest at its start and goal, with no
    keep-out, rod or separation: the problem the time-scaled form states exactly."""
    spec = problem.spec
    if not spec.free_time or len(spec.vehicles) != 1 or problem.inequality_terms or problem.rod_terms:
        return False
    (vehicle,) = spec.vehicles
    return not np.any(vehicle.start_velocity) and not np.any(vehicle.goal_velocity)


@dataclass(frozen=True)
class ExactStart:
    z: np.ndarray  # the optimum in the problem's scaled variables
    solver_time_s: float  # Clarabel's solve, timed around the call (as the direct backend does)


def rest_to_rest(problem: TrajectoryProblem) -> ExactStart | None:
    """The exact optimum as a point z of ``problem`` (its scaled variables), or None where the
    form does not apply (:func:`applies`) or Clarabel does not solve it."""
    if not applies(problem):
        return None
    program, layout = _program(problem)
    try:
        solver = _solver(problem, program, layout["s"])
        tick = time.perf_counter()
        result = solver.solve()
        solver_time = time.perf_counter() - tick
    except BaseException as exc:  # a Rust panic reaches Python as a BaseException
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        _cache().clear()  # rebuilt from the data next time
        return None
    x = np.asarray(result.x, float)
    if str(result.status) not in SOLVED or not np.all(np.isfinite(x)) or not x[layout["s"]] > 0:
        return None
    return ExactStart(_point(problem, x, layout), solver_time)


_local = threading.local()


def _cache() -> OrderedDict:
    """This thread's built solvers by shape (a solver is state: never shared between threads)."""
    cache = getattr(_local, "solvers", None)
    if cache is None:
        cache = _local.solvers = OrderedDict()
    return cache


def _solver(problem: TrajectoryProblem, program: Program, s: int):
    """The Clarabel solver of this shape (nodes, tilt bound or not) holding this problem's data:
    built once (its equilibration and symbolic factorisation) and then given each mission's
    numbers by an update, as the SCvx subproblems are (companion.scvx.convex.direct). The data
    always arrive through update(), so a mission's plan does not depend on whether its shape was
    built for it (the construction's equilibration rounds differently)."""
    rows, cols, vals, b, cones = program.finish()
    key = (problem.N, problem.spec.vehicles[0].max_tilt is not None)
    cache = _cache()
    built = cache.get(key)
    if built is None:
        A = sp.csc_matrix((-vals, (rows, cols)), shape=(program.m, program.n_x))
        # where each written entry lands in A's data (the shape fixes the pattern; none is written twice)
        order = sp.csc_matrix((np.arange(1, vals.size + 1.0), (rows, cols)), shape=A.shape)
        if order.nnz != vals.size:
            raise AssertionError("the exact start's program writes an entry twice")
        place = np.empty(vals.size, np.int64)
        place[order.data.astype(np.int64) - 1] = np.arange(vals.size)
        settings = clarabel.DefaultSettings()
        for name, value in SETTINGS.items():
            setattr(settings, name, value)
        q = np.zeros(program.n_x)
        q[s] = 1.0
        P = sp.csc_matrix((program.n_x, program.n_x))
        built = cache[key] = (clarabel.DefaultSolver(P, q, A, b, cones, settings), place)
        while len(cache) > SUBPROBLEM_CACHE_SIZE:
            cache.popitem(last=False)
    cache.move_to_end(key)
    solver, place = built
    data = np.empty(vals.size)
    data[place] = -vals
    solver.update(A=data.tolist(), b=b.tolist())
    return solver


def _program(problem: TrajectoryProblem) -> tuple[Program, dict]:
    """The conic program (rows ``M x + c`` in their cones) and where its variables are."""
    (vehicle,) = problem.spec.vehicles
    N, L, Vs, As, tau = problem.N, problem.L, problem.Vs, problem.As, problem.tau
    prog = Program(0)
    P = prog.variables(3 * N) + np.arange(3 * N).reshape(N, 3)
    W = prog.variables(3 * N) + np.arange(3 * N).reshape(N, 3)
    U = prog.variables(3 * (N - 1)) + np.arange(3 * (N - 1)).reshape(N - 1, 3)  # u[i], i = 1..N-1
    s = prog.variables(1)
    # boundary: p^ at both ends, w = 0 at both ends (rest to rest)
    ends = np.concatenate((P[0], P[-1], W[0], W[-1]))
    fixed = np.concatenate(
        (
            (vehicle.start_position - problem.centre) / L,
            (vehicle.goal_position - problem.centre) / L,
            np.zeros(6),
        )
    )
    prog.rows("zero", np.arange(12), ends, 1.0, -fixed)
    # dynamics, per interval and axis: p^[i] - p^[i-1] - (Vs tau / L) w^[i-1] - (As tau^2 / 2L) u^[i]
    # and w^[i] - w^[i-1] - (As tau / Vs) u^[i]
    m = 3 * (N - 1)
    r = np.arange(m)
    pos_cols = np.stack([P[1:].ravel(), P[:-1].ravel(), W[:-1].ravel(), U.ravel()])
    pos_vals = np.array([1.0, -1.0, -Vs * tau / L, -As * tau * tau / (2 * L)])
    prog.rows("zero", np.tile(r, 4), pos_cols.ravel(), np.repeat(pos_vals, m), np.zeros(m))
    vel_cols = np.stack([W[1:].ravel(), W[:-1].ravel(), U.ravel()])
    vel_vals = np.array([1.0, -1.0, -As * tau / Vs])
    prog.rows("zero", np.tile(r, 3), vel_cols.ravel(), np.repeat(vel_vals, m), np.zeros(m))
    g = G_NED / As
    k = N - 1
    heads = 4 * np.arange(k)
    # thrust: (amax/As s, u^ - (g/As) s) in SOC(4), per interval
    body = (heads[:, None] + 1 + np.arange(3)).ravel()
    prog.rows(
        "soc",
        np.concatenate((heads, body, body)),
        np.concatenate((np.full(k, s), U.ravel(), np.full(3 * k, s))),
        np.concatenate((np.full(k, vehicle.max_thrust_accel / As), np.ones(3 * k), np.tile(-g, k))),
        np.zeros(4 * k),
        (4,) * k,
    )
    if vehicle.max_tilt is not None:
        # (tan(theta) ((g_z/As) s - u^_z), u^_x, u^_y) in SOC(3), per interval
        t = math.tan(vehicle.max_tilt)
        heads3 = 3 * np.arange(k)
        body3 = (heads3[:, None] + 1 + np.arange(2)).ravel()
        prog.rows(
            "soc",
            np.concatenate((heads3, heads3, body3)),
            np.concatenate((np.full(k, s), U[:, 2], U[:, :2].ravel())),
            np.concatenate((np.full(k, t * g[2]), np.full(k, -t), np.ones(2 * k))),
            np.zeros(3 * k),
            (3,) * k,
        )
    # speed at every node: |w^ / c|^2 <= s x 1 (c = vmax/Vs) as (s + 1, s - 1, 2 w^ / c) in SOC(5)
    c = vehicle.max_speed / Vs
    heads5 = 5 * np.arange(N)
    body5 = (heads5[:, None] + 2 + np.arange(3)).ravel()
    const = np.zeros(5 * N)
    const[heads5], const[heads5 + 1] = 1.0, -1.0
    prog.rows(
        "soc",
        np.concatenate((heads5, heads5 + 1, body5)),
        np.concatenate((np.full(2 * N, s), W.ravel())),
        np.concatenate((np.ones(2 * N), np.full(3 * N, 2.0 / c))),
        const,
        (5,) * N,
    )
    return prog, {"p": P, "w": W, "u": U, "s": s}


def _point(problem: TrajectoryProblem, x: np.ndarray, layout: dict) -> np.ndarray:
    """The solution in the planner's variables: dt = tau sqrt(s), v = w/dt, a = u/sigma - g
    (a[0] tied to a[1], as the planner ties them)."""
    s = float(x[layout["s"]])
    dt = problem.tau * math.sqrt(s)
    p = problem.centre + problem.L * x[layout["p"]]
    v = problem.Vs * problem.tau * x[layout["w"]] / dt
    a = np.empty((problem.N, 3))
    a[1:] = problem.As * x[layout["u"]] / s - G_NED
    a[0] = a[1]
    return problem.pack(p[None], v[None], a[None], dt)
