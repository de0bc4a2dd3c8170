"""What every convex backend shares: the solution record, the interface and the build counts."""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from companion.scvx.problem import Evaluation, ScvxProblem

#: The backends by name; "direct" is the default (see companion.scvx.subproblem).
BACKENDS = ("direct", "cvxpy")

#: Clarabel's options on both backends:
#:
#: * iterative refinement off saves ~40 % of the solve and still meets the plan's 1e-6 m defect
#:   tolerance by orders of magnitude (tests check the defects of every returned plan);
#: * one thread. Clarabel picks faer's supernodal factorisation for the larger KKT systems (its
#:   "auto" rule: factor flops / factor nonzeros >= 40, which separated fleets of 9-10 vehicles
#:   and more reach), and faer then takes every core. On the companion computer the setpoint
#:   stream and the MAVLink links need a core, and on this 2-core machine the threads lose
#:   anyway: the 10-, 12- and 16-vehicle swaps (N = 30) plan in 2.7 / 3.4-4.7 / 6.0-7.2 s on
#:   one thread (across runs) against 6.0 / 7.9 / 10.9 s on all. Smaller problems get QDLDL,
#:   which is single-threaded: their plans are the same to the bit.
CLARABEL_OPTIONS = {"iterative_refinement_enable": False, "max_threads": 1}


@dataclass
class SubproblemSolution:
    z: np.ndarray
    nu_eq: np.ndarray
    nu_ineq: np.ndarray
    linear_cost: float  # cost(z) + lambda * (|nu_eq|_1 + sum nu_ineq): the model's prediction
    status: str
    solver_time_s: float  # time reported by the solver itself
    wall_time_s: float  # everything in solve(): data update + mapping + solver + unpacking
    #: our share of wall_time_s before the solver runs: new values into the solver's data
    #: (direct: Jacobian scatter, offsets, bounds; cvxpy: parameter values and cvxpy's
    #: parameter-to-data mapping, its "compilation")
    assembly_time_s: float = math.nan
    #: the solver's primal - dual objective gap (the subproblem's objective units: scaled merit)
    #: when it met its primal and dual feasibility tolerances in full; nan when it did not, or
    #: does not say. An "optimal_inaccurate" end with a small gap is one whose only shortfall
    #: is the last digits of the gap (companion.scvx.steps.ScvxSteps._trusted).
    gap: float = math.nan


@runtime_checkable
class ConvexBackend(Protocol):
    """One built convex subproblem for one problem structure.

    Construction builds it (``Backend(problem, norm=..., solver=...)``): everything that depends
    on the structure only. ``bind`` points it at another problem of the same structure_key
    (instance numbers only), ``solve`` solves it linearised at ``z_ref``, with ``proximal`` x
    ``||z - z_ref||^2`` over the trust region's variables added to its objective (not to the
    linear cost it reports: ScvxSettings.proximal_weight says why). A built backend is state:
    use it from one thread at a time.
    """

    name: str
    problem: ScvxProblem

    def bind(self, problem: ScvxProblem) -> ConvexBackend: ...

    def solve(
        self,
        z_ref: np.ndarray,
        eq: Evaluation,
        ineq: Evaluation,
        radius: float,
        weight: float,
        radius_factors: dict[str, float] | None = None,
        proximal: float = 0.0,
    ) -> SubproblemSolution: ...


class BuildCounter:
    """Thread-safe counts of built subproblems per backend, and of cvxpy problems built."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter = Counter()

    def add(self, what: str) -> None:
        with self._lock:
            self._counts[what] += 1

    def __getitem__(self, what: str) -> int:
        with self._lock:
            return self._counts[what]

    @property
    def subproblems(self) -> int:
        """Subproblems built, every backend together."""
        with self._lock:
            return sum(self._counts[b] for b in BACKENDS)


#: Process-wide counts: BUILDS["direct"], BUILDS["cvxpy"], BUILDS["cvxpy_problem"] (cvxpy Problem
#: objects the subproblem code constructed), BUILDS.subproblems.
BUILDS = BuildCounter()


def trust_radius(group, radius: float, radius_factors: dict[str, float] | None) -> float:
    factor = group.factor if radius_factors is None else radius_factors.get(group.name, group.factor)
    return max(factor * radius, 0.0)
