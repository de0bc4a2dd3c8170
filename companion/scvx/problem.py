"""What a problem must supply to the SCvx solver.

The decision vector is one flat, *scaled* vector ``z`` (order-1 entries; the problem owns the
map to physical units). A problem supplies

* a convex cost and convex constraints, as cvxpy expressions of the variable ``z`` (built once)
  and, for the cost, a numeric evaluation;
* non-convex equalities ``h(z) = 0`` and inequalities ``s(z) <= 0`` with analytic Jacobians
  whose sparsity pattern is fixed for the whole solve (rows and columns given once, values
  re-evaluated at every reference point). The solver linearises them, adds virtual control and
  penalises it;
* the trust-region blocks: groups of equally sized index blocks of ``z`` whose step norm is
  bounded by the radius, each with a relative radius factor.

Optionally the same convex part once more without cvxpy (:meth:`ScvxProblem.convex_description`):
sparse affine rows in the zero cone, the non-negative orthant and second-order cones. The direct
solver path (``companion.scvx.convex.direct``) assembles the subproblem's matrices from it and
never builds a cvxpy problem; a problem without it is solved through cvxpy.

This mirrors SCPToolbox.jl's split of problem definition and SCP loop: nothing here knows about
the trust-region update or the solver.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Hashable
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np


@dataclass(frozen=True)
class SparsityPattern:
    """Fixed (row, col) positions of a Jacobian's entries; values come with each evaluation.

    Entries whose values all move together can be declared *shared*: entry e with
    ``shared[e] = g >= 0`` always equals ``coef[e] * scalar_g`` (the problem reports the
    scalars in ``Evaluation.shared``). The subproblem then spends one cvxpy parameter on the
    whole group instead of one per entry, which keeps canonicalisation cheap (its cost grows
    with variables x parameters). ``shared[e] = -1`` marks an entry with its own value.
    """

    rows: np.ndarray  # int, shape (nnz,)
    cols: np.ndarray  # int, shape (nnz,)
    n_rows: int
    shared: np.ndarray | None = None  # int, shape (nnz,): group id or -1
    coef: np.ndarray | None = None  # float, shape (nnz,): constant factor of shared entries

    @property
    def n_shared(self) -> int:
        return 0 if self.shared is None or self.shared.size == 0 else int(self.shared.max()) + 1

    @staticmethod
    def empty() -> SparsityPattern:
        return SparsityPattern(np.zeros(0, dtype=int), np.zeros(0, dtype=int), 0)

    @property
    def nnz(self) -> int:
        return int(self.rows.size)


@dataclass(frozen=True)
class Evaluation:
    """Values of a non-convex function and its Jacobian entries (in pattern order)."""

    values: np.ndarray  # shape (n_rows,)
    jacobian: np.ndarray  # shape (nnz,), every entry (shared ones included)
    shared: np.ndarray | None = None  # shape (n_shared,): the group scalars

    @staticmethod
    def empty() -> Evaluation:
        return Evaluation(np.zeros(0), np.zeros(0))


@dataclass(frozen=True)
class TrustGroup:
    """Blocks of z whose steps are bounded: ``||z[b] - zref[b]||_q <= factor * r`` per block."""

    name: str
    blocks: np.ndarray  # int, shape (n_blocks, block_size)
    factor: float = 1.0


@dataclass(frozen=True)
class AffineRows:
    """``n_rows`` affine functions of z: row r is ``sum(vals[e] * z[cols[e]] for rows[e] == r) + const[r]``.

    The positions (rows, cols) belong to the structure: equal for every problem of one
    ``structure_key`` (a backend fixes its sparsity pattern on them). ``vals`` and ``const`` are
    this instance's numbers. An entry whose value happens to be 0 stays an entry.
    """

    rows: np.ndarray  # int, shape (nnz,)
    cols: np.ndarray  # int, shape (nnz,)
    vals: np.ndarray  # float, shape (nnz,)
    const: np.ndarray  # float, shape (n_rows,)

    @property
    def n_rows(self) -> int:
        return int(self.const.size)

    @staticmethod
    def of(index, coef=1.0, const=0.0) -> AffineRows:
        """Row r = coef[r] * z[index[r]] + const[r] (index flattened; coef, const broadcast)."""
        index = np.asarray(index, dtype=int).ravel()
        m = index.size
        return AffineRows(
            np.arange(m),
            index,
            np.full(m, coef, dtype=float),  # (np.full broadcasts, and copies)
            np.full(m, const, dtype=float),
        )

    @staticmethod
    def constant(const) -> AffineRows:
        const = np.asarray(const, float).ravel()
        return AffineRows(np.zeros(0, int), np.zeros(0, int), np.zeros(0), const.copy())

    def __add__(self, other: AffineRows) -> AffineRows:
        if other.n_rows != self.n_rows:
            raise ValueError("adding affine rows of different lengths")
        return AffineRows(
            np.concatenate((self.rows, other.rows)),
            np.concatenate((self.cols, other.cols)),
            np.concatenate((self.vals, other.vals)),
            self.const + other.const,
        )

    def __neg__(self) -> AffineRows:
        return AffineRows(self.rows, self.cols, -self.vals, -self.const)

    def __sub__(self, other: AffineRows) -> AffineRows:
        return self + (-other)


@dataclass(frozen=True)
class NormRows:
    """``m`` Euclidean norms of consecutive ``dim``-row blocks of ``vector`` (m * dim rows):
    block r is rows r*dim .. r*dim + dim - 1."""

    vector: AffineRows
    dim: int

    @property
    def count(self) -> int:
        return self.vector.n_rows // self.dim


@dataclass(frozen=True)
class ConvexDescription:
    """The convex cost and constraints of :meth:`ScvxProblem.convex_constraints` without cvxpy.

    cost = cost_linear (one affine row) + sum over cost_norms of weight * ||block||;
    zero rows == 0, nonneg rows >= 0, and for each (norms, bound): ||block_r|| <= bound_r.
    """

    cost_linear: AffineRows
    zero: list[AffineRows] = field(default_factory=list)
    nonneg: list[AffineRows] = field(default_factory=list)
    norm_bounds: list[tuple] = field(default_factory=list)  # (NormRows, AffineRows with .count rows)
    cost_norms: list[tuple] = field(default_factory=list)  # (NormRows, weight: float)


#: lambda, the penalty on virtual control, unless the settings give one. lambda is an exact
#: penalty when it exceeds the constraints' Lagrange multipliers; in a problem scaled so that a
#: unit of scaled violation is worth O(1) of scaled cost (companion.scvx.problems.trajectory)
#: they are of order one, and 10 leaves a margin over that. A chosen value, not a computed
#: threshold: where it is not exact (virtual control left at convergence) the planner raises it
#: (companion.plan.planner); far above it (say 1e4) every step's linearisation error weighs so
#: much that the trust region collapses (README, SCvx settings).
DEFAULT_VIRTUAL_CONTROL_WEIGHT = 10.0


@dataclass
class ScvxProblem(ABC):
    """Base class; subclasses fill the abstract methods and set the patterns in __post_init__."""

    n: int = field(init=False, default=0)
    equality_pattern: SparsityPattern = field(init=False, default_factory=SparsityPattern.empty)
    inequality_pattern: SparsityPattern = field(init=False, default_factory=SparsityPattern.empty)

    # --- convex part ---------------------------------------------------------------------
    @abstractmethod
    def cost_expression(self, z: cp.Variable) -> cp.Expression:
        """The convex cost as a cvxpy expression of z (no cvxpy Parameters)."""

    @abstractmethod
    def cost(self, z: np.ndarray) -> float:
        """The same cost, evaluated numerically."""

    @abstractmethod
    def convex_constraints(self, z: cp.Variable, data: dict[str, cp.Parameter]) -> list[cp.Constraint]:
        """Constraints imposed exactly in every subproblem (bounds, boundary conditions...).

        ``data`` holds one cvxpy Parameter per entry of :meth:`data`, already valued: use them
        for every number that belongs to this instance rather than to its structure, so that a
        subproblem canonicalised once can serve every problem with the same structure_key.
        """

    def data(self) -> dict[str, np.ndarray]:
        """This instance's numbers that enter the convex constraints (name -> array)."""
        return {}

    def convex_description(self) -> ConvexDescription | None:
        """The same convex cost and constraints as sparse affine rows and cones, for solver paths
        that skip cvxpy; positions fixed by the structure_key, values from this instance.
        None (the default): the problem is only described in cvxpy."""
        return None

    def structure_key(self) -> Hashable | None:
        """Problems with equal keys have identical subproblem structure (variables, patterns,
        shared coefficients, trust groups); only data() and the linearisation differ.
        None: never share a subproblem."""
        return None

    # --- non-convex part -----------------------------------------------------------------
    def equalities(self, z: np.ndarray) -> Evaluation:
        """h(z) and its Jacobian entries (pattern ``equality_pattern``). Default: none."""
        return Evaluation.empty()

    def inequalities(self, z: np.ndarray) -> Evaluation:
        """s(z) (feasible when <= 0) and Jacobian entries (``inequality_pattern``)."""
        return Evaluation.empty()

    # --- algorithm hints -----------------------------------------------------------------
    @abstractmethod
    def trust_groups(self) -> list[TrustGroup]:
        """The trust-region blocks."""

    @abstractmethod
    def initial_guess(self) -> np.ndarray:
        """The first reference point z0 (scaled)."""

    def default_virtual_control_weight(self) -> float:
        """lambda when the settings leave it open (``virtual_control_weight: auto``): a fixed
        DEFAULT_VIRTUAL_CONTROL_WEIGHT, not computed from this problem. A subclass may size it to
        itself (no problem here does)."""
        return DEFAULT_VIRTUAL_CONTROL_WEIGHT

    def feasibility_tolerances(self) -> tuple | None:
        """Per-row tolerances (eq, ineq), scaled units, within which a point counts as meeting
        the non-convex constraints (|h| <= eq, s <= ineq): what the problem's users will
        check, so that "converged" means it. None: the settings' scalar tolerance for all."""
        return None
