"""The SCvx loop's data: what it reports (:class:`IterationRecord` per subproblem solve,
:class:`ScvxResult` at the end) and what it carries from one step to the next
(:class:`ScvxState`). Plain data, no algorithm: the rules are in companion.scvx.solver."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.scvx.convex.base import SubproblemSolution
from companion.scvx.problem import Evaluation


@dataclass(frozen=True)
class IterationRecord:
    iteration: int  # 1-based count of subproblem solves
    cost: float  # convex cost of the subproblem's solution z*
    merit: float  # J(z*) (penalised non-linear cost)
    predicted_decrease: float  # J(zr) - L(z*) (a correction: of the step it corrects)
    actual_decrease: float  # J(zr) - J(z*)
    virtual_control: float  # ||nu||_1 of the subproblem solution
    defect: float  # max non-linear violation at z*, scaled units
    trust_region: float  # radius used for this solve
    rho: float
    accepted: bool
    solver_time_s: float
    wall_time_s: float
    status: str
    #: "step" (a trust-region step), "polish" (a step taken at convergence to remove a
    #: linearisation error) or "restoration" (the restoration step after a rejected step, or
    #: the one that finishes a converged cost)
    kind: str = "step"
    #: how much of the radius the step used: max over trust blocks of |dz| / (factor x radius)
    #: (1: it reached the boundary)
    step: float = math.nan

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


#: Called with each record as the loop makes it (progress lines, the daemon's log).
IterationCallback = Callable[[IterationRecord], None]


@dataclass
class ScvxResult:
    z: np.ndarray  # the final (last accepted) point, scaled
    converged: bool
    reason: str
    iterations: int
    history: list[IterationRecord] = field(default_factory=list)
    max_violation: float = math.inf  # max non-linear violation at z, scaled units
    #: z meets the non-linear constraints within the problem's tolerances (max violation /
    #: tolerance <= 1, see ScvxProblem.feasibility_tolerances)
    feasible: bool = False
    wall_time_s: float = 0.0
    iterates: list[np.ndarray] = field(default_factory=list)  # each subproblem's solution
    #: converged in cost at a point that misses the non-linear constraints by a linearisation
    #: error, its finishing restoration left to the caller (ScvxSettings.finish_restoration)
    restoration_due: bool = False


@dataclass
class Pending:
    """A restoration step to take next: from ``z`` (with its evaluation), the frozen trust
    groups held, radius ``radius``. ``purpose`` "correct": the rescue of the rejected trial
    step z, judged against its prediction; "finish": the cost has converged and only the
    non-linear constraints are left to meet."""

    purpose: str
    z: np.ndarray
    evaluation: tuple[Evaluation, Evaluation]
    predicted: float  # the trial's predicted decrease (J(zr) - L(z*))
    rho: float  # the trial's rho
    step: float  # the trial's step length (fraction of the radius)
    radius: float  # for the restoration solve


@dataclass
class ScvxState:
    """Everything the SCvx loop carries from one step to the next. Plain data: a caller may
    keep it, inspect it, stop stepping (a deadline, an abort) and resume later."""

    #: the reference point: the last accepted one (the lowest merit so far, but after a step
    #: taken by the filter)
    z_ref: np.ndarray
    ref_eval: tuple[Evaluation, Evaluation]  # h, s and their Jacobians at z_ref
    j_ref: float  # J(z_ref)
    viol_ref: float  # max non-linear violation at z_ref
    radius: float
    weight: float  # lambda
    #: z_ref has been judged by the merit (False: the initial guess, which need not meet the
    #: convex constraints; its first solution is then always taken)
    judged: bool
    convex: bool  # nothing to linearise: one solve
    iterations: int = 0  # subproblem solves so far
    failures: int = 0  # consecutive failed solves
    polishes: int = 0
    pending: Pending | None = None  # a restoration step to take next
    failed_finishes: int = 0  # finishing restorations that did not meet the constraints
    #: (violation, cost) of the references that filter-taken steps left behind
    filter: list[tuple[float, float]] = field(default_factory=list)
    filtered: int = 0  # steps taken by the filter
    restoration_due: bool = False  # see ScvxResult.restoration_due
    done: bool = False
    converged: bool = False
    reason: str = ""
    history: list[IterationRecord] = field(default_factory=list)
    iterates: list[np.ndarray] = field(default_factory=list)
    elapsed_s: float = 0.0  # time spent in step() so far
    last_step_s: float = 0.0  # wall time of the last step()
    longest_step_s: float = 0.0  # of the longest step() (run's deadline test)


def make_record(
    k: int,
    sol: SubproblemSolution,
    cost: float,
    j_new: float,
    predicted: float,
    actual: float,
    viol: float,
    radius: float,
    rho: float,
    accepted: bool,
    kind: str = "step",
    step: float = math.nan,
) -> IterationRecord:
    """The record of solve ``k``: its solution ``sol`` and how it was judged."""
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
        kind=kind,
        step=float(step),
    )


def failed_record(
    k: int, sol: SubproblemSolution, radius: float, predicted: float = math.nan, kind: str = "step"
) -> IterationRecord:
    """The record of solve ``k`` that gave no usable point (non-finite z): nothing measured."""
    nan = math.nan
    return make_record(k, sol, nan, nan, predicted, nan, nan, radius, nan, False, kind)
