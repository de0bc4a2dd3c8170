"""The reference backend: the SCvx subproblem as one DPP cvxpy problem, canonicalised once.

Every number that belongs to an instance rather than to the structure (boundary states, limits,
scales, the linearisation, the reference point, radii, lambda) is a cvxpy Parameter.

At reference point ``zr`` the non-convex functions are replaced by their linearisations::

    h(zr) + Jh (z - zr) = nu_h          (equalities,   nu_h free)
    s(zr) + Js (z - zr) <= nu_s          (inequalities, nu_s >= 0)

with the virtual control ``nu`` penalised by ``lambda * (||nu_h||_1 + sum(nu_s))``. A sparse
Jacobian with a fixed pattern enters as ``S @ (theta * (G @ z))``: ``G`` gathers the z entries of
each non-zero, ``theta`` (a Parameter) holds the Jacobian values and ``S`` sums them per row.
That is parameter-affine times parameter-free, so the problem is DPP: cvxpy canonicalises it
once and each re-solve only maps new parameter values into the solver's data (which, per
iteration, is a large share of the wall time: the direct backend skips it).
"""

from __future__ import annotations

import time
import warnings

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from companion.scvx.convex.base import BUILDS, CLARABEL_OPTIONS, SubproblemSolution, trust_radius
from companion.scvx.problem import Evaluation, ScvxProblem, SparsityPattern

#: Per-solver options. Clarabel: ``accept_unknown`` returns the iterate of an "insufficient
#: progress" end as OPTIMAL_INACCURATE (the SCvx merit test then judges it like any step), and
#: the options both backends give it (CLARABEL_OPTIONS: no iterative refinement, one thread).
SOLVER_OPTIONS = {"CLARABEL": {"accept_unknown": True, **CLARABEL_OPTIONS}}


def _gather_and_sum(pattern: SparsityPattern, n: int) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    nnz = pattern.nnz
    gather = sp.csr_matrix((np.ones(nnz), (np.arange(nnz), pattern.cols)), shape=(nnz, n))
    summ = sp.csr_matrix((np.ones(nnz), (pattern.rows, np.arange(nnz))), shape=(pattern.n_rows, nnz))
    return gather, summ


