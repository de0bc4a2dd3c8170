"""The direct backend: the SCvx subproblem assembled here as Clarabel data, no cvxpy.

Clarabel solves ``min q'x  s.t.  A x + s = b, s in K`` (P = 0 here: every cost is linear or a
norm in epigraph form). Every row is written ``M x + c in K`` (A = -M, b = c), in the order
Clarabel wants the cones: zero, non-negative, second-order. The variable x is::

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
* q: lambda on the virtual control, when it changed;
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
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from companion.scvx.convex.base import BUILDS, SubproblemSolution, trust_radius
from companion.scvx.problem import AffineRows, ConvexDescription, Evaluation, ScvxProblem, TrustGroup

#: The reference backend's Clarabel options, with presolve off (data updates need it off).
SETTINGS = {
    "verbose": False,
    "presolve_enable": False,
    "iterative_refinement_enable": False,
    "chordal_decomposition_enable": False,
    "input_sparse_dropzeros": False,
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
_CONE_ORDER = {"zero": 0, "nonneg": 1, "soc": 2}


@dataclass
class _Block:
    """Rows ``M x + c`` of one cone kind: local row numbers, COO entries, constants."""

    cone: str
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    const: np.ndarray
    soc_dims: tuple = ()
    row0: int = 0  # first row in A (set by _Program.finish)
    entry0: int = 0  # first entry in the program's entry list

    @property
    def row_slice(self) -> slice:
        return slice(self.row0, self.row0 + self.const.size)

    def entries(self, first: int, count: int) -> np.ndarray:
        return self.entry0 + first + np.arange(count)


class _Program:
    """The conic program being written: variables allocated in blocks, rows in blocks."""

    def __init__(self, n: int) -> None:
        self.n_x = n
        self.blocks: list[_Block] = []

    def variables(self, count: int) -> int:
        first = self.n_x
        self.n_x += count
        return first

    def rows(self, cone: str, rows, cols, vals, const, soc_dims=()) -> _Block:
        const = np.asarray(const, float).ravel()
        rows = np.asarray(rows, np.int64).ravel()
        vals = np.broadcast_to(np.asarray(vals, float), rows.shape).astype(float)
        block = _Block(cone, rows, np.asarray(cols, np.int64).ravel(), vals, const, tuple(soc_dims))
        self.blocks.append(block)
        return block

    def affine(self, cone: str, a: AffineRows, extra=None) -> _Block:
        """Rows of ``a`` (its entries first), plus extra (rows, cols, vals)."""
        if extra is None:
            return self.rows(cone, a.rows, a.cols, a.vals, a.const)
        r, c, v = extra
        return self.rows(cone, np.r_[a.rows, r], np.r_[a.cols, c], np.r_[a.vals, v], a.const)

    def finish(self):
        """Rows numbered in cone order; returns (rows, cols, vals, b, cones)."""
        ordered = sorted(self.blocks, key=lambda blk: _CONE_ORDER[blk.cone])  # stable
        row = 0
        for blk in ordered:
            blk.row0 = row
            row += blk.const.size
        entry = 0
        for blk in self.blocks:  # entries keep the writing order
            blk.entry0 = entry
            entry += blk.rows.size
        self.m = row
        rows = (
            np.concatenate([blk.rows + blk.row0 for blk in self.blocks])
            if self.blocks
            else np.zeros(0, np.int64)
        )
        cols = np.concatenate([blk.cols for blk in self.blocks]) if self.blocks else np.zeros(0, np.int64)
        vals = np.concatenate([blk.vals for blk in self.blocks]) if self.blocks else np.zeros(0)
        b = np.zeros(self.m)
        for blk in self.blocks:
            b[blk.row_slice] = blk.const
        n_zero = sum(blk.const.size for blk in ordered if blk.cone == "zero")
        n_nonneg = sum(blk.const.size for blk in ordered if blk.cone == "nonneg")
        cones = (
            ([clarabel.ZeroConeT(n_zero)] if n_zero else [])
            + ([clarabel.NonnegativeConeT(n_nonneg)] if n_nonneg else [])
            + [clarabel.SecondOrderConeT(k) for blk in ordered if blk.cone == "soc" for k in blk.soc_dims]
        )
        return rows, cols, vals, b, cones


def _norm_cone_rows(nr, head_rows: AffineRows):
    """Entries and constants of the cones (head_r, block_r), r = 0..count-1, head a row each."""
    v, dim = nr.vector, nr.dim
    k = nr.count
    if head_rows.n_rows != k:
        raise ValueError("a norm bound needs one bound row per norm")
    local_v = (v.rows // dim) * (dim + 1) + v.rows % dim + 1
    const = np.zeros(k * (dim + 1))
    at = np.arange(v.n_rows)
    const[(at // dim) * (dim + 1) + at % dim + 1] = v.const
    const[np.arange(k) * (dim + 1)] = head_rows.const
    rows = np.r_[local_v, head_rows.rows * (dim + 1)]
    return rows, np.r_[v.cols, head_rows.cols], np.r_[v.vals, head_rows.vals], const, (dim + 1,) * k


class _Layout:
    """Everything _write() produced: the program and where the per-solve values go."""

    q_parts: list[tuple[np.ndarray, np.ndarray]]  # (variable index array, values)
    eq_slots: list[tuple[_Block, float]]  # (block, sign) of the linearised equalities
    in_slots: list[tuple[_Block, float]]
    nu_eq: slice | None  # the mirror form's nu_eq variables
    eq_penalty: np.ndarray  # variables penalised by lambda
    nu_in: slice | None
    in_penalty: np.ndarray
    # the program (see _Program.finish)
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    b: np.ndarray
    cones: list[Any]
    n_x: int
    m: int
    q: np.ndarray
    # per-solve value slots, as global indices: (A's entries, sign, b's rows)
    jac_eq: list[tuple[np.ndarray, float, slice]]
    jac_in: list[tuple[np.ndarray, float, slice]]
    # (group, kind, z indices, lower/cone rows, upper rows, cap rows)
    trust_rows: list[tuple[TrustGroup, str, np.ndarray, slice | np.ndarray, slice | None, slice | None]]


def _write(problem: ScvxProblem, d: ConvexDescription, norm: str, formulation: str) -> _Layout:
    """The subproblem's conic program for this problem (positions: structure; values: instance;
    Jacobian, offset and trust-region slots: zeros, filled by every solve)."""
    n = problem.n
    eq_pat, in_pat = problem.equality_pattern, problem.inequality_pattern
    me, mi = eq_pat.n_rows, in_pat.n_rows
    prog = _Program(n)
    lay = _Layout()
    lay.q_parts = []  # (variable index array, values)
    compact = formulation == "compact"  # norm bounds as cones of their bound
    substitute = formulation != "mirror"  # nu_eq substituted

    # the problem's convex rows
    for a in d.zero:
        prog.affine("zero", a)
    for a in d.nonneg:
        prog.affine("nonneg", a)
    for nr, bound in d.norm_bounds:
        if compact:  # (bound, u) in SOC
            prog.rows("soc", *_norm_cone_rows(nr, bound))
        else:  # (t, u) in SOC, bound - t >= 0
            t = prog.variables(nr.count)
            k = np.arange(nr.count)
            prog.affine("nonneg", bound, (k, t + k, -np.ones(nr.count)))
            prog.rows("soc", *_norm_cone_rows(nr, AffineRows.of(t + k)))
    for nr, weight in d.cost_norms:  # weight * t, (t, u) in SOC
        t = prog.variables(nr.count)
        prog.rows("soc", *_norm_cone_rows(nr, AffineRows.of(t + np.arange(nr.count))))
        lay.q_parts.append((t + np.arange(nr.count), np.full(nr.count, weight)))
    lay.q_parts.append((d.cost_linear.cols, d.cost_linear.vals))

    # linearised rows: (block, sign): the block's rows read  e + sign * (J z + offset)  (or, for
    # the mirror's zero rows and nu_in's, J z + offset - nu and nu - (J z + offset))
    lay.eq_slots, lay.in_slots = [], []
    lay.nu_eq = None
    if me:
        r = np.arange(me)
        if substitute:
            e = prog.variables(me)
            for sign in (-1.0, 1.0):  # e + sign * (J z + off) >= 0
                blk = prog.rows(
                    "nonneg",
                    np.r_[eq_pat.rows, r],
                    np.r_[eq_pat.cols, e + r],
                    np.r_[np.zeros(eq_pat.nnz), np.ones(me)],
                    np.zeros(me),
                )
                lay.eq_slots.append((blk, sign))
        else:
            nu = prog.variables(me)
            e = prog.variables(me)
            blk = prog.rows(
                "zero",
                np.r_[eq_pat.rows, r],
                np.r_[eq_pat.cols, nu + r],
                np.r_[np.zeros(eq_pat.nnz), -np.ones(me)],
                np.zeros(me),
            )
            lay.eq_slots.append((blk, 1.0))
            prog.rows(
                "nonneg", np.r_[r, r], np.r_[e + r, nu + r], np.r_[np.ones(me), -np.ones(me)], np.zeros(me)
            )
            prog.rows("nonneg", np.r_[r, r], np.r_[e + r, nu + r], np.ones(2 * me), np.zeros(me))
            lay.nu_eq = slice(nu, nu + me)
        lay.eq_penalty = e + r
    else:
        lay.eq_penalty = np.zeros(0, np.int64)
    lay.nu_in = None
    if mi:
        r = np.arange(mi)
        nu = prog.variables(mi)
        blk = prog.rows(
            "nonneg",
            np.r_[in_pat.rows, r],
            np.r_[in_pat.cols, nu + r],
            np.r_[np.zeros(in_pat.nnz), np.ones(mi)],
            np.zeros(mi),
        )
        lay.in_slots.append((blk, -1.0))
        prog.rows("nonneg", r, nu + r, np.ones(mi), np.zeros(mi))
        lay.nu_in = slice(nu, nu + mi)
        lay.in_penalty = nu + r
    else:
        lay.in_penalty = np.zeros(0, np.int64)

    # trust region: rows whose constants are r +- zr; (group, kind, z indices, lower block or
    # the cone, upper block or the cone's body rows, cap block)
    trust: list[tuple[TrustGroup, str, np.ndarray, _Block, _Block | np.ndarray, _Block | None]] = []
    for group in problem.trust_groups():
        idx = group.blocks.ravel()
        m = idx.size
        r = np.arange(m)
        nb, bs = group.blocks.shape
        if norm == "inf" or bs == 1:
            lo = prog.rows("nonneg", r, idx, -np.ones(m), np.zeros(m))  # r + zr - z >= 0
            hi = prog.rows("nonneg", r, idx, np.ones(m), np.zeros(m))  # r - zr + z >= 0
            trust.append((group, "box", idx, lo, hi, None))
        elif norm == "1":
            w = prog.variables(m)
            lo = prog.rows(
                "nonneg", np.r_[r, r], np.r_[w + r, idx], np.r_[np.ones(m), -np.ones(m)], np.zeros(m)
            )
            hi = prog.rows("nonneg", np.r_[r, r], np.r_[w + r, idx], np.ones(2 * m), np.zeros(m))
            cap = prog.rows("nonneg", np.repeat(np.arange(nb), bs), w + r, -np.ones(m), np.zeros(nb))
            trust.append((group, "l1", idx, lo, hi, cap))
        elif norm == "2":
            t = prog.variables(nb)
            cap = prog.rows("nonneg", np.arange(nb), t + np.arange(nb), -np.ones(nb), np.zeros(nb))
            heads = np.arange(nb) * (bs + 1)
            body = (r // bs) * (bs + 1) + r % bs + 1
            cone = prog.rows(
                "soc",
                np.r_[heads, body],
                np.r_[t + np.arange(nb), idx],
                np.ones(nb + m),
                np.zeros(nb * (bs + 1)),
                (bs + 1,) * nb,
            )
            trust.append((group, "l2", idx, cone, body, cap))
        else:
            raise ValueError(f"unknown trust-region norm {norm!r}")

    lay.rows, lay.cols, lay.vals, lay.b, lay.cones = prog.finish()
    lay.n_x, lay.m = prog.n_x, prog.m
    q = np.zeros(prog.n_x)
    for index, values in lay.q_parts:
        np.add.at(q, index, values)
    lay.q = q
    # per-solve value slots, as global indices
    lay.jac_eq = [(blk.entries(0, eq_pat.nnz), sign, blk.row_slice) for blk, sign in lay.eq_slots]
    lay.jac_in = [(blk.entries(0, in_pat.nnz), sign, blk.row_slice) for blk, sign in lay.in_slots]
    lay.trust_rows = []
    for group, kind, idx, first, second, cap_blk in trust:
        cap_rows = cap_blk.row_slice if cap_blk is not None else None  # l1, l2 (box: none)
        if isinstance(second, _Block):  # box, l1: the lower and upper blocks
            lay.trust_rows.append((group, kind, idx, first.row_slice, second.row_slice, cap_rows))
        else:  # l2: the cone and its body rows
            lay.trust_rows.append((group, kind, idx, first.row0 + second, None, cap_rows))
    return lay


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
        lay = self._lay = _write(problem, description, norm, formulation)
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
        self._solver: clarabel.DefaultSolver | None = None
        self._solves = 0
        self._weight: float | None = None
        self._q_dirty = True

    @property
    def nnz(self) -> int:
        return self._nnz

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
        lay = _write(problem, description, self.norm, self.formulation)
        if not (np.array_equal(lay.rows, self._lay.rows) and np.array_equal(lay.cols, self._lay.cols)):
            raise ValueError("the convex description's sparsity differs within one structure_key")
        self.problem, self._lay = problem, lay
        self._vals = -lay.vals
        self._b = lay.b.copy()
        self._q = lay.q.copy()
        self._scatter()
        self._eq_pat, self._in_pat = problem.equality_pattern, problem.inequality_pattern
        self._weight, self._q_dirty = None, True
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
    ) -> SubproblemSolution:
        """Solve the subproblem linearised at ``z_ref`` (with ``eq``/``ineq`` evaluated there)."""
        start = time.perf_counter()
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
        for group, kind, idx, lo, hi, cap in lay.trust_rows:
            r = trust_radius(group, radius, radius_factors)
            zr = z_ref[idx]
            if kind == "box":
                b[lo], b[hi] = r + zr, r - zr
            elif kind == "l1":
                b[lo], b[hi], b[cap] = zr, -zr, r
            else:
                b[lo], b[cap] = -zr, r
        if weight != self._weight:
            self._q[lay.eq_penalty] = weight
            self._q[lay.in_penalty] = weight
            self._weight, self._q_dirty = weight, True
        assembly = time.perf_counter() - start
        solver_time = math.nan
        try:
            solver = self._push()
            tick = time.perf_counter()
            result = solver.solve()
            # Clarabel's own solve_time counts its setup too (once per solver): time the call
            solver_time = time.perf_counter() - tick
            raw = str(result.status)
            status = _STATUS.get(raw, f"solver_error: Clarabel {raw}")
        except BaseException as exc:  # a Rust panic reaches Python as a BaseException
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            self._solver = None  # rebuilt from the data at the next solve
            status = f"solver_error: {type(exc).__name__}: {exc}"
        self._solves += 1
        if status not in ("optimal", "optimal_inaccurate"):
            wall = time.perf_counter() - start
            nan = np.full(self.problem.n, np.nan)
            return SubproblemSolution(
                nan, np.zeros(0), np.zeros(0), float("inf"), status, solver_time, wall, assembly
            )
        x = np.asarray(result.x, dtype=float)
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
        linear_cost = self.problem.cost(z) + weight * (np.abs(nu_eq).sum() + nu_in.sum())
        wall = time.perf_counter() - start
        return SubproblemSolution(z, nu_eq, nu_in, float(linear_cost), status, solver_time, wall, assembly)

    def _push(self) -> clarabel.DefaultSolver:
        """Hand the current data to Clarabel: an in-place update of A's values, b and, if lambda
        or the instance changed, q; into a new solver the first time (and every refresh_every
        solves). Returns the solver."""
        solver = self._solver
        if solver is None or (self.refresh_every and self._solves % self.refresh_every == 0):
            A = sp.csc_matrix((self._data.copy(), self._indices, self._indptr), shape=(self.m, self.n_x))
            P = sp.csc_matrix((self.n_x, self.n_x))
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
            self._q_dirty = True
        # Python lists: Clarabel's binding reads a list about twice as fast as an ndarray
        data = {"A": self._data.tolist(), "b": self._b.tolist()}
        if self._q_dirty:
            data["q"] = self._q.tolist()
        solver.update(**data)
        self._q_dirty = False
        return solver
