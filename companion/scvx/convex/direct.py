"""The direct backend: the SCvx subproblem assembled here as Clarabel data, no cvxpy.

Clarabel solves ``min x'Px/2 + q'x  s.t.  A x + s = b, s in K``. Every cost is linear or a norm
in epigraph form; P is the proximal term's diagonal ``2 w`` on the trust region's variables
(``w ||z - zr||^2``: P and ``q -= 2 w zr``; ScvxSettings.proximal_weight). Every row is
written ``M x + c in K`` (A = -M, b = c), in the order Clarabel wants the cones: zero,
non-negative, second-order. The variable x is::

    [ z | t: one per norm (see FORMULATIONS) | nu_eq (mirror form) | e: |nu_eq| <= e | nu_in
      | trust-region auxiliaries (1- and 2-norm blocks only) ]

At reference point zr, with the problem's Jacobians J and values h(zr), s(zr):

* linearised equalities ``Jh z + (h(zr) - Jh zr) = nu_eq``, penalised ``lambda * sum(e)``:
  "mirror" form: ``nu_eq`` a variable, one zero row each and ``e -+ nu_eq >= 0``; "reduced"
  and "compact": ``nu_eq`` substituted, ``e -+ (Jh z + h(zr) - Jh zr) >= 0``;
* linearised inequalities ``nu_in - Js z - (s(zr) - Js zr) >= 0``, ``nu_in >= 0``, penalised
  ``lambda * sum(nu_in)``;
* the problem's convex rows (:meth:`ScvxProblem.convex_description`); a norm bound
  ``||u|| <= c`` as cvxpy canonicalises it (an epigraph variable t, the cone ``(t, u)`` and
  ``c - t >= 0``), or in the "compact" form the cone ``(c, u)`` itself;
* the trust region ``|z_j - zr_j| <= r`` (inf-norm, or blocks of one), or per block
  ``sum_j w_j <= r, w >= |z - zr|`` (1-norm) or ``(t_b, z_b - zr_b)`` in a cone, ``t_b <= r``
  (2-norm) — cvxpy's rows for the reference's constraints.

The sparsity pattern is fixed when the backend is built (the description's positions, the
Jacobian patterns); a solve changes only values, in place, in one persistent Clarabel solver:

* A: the Jacobian entries (one scatter into the nonzero array, positions precomputed);
* b: the linearisation offsets and the trust-region bounds ``r +- zr``;
* q: lambda on the virtual control, when it changed, and the proximal term's ``-2 w zr``;
* P: the proximal term's diagonal, when w changed;
* on ``bind`` (another mission of the same shape): the description's values, constants, cost.

``DefaultSolver.update`` needs presolve off (it refuses otherwise; presolve would remove only
infinite bounds, of which there are none). It keeps Clarabel's allocations and the KKT system's
symbolic factorisation (ordering, pattern), and applies the equilibration computed when the
solver was built to the new data; ``refresh_every`` rebuilds the solver (a fresh equilibration,
what the reference gets at every solve) every so many solves, by default never. Clarabel is an
interior-point solver without a warm start from a previous solution, so there is none here.
"""

from __future__ import annotations

import math
import time

import clarabel
import numpy as np
import scipy.sparse as sp

from companion.scvx.convex.assembly import instance_values, write
from companion.scvx.convex.base import BUILDS, CLARABEL_OPTIONS, SubproblemSolution, trust_radius
from companion.scvx.problem import ConvexDescription, Evaluation, ScvxProblem

#: The reference backend's Clarabel options (CLARABEL_OPTIONS), with presolve off (data
#: updates need it off) and what else data updates need.
SETTINGS = {
    "verbose": False,
    "presolve_enable": False,
    "chordal_decomposition_enable": False,
    "input_sparse_dropzeros": False,
    **CLARABEL_OPTIONS,
}

#: How the subproblem is written as a conic program (every one is the same optimisation problem):
#:
#: * "mirror": the variables, rows and cones cvxpy's canonicalisation makes of the reference
#:   formulation, one for one (norm atoms get an epigraph variable, ``|nu_eq|`` two rows).
#: * "reduced": nu_eq substituted (``e -+ (Jh z + off) >= 0``): fewer variables and rows, the
#:   same barrier and so the same central path; but the Jacobian enters twice, which adds fill.
#: * "compact": "reduced", and a norm bound ``||u|| <= c`` as the cone ``(c, u)`` itself (no
#:   epigraph variable): the smallest, and a different barrier, so where the subproblem's
#:   optimum is not unique (minimum time rarely pins every thrust) it stops at another point
#:   of the optimal face: plans within ~5e-5 m of the reference instead of ~1e-7 m.
#:
#: Measured (Clarabel's solve of one subproblem, ms, mirror / reduced / compact): min_time_single
#: 3.3 / 3.2 / 3.0, rod_around_pillar 9.9 / 9.4 / 8.7, swap4 31 / 29 / 27, 8-vehicle swap N=30
#: 88 / 94 / 84. The differences are small and not of one sign: the default is the mirror.
FORMULATIONS = ("mirror", "reduced", "compact")
DEFAULT_FORMULATION = "mirror"