class ConvexSubproblem:
    """One parameterised convex problem for one ScvxProblem; ``solve`` re-solves it."""

    name = "cvxpy"

    def __init__(self, problem: ScvxProblem, norm: str = "inf", solver: str = "CLARABEL"):
        BUILDS.add("cvxpy")
        self.problem = problem
        self.solver = solver
        n = problem.n
        self.z = cp.Variable(n, name="z")
        # the reference point enters only through the trust region: parameterise just those
        # entries (parameters are what canonicalisation pays for)
        self._groups = problem.trust_groups()
        self._trust_index = np.unique(np.concatenate([g.blocks.ravel() for g in self._groups]))
        slot = {int(i): k for k, i in enumerate(self._trust_index)}
        self._ref_slots = {g.name: np.array([slot[int(i)] for i in g.blocks.ravel()]) for g in self._groups}
        self.z_ref = cp.Parameter(self._trust_index.size, name="z_ref")
        self.weight = cp.Parameter(nonneg=True, name="lambda")

        self.data = {
            name: cp.Parameter(np.shape(value), name=f"data_{name}") for name, value in problem.data().items()
        }
        self._set_data(problem)
        constraints = list(problem.convex_constraints(self.z, self.data))
        penalty = 0
        self._eq = self._linearised(problem.equality_pattern, "eq")
        if self._eq is not None:
            self.nu_eq = cp.Variable(problem.equality_pattern.n_rows, name="nu_eq")
            constraints.append(self._eq["expr"] == self.nu_eq)
            penalty = penalty + cp.norm1(self.nu_eq)
        self._in = self._linearised(problem.inequality_pattern, "in")
        if self._in is not None:
            self.nu_in = cp.Variable(problem.inequality_pattern.n_rows, nonneg=True, name="nu_in")
            constraints.append(self._in["expr"] <= self.nu_in)
            penalty = penalty + cp.sum(self.nu_in)

        self.radii: list[cp.Parameter] = []
        for group in self._groups:
            radius = cp.Parameter(nonneg=True, name=f"radius_{group.name}")
            self.radii.append(radius)
            step = self.z[group.blocks.ravel()] - self.z_ref[self._ref_slots[group.name]]
            if norm == "inf" or group.blocks.shape[1] == 1:
                # |step| <= r as two linear rows: no auxiliary variables for the solver
                constraints += [step <= radius, -step <= radius]
            else:
                blocks = cp.reshape(step, group.blocks.shape, order="C")
                constraints.append(cp.norm(blocks, 1 if norm == "1" else 2, axis=1) <= radius)

        # the proximal term w ||z - zr||^2 over the trust region's variables, written DPP and
        # cheap to canonicalise: w ||z||^2 - 2 (w zr)'z (the constant w ||zr||^2 left out), with
        # w and w zr as parameters. (||sqrt(w) z - sqrt(w) zr||^2 is DPP too, but cvxpy then
        # makes a variable and a parameterised row per entry: twice the canonicalisation's
        # memory on an 8-vehicle swap.)
        trusted = self.z[self._trust_index]
        self.prox_weight = cp.Parameter(nonneg=True, name="proximal_weight")
        self.prox_linear = cp.Parameter(self._trust_index.size, name="proximal_linear")
        proximal = self.prox_weight * cp.sum_squares(trusted) - 2 * (self.prox_linear @ trusted)
        objective = problem.cost_expression(self.z) + self.weight * penalty + proximal
        self.cvx = cp.Problem(cp.Minimize(objective), constraints)
        BUILDS.add("cvxpy_problem")
        if not self.cvx.is_dcp(dpp=True):  # type: ignore[call-arg]  # cvxpy's @compute_once typing drops dpp
            raise AssertionError("SCvx subproblem is not DPP; it would be re-canonicalised each solve")

    def _set_data(self, problem: ScvxProblem) -> None:
        for name, value in problem.data().items():
            self.data[name].value = np.asarray(value, dtype=float)

    def bind(self, problem: ScvxProblem) -> ConvexSubproblem:
        """Serve another problem of the same structure: only parameter values change."""
        if problem.structure_key() is None or problem.structure_key() != self.problem.structure_key():
            raise ValueError("a subproblem can only be rebound to a problem of the same structure")
        self.problem = problem
        self._set_data(problem)
        return self

    def _linearised(self, pattern: SparsityPattern, tag: str) -> dict | None:
        if pattern.n_rows == 0:
            return None
        n = self.problem.n
        shared = pattern.shared if pattern.shared is not None else np.full(pattern.nnz, -1)
        free = np.flatnonzero(shared < 0)
        free_pattern = SparsityPattern(pattern.rows[free], pattern.cols[free], pattern.n_rows)
        gather, summ = _gather_and_sum(free_pattern, n)
        theta = cp.Parameter(free.size, name=f"jac_{tag}")
        offset = cp.Parameter(pattern.n_rows, name=f"offset_{tag}")
        expr = summ @ cp.multiply(theta, gather @ self.z) + offset
        scalars = []
        for g in range(pattern.n_shared):
            e = np.flatnonzero(shared == g)
            assert pattern.coef is not None  # shared entries come with their coef
            matrix = sp.csr_matrix(
                (pattern.coef[e], (pattern.rows[e], pattern.cols[e])), shape=(pattern.n_rows, n)
            )
            scalar = cp.Parameter(name=f"shared_{tag}_{g}")
            scalars.append(scalar)
            expr = expr + scalar * (matrix @ self.z)
        return {
            "theta": theta,
            "offset": offset,
            "free": free,
            "scalars": scalars,
            "pattern": pattern,
            "expr": expr,
        }

    @staticmethod
    def _set_linearisation(lin: dict | None, ev: Evaluation, z_ref: np.ndarray) -> None:
        if lin is None:
            return
        pattern: SparsityPattern = lin["pattern"]
        # h(zr) + J (z - zr) = J z + (h(zr) - J zr)
        j_zr = np.bincount(pattern.rows, weights=ev.jacobian * z_ref[pattern.cols], minlength=pattern.n_rows)
        lin["theta"].value = ev.jacobian[lin["free"]]
        lin["offset"].value = ev.values - j_zr
        for scalar, value in zip(lin["scalars"], ev.shared if ev.shared is not None else ()):
            scalar.value = float(value)

    def solve(
        self,
        z_ref: np.ndarray,
        eq: Evaluation,
        ineq: Evaluation,
        radius: float,
        weight: float,
        radius_factors: dict[str, float] | None = None,
        proximal: float = 0.0,
    ) -> SubproblemSolution:
        """Solve the subproblem linearised at ``z_ref`` (with ``eq``/``ineq`` evaluated there),
        ``proximal`` x ||z - z_ref||^2 added to its objective."""
        start = time.perf_counter()
        self.z_ref.value = z_ref[self._trust_index]
        self.weight.value = weight
        self.prox_weight.value = proximal
        self.prox_linear.value = proximal * z_ref[self._trust_index]
        self._set_linearisation(self._eq, eq, z_ref)
        self._set_linearisation(self._in, ineq, z_ref)
        for group, param in zip(self._groups, self.radii):
            param.value = trust_radius(group, radius, radius_factors)
        assembly = time.perf_counter() - start
        try:
            with warnings.catch_warnings():  # "inaccurate" is reported through the status
                warnings.simplefilter("ignore", UserWarning)
                # The COO canonicalisation backend is the fastest for many-parameter problems.
                self.cvx.solve(
                    solver=self.solver,
                    canon_backend=cp.COO_CANON_BACKEND,
                    **SOLVER_OPTIONS.get(self.solver, {}),
                )
            status = self.cvx.status
        except cp.SolverError as exc:  # numerical failure inside the solver
            status = f"solver_error: {exc}"
        # cvxpy's parameter-to-data mapping (its "compilation") is ours, not the solver's
        compiled = getattr(self.cvx, "compilation_time", None)
        assembly += float(compiled) if compiled else 0.0
        wall = time.perf_counter() - start
        stats = self.cvx.solver_stats
        solver_time = float(stats.solve_time) if stats is not None and stats.solve_time else float("nan")
        if self.z.value is None or status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            nan = np.full(self.problem.n, np.nan)
            return SubproblemSolution(
                nan, np.zeros(0), np.zeros(0), float("inf"), str(status), solver_time, wall, assembly
            )
        z = np.asarray(self.z.value, dtype=float)
        nu_eq = np.asarray(self.nu_eq.value) if self._eq is not None else np.zeros(0)
        nu_in = np.maximum(np.asarray(self.nu_in.value), 0.0) if self._in is not None else np.zeros(0)
        linear_cost = self.problem.cost(z) + weight * (np.abs(nu_eq).sum() + nu_in.sum())
        return SubproblemSolution(
            z, nu_eq, nu_in, float(linear_cost), str(status), solver_time, wall, assembly
        )
