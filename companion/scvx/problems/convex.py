"""The convex part of a trajectory problem, imposed exactly in every subproblem: boundary
conditions, speed, thrust and tilt bounds, the rods' slope bound, the time step's lower bound and,
with a fixed final time, the (then linear) dynamics.

Written twice, one for one, so that every solver path solves the same conic program: as cvxpy
constraints on the instance's data Parameters (:func:`constraints`, the reference backend) and
as sparse affine rows and cones (:func:`description`, the direct backend). Both take every
number of the instance from :func:`data`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cvxpy as cp
import numpy as np

from companion.scvx.problem import AffineRows, ConvexDescription, NormRows
from companion.scvx.problems import dynamics

if TYPE_CHECKING:
    from companion.scvx.problems.trajectory import TrajectoryProblem

of = AffineRows.of


def data(pr: TrajectoryProblem) -> dict[str, np.ndarray]:
    """Every number of this instance that the convex constraints use (scaled units)."""
    vs = pr.spec.vehicles
    d = {
        "start_p": np.array([(v.start_position - pr.centre) / pr.L for v in vs]),
        "start_v": np.array([v.start_velocity / pr.Vs for v in vs]),
        "goal_p": np.array([(v.goal_position - pr.centre) / pr.L for v in vs]),
        "goal_v": np.array([v.goal_velocity / pr.Vs for v in vs]),
        "max_speed": np.repeat([v.max_speed / pr.Vs for v in vs], pr.N),
        "max_thrust": np.repeat([v.max_thrust_accel / pr.As for v in vs], pr.N),
    }
    if pr.layout.free_time:
        d["min_dt"] = np.array(pr.T_min / pr.T_ref)  # dt^ = T / T_ref
    tilted = [v.max_tilt for v in vs if v.max_tilt is not None]
    if tilted:
        d["tan_tilt"] = np.repeat([math.tan(t) for t in tilted], pr.N)
    slopes = [r.max_height_difference / pr.L for r in pr.spec.rods if r.max_height_difference is not None]
    if slopes:
        d["max_height_difference"] = np.array(slopes)
    if not pr.layout.free_time:  # exact fixed-dt dynamics, rows scaled as the defects
        d.update(dynamics.fixed_time_data(pr, pr.tau))
    return d


# --- cvxpy -----------------------------------------------------------------------------------------
def _mat(pr: TrajectoryProblem, z: cp.Variable, k: int, what: str) -> cp.Expression:
    return cp.reshape(z[pr.layout.block(k, what).ravel()], (pr.N, 3), order="C")


def _rows3(pr: TrajectoryProblem, z: cp.Variable, vehicles: list[int], what: str) -> cp.Expression:
    """The vehicles' ``what`` at every node, one (len(vehicles) * N, 3) expression."""
    index = np.concatenate([pr.layout.block(k, what) for k in vehicles]).ravel()
    return cp.reshape(z[index], (len(vehicles) * pr.N, 3), order="C")


def constraints(pr: TrajectoryProblem, z: cp.Variable, data: dict) -> list[cp.Constraint]:
    """The convex constraints as cvxpy expressions of z and the data Parameters."""
    cons: list[cp.Constraint] = []
    for k in range(pr.K):
        P, V, A = _mat(pr, z, k, "p"), _mat(pr, z, k, "v"), _mat(pr, z, k, "a")
        cons += [
            P[0] == data["start_p"][k],
            V[0] == data["start_v"][k],
            P[pr.N - 1] == data["goal_p"][k],
            V[pr.N - 1] == data["goal_v"][k],
            A[0] == A[1],
        ]
        if not pr.layout.free_time:  # the exact dynamics (dt fixed: linear)
            blocks = {"p": P, "v": V, "a": A}
            cons += dynamics.fixed_time_constraints(blocks.__getitem__, pr.N, data)
    # One cone constraint per kind for the whole fleet: cvxpy's conic formatting costs
    # time per constraint object proportional to (#variables x #parameters).
    everyone = list(range(pr.K))
    cons += [
        cp.norm(_rows3(pr, z, everyone, "v"), 2, axis=1) <= data["max_speed"],
        cp.norm(_rows3(pr, z, everyone, "a"), 2, axis=1) <= data["max_thrust"],
    ]
    tilted = [k for k, v in enumerate(pr.spec.vehicles) if v.max_tilt is not None]
    if tilted:  # thrust inside the tilt cone (convex: exact in every subproblem)
        A_tilt = _rows3(pr, z, tilted, "a")
        cons.append(cp.norm(A_tilt[:, :2], 2, axis=1) <= cp.multiply(data["tan_tilt"], -A_tilt[:, 2]))
    sloped = [r for r in pr.spec.rods if r.max_height_difference is not None]
    for n, rod in enumerate(sloped):  # the seed's convex slope bound, interior nodes
        zi = _mat(pr, z, rod.i, "p")[1 : pr.N - 1, 2]
        zj = _mat(pr, z, rod.j, "p")[1 : pr.N - 1, 2]
        cons += [zi - zj <= data["max_height_difference"][n], zj - zi <= data["max_height_difference"][n]]
    if pr.layout.free_time:
        cons.append(z[pr.layout.dt_index] >= data["min_dt"])
    return cons