#: Clarabel's tol_feas (SETTINGS' or its default): a solve whose primal and dual residuals are
#: within it reports its objective gap (SubproblemSolution.gap).
FEASIBILITY_TOLERANCE = SETTINGS.get("tol_feas", clarabel.DefaultSettings().tol_feas)

# Clarabel's statuses in cvxpy's words (the reference backend's), with accept_unknown: an
# "insufficient progress" end returns its iterate as optimal_inaccurate.
_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "InsufficientProgress": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
}


class DirectSubproblem:
    """The subproblem of one ScvxProblem structure as persistent Clarabel data."""

    name = "direct"

    def __init__(
        self,
        problem: ScvxProblem,
        norm: str = "inf",
        solver: str = "CLARABEL",
        formulation: str | None = None,
        refresh_every: int = 0,
        description: ConvexDescription | None = None,
    ):
        if solver != "CLARABEL":
            raise ValueError(f"the direct backend drives Clarabel only, not {solver}")
        formulation = formulation or DEFAULT_FORMULATION
        if formulation not in FORMULATIONS:
            raise ValueError(f"unknown formulation {formulation!r}: expected one of {FORMULATIONS}")
        description = description if description is not None else problem.convex_description()
        if description is None:
            raise ValueError("the direct backend needs the problem's convex_description()")
        BUILDS.add("direct")
        self.problem, self.norm, self.formulation = problem, norm, formulation
        self.refresh_every = refresh_every
        lay = self._lay = write(problem, description, norm, formulation)
        self.n_x, self.m, self.cones = lay.n_x, lay.m, lay.cones
        # the CSC pattern of A = -M: entries sorted by (column, row), duplicates summed
        key = lay.cols * lay.m + lay.rows
        ukey, self._pos = np.unique(key, return_inverse=True)
        self._unique = ukey.size == key.size
        self._nnz = ukey.size
        self._indices = (ukey % lay.m).astype(np.int64)
        self._indptr = np.r_[0, np.cumsum(np.bincount(ukey // lay.m, minlength=lay.n_x))].astype(np.int64)
        self._vals = -lay.vals  # A's entries in writing order
        self._b = lay.b.copy()
        self._q = lay.q.copy()
        self._data: np.ndarray = np.zeros(self._nnz)
        self._scatter()
        self._eq_pat, self._in_pat = problem.equality_pattern, problem.inequality_pattern
        self._jac_pos = [self._pos[e] for e, _, _ in lay.jac_eq + lay.jac_in]
        # the proximal term's variables: the trust region's (the reference backend's z_ref entries)
        self._prox_index = np.unique(np.concatenate([g.blocks.ravel() for g in problem.trust_groups()]))
        self._prox = 0.0
        self._q_prox: np.ndarray | None = None
        self._P_dirty = True
        self._solver: clarabel.DefaultSolver | None = None
        self._solves = 0
        self._weight: float | None = None
        self._q_dirty = True
        self._changing_entries()

    @property
    def nnz(self) -> int:
        return self._nnz

    def _changing_entries(self) -> None:
        """What a solve changes, as lists for Clarabel's partial updates: A's Jacobian entries
        (when each has a place of its own in A) and b's linearised and trust-region rows. The
        rest (the convex rows, their constants) changes only on bind, which pushes everything."""
        lay = self._lay
        rows = np.arange(self.m)
        changed = [rows[r].ravel() for slots in (lay.jac_eq, lay.jac_in) for _, _, r in slots]
        changed += [
            rows[x].ravel() for *_, lo, hi, cap in lay.trust_rows for x in (lo, hi, cap) if x is not None
        ]
        b_rows = np.unique(np.concatenate(changed)) if changed else np.zeros(0, dtype=np.int64)
        self._b_rows, self._b_rows_list = b_rows, b_rows.tolist()
        a_entries = np.unique(np.concatenate(self._jac_pos)) if self._jac_pos else np.zeros(0, dtype=np.int64)
        self._a_entries, self._a_entries_list = a_entries, a_entries.tolist()
        self._full_push = True

    def _scatter(self) -> None:
        if self._unique:
            self._data[self._pos] = self._vals
        else:
            self._data = np.bincount(self._pos, weights=self._vals, minlength=self._nnz)

    # --- instance numbers (on bind) ----------------------------------------------------------
    def bind(self, problem: ScvxProblem) -> DirectSubproblem:
        """Serve another problem of the same structure: only values change."""
        if problem.structure_key() is None or problem.structure_key() != self.problem.structure_key():
            raise ValueError("a subproblem can only be rebound to a problem of the same structure")
        description = problem.convex_description()
        if description is None:
            raise ValueError("the direct backend needs the problem's convex_description()")
        for new_pat, old_pat in (
            (problem.equality_pattern, self._eq_pat),
            (problem.inequality_pattern, self._in_pat),
        ):
            if not (
                np.array_equal(new_pat.rows, old_pat.rows) and np.array_equal(new_pat.cols, old_pat.cols)
            ):
                raise ValueError("the Jacobians' sparsity differs within one structure_key")
        # only the convex rows' values, their constants and the cost are the instance's
        vals, b, self._q = instance_values(problem, description, self._lay)
        self.problem = problem
        self._vals = -vals
        self._b = b
        self._scatter()
        self._eq_pat, self._in_pat = problem.equality_pattern, problem.inequality_pattern
        self._weight, self._q_dirty = None, True
        # (the same structure: what a solve changes is where it was; the description's values
        # and constants changed, so the next push is a full one)
        self._full_push = True
        return self

    # --- one solve -----------------------------------------------------------------------------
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
        self._linearise(z_ref, eq, ineq)
        self._trust_bounds(z_ref, radius, radius_factors)
        if weight != self._weight:
            self._q[self._lay.eq_penalty] = weight
            self._q[self._lay.in_penalty] = weight
            self._weight, self._q_dirty = weight, True
        if proximal != self._prox:
            self._prox, self._P_dirty = proximal, True
        if proximal:
            # the linear part of w ||z - zr||^2, added to q when it is pushed (the constant
            # w ||zr||^2 is left out)
            self._q_prox = -2.0 * proximal * z_ref[self._prox_index]
            self._q_dirty = True
        elif self._q_prox is not None:
            self._q_prox, self._q_dirty = None, True
        assembly = time.perf_counter() - start
        x, status, solver_time, gap = self._run_clarabel()
        if x is None:
            wall = time.perf_counter() - start
            nan = np.full(self.problem.n, np.nan)
            return SubproblemSolution(
                nan, np.zeros(0), np.zeros(0), float("inf"), status, solver_time, wall, assembly
            )
        z, nu_eq, nu_in = self._unpack(x, z_ref, eq)
        linear_cost = self.problem.cost(z) + weight * (np.abs(nu_eq).sum() + nu_in.sum())
        wall = time.perf_counter() - start
        return SubproblemSolution(
            z, nu_eq, nu_in, float(linear_cost), status, solver_time, wall, assembly, gap=gap
        )

    def _linearise(self, z_ref: np.ndarray, eq: Evaluation, ineq: Evaluation) -> None:
        """The Jacobian entries into A and the linearisation offsets into b."""
        lay, b = self._lay, self._b
        for slots, pat, ev in ((lay.jac_eq, self._eq_pat, eq), (lay.jac_in, self._in_pat, ineq)):
            if not slots:
                continue
            # rows read  J z + (v(zr) - J zr)  times sign: A holds -sign*J, b holds sign*offset
            offset = ev.values - np.bincount(
                pat.rows, weights=ev.jacobian * z_ref[pat.cols], minlength=pat.n_rows
            )
            for entries, sign, rows in slots:
                self._vals[entries] = -sign * ev.jacobian
                b[rows] = sign * offset
        if self._unique:
            for (entries, _, _), pos in zip(lay.jac_eq + lay.jac_in, self._jac_pos):
                self._data[pos] = self._vals[entries]
        else:
            self._scatter()

    def _trust_bounds(
        self, z_ref: np.ndarray, radius: float, radius_factors: dict[str, float] | None
    ) -> None:
        """The trust region's constants ``r +- zr`` into b."""
        b = self._b
        for group, kind, idx, lo, hi, cap in self._lay.trust_rows:
            r = trust_radius(group, radius, radius_factors)
            zr = z_ref[idx]
            if kind == "box":
                b[lo], b[hi] = r + zr, r - zr
            elif kind == "l1":
                b[lo], b[hi], b[cap] = zr, -zr, r
            else:
                b[lo], b[cap] = -zr, r

    def _run_clarabel(self) -> tuple[np.ndarray | None, str, float, float]:
        """(x or None when there is no solution, status in cvxpy's words, Clarabel's time, the
        objective gap if Clarabel met its feasibility tolerances, else nan)."""
        solver_time = gap = math.nan
        try:
            solver = self._push()
            tick = time.perf_counter()
            result = solver.solve()
            # Clarabel's own solve_time counts its setup too (once per solver): time the call
            solver_time = time.perf_counter() - tick
            raw = str(result.status)
            status = _STATUS.get(raw, f"solver_error: Clarabel {raw}")
            # (Clarabel's residuals are relative, as its tol_feas is)
            if max(result.r_prim, result.r_dual) <= FEASIBILITY_TOLERANCE:
                gap = abs(result.obj_val - result.obj_val_dual)
        except BaseException as exc:  # a Rust panic reaches Python as a BaseException
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            self._solver = None  # rebuilt from the data at the next solve
            status = f"solver_error: {type(exc).__name__}: {exc}"
        self._solves += 1
        if status not in ("optimal", "optimal_inaccurate"):
            return None, status, solver_time, math.nan
        return np.asarray(result.x, dtype=float), status, solver_time, gap

    def _unpack(self, x: np.ndarray, z_ref: np.ndarray, eq: Evaluation):
        """(z, nu_eq, nu_in) from Clarabel's x."""
        lay = self._lay
        z = x[: self.problem.n].copy()
        if lay.nu_eq is not None:
            nu_eq = x[lay.nu_eq].copy()
        elif lay.jac_eq:  # substituted: nu = J z + h(zr) - J zr
            pat = self._eq_pat
            nu_eq = (
                np.bincount(pat.rows, weights=eq.jacobian * (z - z_ref)[pat.cols], minlength=pat.n_rows)
                + eq.values
            )
        else:
            nu_eq = np.zeros(0)
        nu_in = np.maximum(x[lay.nu_in], 0.0) if lay.nu_in is not None else np.zeros(0)
        return z, nu_eq, nu_in

    def _push(self) -> clarabel.DefaultSolver:
        """Hand the current data to Clarabel: an in-place update of A's values, b and, if lambda,
        the instance or the proximal term changed, q (and P if its weight did); into a new
        solver the first time (and every refresh_every solves). Returns the solver."""
        solver = self._solver
        if solver is None or (self.refresh_every and self._solves % self.refresh_every == 0):
            A = sp.csc_matrix((self._data.copy(), self._indices, self._indptr), shape=(self.m, self.n_x))
            # the proximal diagonal is in the pattern whatever w is (P updates keep the pattern)
            idx = self._prox_index
            P = sp.csc_matrix((np.full(idx.size, 2.0 * self._prox), (idx, idx)), shape=(self.n_x, self.n_x))
            settings = clarabel.DefaultSettings()
            for key, value in SETTINGS.items():
                setattr(settings, key, value)
            solver = self._solver = clarabel.DefaultSolver(
                P, self._q.copy(), A, self._b.copy(), self.cones, settings
            )
            # ... and the same data once more through update(): construction equilibrates the
            # data by repeated scaling, an update applies the final scaling at once, which rounds
            # differently. Every solve then sees its data as an update does, so a re-plan on the
            # cached subproblem repeats the first plan to the last bit.
            self._q_dirty = self._P_dirty = self._full_push = True
        # Python lists: Clarabel's binding reads a list about twice as fast as an ndarray. After
        # the first push (and a bind), only what a solve changes: A's Jacobian entries and b's
        # linearised and trust-region rows, as (index, value) partial updates. Clarabel scales
        # each entry alone by the equilibration fixed at construction, so a partial update
        # leaves the solver's data exactly as a full one would (a re-plan repeats to the bit).
        if self._full_push or not self._unique:
            data = {"A": self._data.tolist(), "b": self._b.tolist()}
            self._full_push = False
        else:
            data = {
                "A": (self._a_entries_list, self._data[self._a_entries].tolist()),
                "b": (self._b_rows_list, self._b[self._b_rows].tolist()),
            }
        if self._q_dirty:
            q = self._q
            if self._q_prox is not None:
                q = q.copy()
                q[self._prox_index] += self._q_prox
            data["q"] = q.tolist()
        if self._P_dirty:
            data["P"] = [2.0 * self._prox] * self._prox_index.size
        solver.update(**data)
        self._q_dirty = self._P_dirty = False
        return solver
