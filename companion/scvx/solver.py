"""The SCvx loop (Mao, Szmuk, Acikmese, CDC 2016; seed section 2).

Penalised non-linear cost of a point z (the merit function)::

    J(z) = cost(z) + lambda * ( ||h(z)||_1 + sum(max(s(z), 0)) )

and of the subproblem's solution, the linear model's prediction::

    L(z*) = cost(z*) + lambda * ( ||nu_h||_1 + sum(nu_s) )

rho = (J(zr) - J(z*)) / (J(zr) - L(z*)) decides acceptance and the trust-region update (see
ScvxSettings). The loop stops, converged, when the predicted decrease J(zr) - L(z*) falls below
the tolerance. Convergence says nothing about feasibility (the seed warns SCvx can converge to
an infeasible point): the result reports the non-linear constraint violation separately
(``feasible``, ``max_violation``), judged against the problem's own per-row tolerances.

One refinement of the stopping rule: when the model sees nothing left to gain but the point
still misses the non-linear constraints by what is left of the linearisation error of the last
step (the model met them without virtual control), the loop takes up to ``max_polish_steps``
more steps from it, each with the radius shrunk (the error is second order in the step),
before it stops. Without them a "converged" point can miss a 1e-6 m/s defect check by its last
step's second-order term.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import numpy as np

from companion.scvx.problem import Evaluation, ScvxProblem
from companion.scvx.settings import ScvxSettings
from companion.scvx.subproblem import ConvexSubproblem, SubproblemSolution, subproblem_for

__all__ = ["ConvexSubproblem", "subproblem_for", "IterationRecord", "ScvxResult", "merit", "solve"]


@dataclass(frozen=True)
class IterationRecord:
    iteration: int  # 1-based count of subproblem solves
    cost: float  # convex cost of the subproblem's solution z*
    merit: float  # J(z*) (penalised non-linear cost)
    predicted_decrease: float  # J(zr) - L(z*)
    actual_decrease: float  # J(zr) - J(z*)
    virtual_control: float  # ||nu||_1 of the subproblem solution
    defect: float  # max non-linear violation at z*, scaled units
    trust_region: float  # radius used for this solve
    rho: float
    accepted: bool
    solver_time_s: float
    wall_time_s: float
    status: str

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class ScvxResult:
    z: np.ndarray  # the final (last accepted) point, scaled
    converged: bool
    reason: str
    iterations: int
    history: List[IterationRecord] = field(default_factory=list)
    max_violation: float = math.inf  # max non-linear violation at z, scaled units
    #: z meets the non-linear constraints within the problem's tolerances (max violation /
    #: tolerance <= 1, see ScvxProblem.feasibility_tolerances)
    feasible: bool = False
    wall_time_s: float = 0.0
    iterates: List[np.ndarray] = field(default_factory=list)  # each subproblem's solution


def merit(problem: ScvxProblem, z: np.ndarray, weight: float,
          evaluations: Optional[tuple[Evaluation, Evaluation]] = None) -> tuple[float, float]:
    """J(z) and the max non-linear violation at z (from ``evaluations`` at z, if given)."""
    eq, ineq = evaluations if evaluations is not None else (problem.equalities(z), problem.inequalities(z))
    defects, excess = np.abs(eq.values), np.maximum(ineq.values, 0.0)
    worst = max(defects.max(initial=0.0), excess.max(initial=0.0))
    return problem.cost(z) + weight * (defects.sum() + excess.sum()), float(worst)


IterationCallback = Callable[[IterationRecord], None]


def violation_ratio(eq: np.ndarray, ineq: np.ndarray, tolerances: Optional[tuple], scalar: float) -> float:
    """max over rows of violation / tolerance (<= 1: within tolerance); ``eq``, ``ineq`` are
    the rows' values h(z), s(z), or the virtual control of a subproblem solution."""
    eq_tol, in_tol = tolerances if tolerances is not None else (scalar, scalar)
    r_eq = np.abs(np.asarray(eq, float)) / eq_tol
    r_in = np.maximum(np.asarray(ineq, float), 0.0) / in_tol
    return float(max(r_eq.max(initial=0.0), r_in.max(initial=0.0)))


