"""What the SCvx loop measures at a point: the merit J(z) and the violation of the non-convex
constraints against their tolerances (the formulas in companion.scvx.solver's docstring)."""

from __future__ import annotations

import numpy as np

from companion.scvx.problem import Evaluation, ScvxProblem


def merit(
    problem: ScvxProblem,
    z: np.ndarray,
    weight: float,
    evaluations: tuple[Evaluation, Evaluation] | None = None,
) -> tuple[float, float]:
    """J(z) and the max non-linear violation at z (from ``evaluations`` at z, if given)."""
    eq, ineq = evaluations if evaluations is not None else (problem.equalities(z), problem.inequalities(z))
    defects, excess = np.abs(eq.values), np.maximum(ineq.values, 0.0)
    worst = max(defects.max(initial=0.0), excess.max(initial=0.0))
    return problem.cost(z) + weight * (defects.sum() + excess.sum()), float(worst)


def violation_ratio(eq: np.ndarray, ineq: np.ndarray, tolerances: tuple | None, scalar: float) -> float:
    """max over rows of violation / tolerance (<= 1: within tolerance); ``eq``, ``ineq`` are
    the rows' values h(z), s(z), or the virtual control of a subproblem solution."""
    eq_tol, in_tol = tolerances if tolerances is not None else (scalar, scalar)
    r_eq = np.abs(np.asarray(eq, float)) / eq_tol
    r_in = np.maximum(np.asarray(ineq, float), 0.0) / in_tol
    return float(max(r_eq.max(initial=0.0), r_in.max(initial=0.0)))