def cost_expression(pr: TrajectoryProblem, z: cp.Variable) -> cp.Expression:
    """T / T_ref with a free final time; else the seed's minimum energy, mean |a^|."""
    if pr.layout.free_time:
        return z[pr.layout.dt_index]  # = T / T_ref
    terms = [
        cp.sum(
            cp.norm(cp.reshape(z[pr.layout.block(k, "a")[1:].ravel()], (pr.N - 1, 3), order="C"), 2, axis=1)
        )
        for k in range(pr.K)
    ]
    return cp.sum(cp.hstack(terms)) / (pr.N - 1)


# --- sparse rows (the direct path) ----------------------------------------------------------------
def description(pr: TrajectoryProblem) -> ConvexDescription:
    """cost_expression and constraints once more as sparse rows (the same constraints, one for
    one, so that every solver path solves the same conic program)."""
    d, lay, N = data(pr), pr.layout, pr.N
    zero: list[AffineRows] = []
    for k in range(pr.K):
        P, V, A = lay.block(k, "p"), lay.block(k, "v"), lay.block(k, "a")
        zero += [
            of(P[0], 1.0, -d["start_p"][k]),
            of(V[0], 1.0, -d["start_v"][k]),
            of(P[N - 1], 1.0, -d["goal_p"][k]),
            of(V[N - 1], 1.0, -d["goal_v"][k]),
            of(A[0]) - of(A[1]),
        ]
        if not lay.free_time:  # the exact fixed-dt dynamics
            zero += dynamics.fixed_time_rows(lay, k, d)
    bounds = _norm_bounds(pr, d)
    nonneg: list[AffineRows] = []
    sloped = [r for r in pr.spec.rods if r.max_height_difference is not None]
    for n, rod in enumerate(sloped):
        zi = lay.block(rod.i, "p")[1 : N - 1, 2]
        zj = lay.block(rod.j, "p")[1 : N - 1, 2]
        h = d["max_height_difference"][n]
        nonneg += [of(zj, 1.0, h) - of(zi), of(zi, 1.0, h) - of(zj)]
    if lay.free_time:
        nonneg.append(of([lay.dt_index], 1.0, -float(d["min_dt"])))
        return ConvexDescription(of([lay.dt_index]), zero, nonneg, bounds)
    a_cost = np.concatenate([lay.block(k, "a")[1:] for k in range(pr.K)])
    return ConvexDescription(
        AffineRows.constant([0.0]),
        zero,
        nonneg,
        bounds,
        cost_norms=[(NormRows(of(a_cost), 3), 1.0 / (N - 1))],
    )


def _norm_bounds(pr: TrajectoryProblem, d: dict) -> list[tuple]:
    """Speed and thrust bounds for the whole fleet, and the tilt cones."""
    lay = pr.layout
    v_all = np.concatenate([lay.block(k, "v") for k in range(pr.K)])
    a_all = np.concatenate([lay.block(k, "a") for k in range(pr.K)])
    bounds = [
        (NormRows(of(v_all), 3), AffineRows.constant(d["max_speed"])),
        (NormRows(of(a_all), 3), AffineRows.constant(d["max_thrust"])),
    ]
    tilted = [k for k, v in enumerate(pr.spec.vehicles) if v.max_tilt is not None]
    if tilted:
        a_tilt = np.concatenate([lay.block(k, "a") for k in tilted])
        bounds.append((NormRows(of(a_tilt[:, :2]), 2), of(a_tilt[:, 2], -d["tan_tilt"])))
    return bounds