def solve(
    problem: ScvxProblem,
    settings: ScvxSettings = ScvxSettings(),
    z0: Optional[np.ndarray] = None,
    subproblem: Optional[ConvexSubproblem] = None,
    on_iteration: Optional[IterationCallback] = None,
) -> ScvxResult:
    """Run SCvx from z0 (default: the problem's initial guess) until convergence or the limit."""
    start = time.perf_counter()
    sub = subproblem or subproblem_for(problem, norm=settings.trust_region_norm)
    weight = settings.virtual_control_weight or problem.virtual_control_weight()
    z_ref = np.array(problem.initial_guess() if z0 is None else z0, dtype=float)
    # The functions and Jacobians at a point serve both its merit and, once it is the
    # reference, its linearisation: evaluate each point once.
    ref_eval = (problem.equalities(z_ref), problem.inequalities(z_ref))
    j_ref, viol_ref = merit(problem, z_ref, weight, ref_eval)
    convex = problem.equality_pattern.n_rows + problem.inequality_pattern.n_rows == 0
    # A problem with nothing to linearise is solved exactly in one go: no trust region.
    radius = 1e6 if convex else settings.trust_region
    history: List[IterationRecord] = []
    iterates: List[np.ndarray] = []
    converged, reason = False, f"no convergence in {settings.max_iterations} iterations"
    failures = polishes = 0
    tolerances = problem.feasibility_tolerances()

    def ratio(evaluation) -> float:
        return violation_ratio(evaluation[0].values, evaluation[1].values, tolerances, settings.feasibility_tolerance)

    for k in range(1, settings.max_iterations + 1):
        sol: SubproblemSolution = sub.solve(z_ref, *ref_eval, radius, weight)
        if not np.all(np.isfinite(sol.z)):
            history.append(_record(k, sol, math.nan, math.nan, math.nan, math.nan, math.nan, radius, math.nan, False))
            _notify(on_iteration, history[-1])
            failures += 1
            # An infeasible first subproblem means the convex constraints alone cannot be met.
            # Later, a numerical failure (tiny radius, ill-conditioning) is treated as a
            # rejected step; three in a row end the solve.
            if k == 1 or failures >= 3:
                reason = f"convex subproblem failed at iteration {k}: {sol.status}"
                break
            radius = max(radius / settings.shrink, settings.min_trust_region)
            continue
        failures = 0
        iterates.append(sol.z)
        new_eval = (problem.equalities(sol.z), problem.inequalities(sol.z))
        j_new, viol_new = merit(problem, sol.z, weight, new_eval)
        predicted = j_ref - sol.linear_cost
        actual = j_ref - j_new
        if convex:  # e.g. a fixed-final-time problem without couplings: the CMETP
            history.append(_record(k, sol, problem.cost(sol.z), j_new, predicted, actual, viol_new, radius, 1.0, True))
            _notify(on_iteration, history[-1])
            z_ref, j_ref, viol_ref, ref_eval = sol.z, j_new, viol_new, new_eval
            converged, reason = True, "converged (convex problem: one solve)"
            break
        if k == 1 and not settings.initial_guess_feasible:
            # The initial guess need not satisfy the convex constraints, so J(z0) is no yardstick:
            # the first solution (which does) is taken as the first reference.
            history.append(_record(k, sol, problem.cost(sol.z), j_new, predicted, actual, viol_new, radius, math.nan, True))
            _notify(on_iteration, history[-1])
            z_ref, j_ref, viol_ref, ref_eval = sol.z, j_new, viol_new, new_eval
            continue
        inaccurate = sol.status != "optimal"
        if predicted <= settings.tolerance and not inaccurate:
            # The model sees no further decrease: converged. Take z* if it is no worse.
            # (An inaccurate solve never declares convergence: its prediction is not trusted.)
            rho = actual / predicted if predicted > 0 else 1.0
            accept = actual >= -settings.tolerance
            history.append(_record(k, sol, problem.cost(sol.z), j_new, predicted, actual, viol_new, radius, rho, accept))
            _notify(on_iteration, history[-1])
            if accept:
                z_ref, j_ref, viol_ref, ref_eval = sol.z, j_new, viol_new, new_eval
            left = ratio(ref_eval)
            if left <= 1.0:
                converged, reason = True, "converged"
                break
            # The model removed (nearly) all of it without virtual control: what is left is the
            # last step's linearisation error, not an infeasible point.
            nu = violation_ratio(sol.nu_eq, sol.nu_ineq, tolerances, settings.feasibility_tolerance)
            model_met = nu <= max(1.0, 0.1 * left)
            if model_met and polishes < settings.max_polish_steps:
                # a linearisation error, not an infeasible point: step again, with a smaller
                # radius (the error of a step is second order in its length)
                polishes += 1
                radius = max(radius / settings.shrink, settings.min_trust_region)
                continue
            converged = True
            reason = (f"converged to an infeasible point: non-linear constraints violated by up to "
                      f"{left:.3g} x their tolerance"
                      + (f" (a linearisation error left after {polishes} polishing steps)" if model_met
                         else " (virtual control left)"))
            break
        rho = actual / predicted if predicted > 0 else -math.inf
        accept = rho >= settings.rho0
        history.append(_record(k, sol, problem.cost(sol.z), j_new, predicted, actual, viol_new, radius, rho, accept))
        _notify(on_iteration, history[-1])
        if accept:
            z_ref, j_ref, viol_ref, ref_eval = sol.z, j_new, viol_new, new_eval
        if rho < settings.rho1:
            radius = radius / settings.shrink
        elif rho >= settings.rho2:
            radius = radius * settings.grow
        # Mao et al.: the radius is kept within [r_min, r_max] and the loop goes on
        radius = min(max(radius, settings.min_trust_region), settings.max_trust_region)

    return ScvxResult(
        z=z_ref,
        converged=converged,
        reason=reason,
        iterations=len(history),
        history=history,
        max_violation=viol_ref,
        feasible=ratio(ref_eval) <= 1.0,
        wall_time_s=time.perf_counter() - start,
        iterates=iterates,
    )


def _record(k, sol, cost, j_new, predicted, actual, viol, radius, rho, accepted) -> IterationRecord:
    vc = float(np.abs(sol.nu_eq).sum() + sol.nu_ineq.sum())
    return IterationRecord(
        iteration=k,
        cost=float(cost),
        merit=float(j_new),
        predicted_decrease=float(predicted),
        actual_decrease=float(actual),
        virtual_control=vc,
        defect=float(viol),
        trust_region=float(radius),
        rho=float(rho),
        accepted=bool(accepted),
        solver_time_s=float(sol.solver_time_s),
        wall_time_s=float(sol.wall_time_s),
        status=sol.status,
    )


def _notify(callback: Optional[IterationCallback], record: IterationRecord) -> None:
    if callback is not None:
        callback(record)
