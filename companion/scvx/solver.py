"""The SCvx loop (Mao, Szmuk, Acikmese, CDC 2016; seed section 2), as an engine a caller steps.

Penalised non-linear cost of a point z (the merit function)::

    J(z) = cost(z) + lambda * ( ||h(z)||_1 + sum(max(s(z), 0)) )

and of the subproblem's solution, the linear model's prediction::

    L(z*) = cost(z*) + lambda * ( ||nu_h||_1 + sum(nu_s) )

rho = (J(zr) - J(z*)) / (J(zr) - L(z*)) decides acceptance and the trust-region update (see
ScvxSettings). Convergence says nothing about feasibility (the seed warns SCvx can converge to
an infeasible point): the result reports the non-linear constraint violation separately
(``feasible``, ``max_violation``), judged against the problem's own per-row tolerances.

The loop stops, converged, when

* the predicted decrease J(zr) - L(z*) falls below ``tolerance`` (Mao et al.), or
* an acceptable step that the trust region did not hold back is predicted to lower the merit,
  and lowers the cost, by less than ``tolerance + relative_tolerance x |J|`` and lands on (or
  is restored to) a point that meets the non-linear constraints. With the absolute test alone
  the random swaps of tools/bench.py took p90 23 / max 31 iterations (15 / 23 with it) and rod
  pairs up to 44 (21), stepping on after the flight time had settled to chase merit within the
  verifier's tolerances. The predicted-merit part keeps it from stopping after a step that
  mostly removed violation (the model at a point far from feasible sees little of the cost it
  could still gain: stopping there cost a swap 3 % of its flight time).

Refinements of Mao et al.'s update, each against a measured stall (README, "How the planner
works"):

* **Restoration.** A free-time problem's only bilinear terms are its time step times velocity
  and thrust: with the time step held the dynamics are linear, and a step then meets them
  exactly. A rejected step is followed by a restoration step from it (linearised at the trial
  point, ``frozen_groups`` held, inside the trial's own length) and the restored point is judged
  against the trial's prediction. Measured on an 8-vehicle swap: from an exactly feasible point
  a step that shortens T by 0.2 % leaves 11 x its gain in L1 defects (the re-timing error, summed
  over every interval of every vehicle), so rho = -10 and Mao et al.'s rule cut the radius to
  1e-3; the restored point keeps the whole gain (rho = 1.000).
* **Filter.** A rejected step that lowers the cost, with its violation (times lambda) within
  ``filter_ratio`` x the gain and not dominated by an earlier (violation, cost) pair, is taken
  as the new reference without its restoration, at most ``filter_steps`` times per solve (the
  next step removes what it left, and the finish restores the rest): a filter in the sense of
  Fletcher and Leyffer, which saves a restoration solve per step in the swaps.
* **Rejection cuts from the step, not from the radius.** A rejected step that did not reach the
  trust-region boundary is followed by a radius below that step's own length: halving a radius
  the step never touched repeats the same step (the same predicted decrease, eleven times).

The polish steps: when the model sees nothing left to gain but the point still misses the
non-linear constraints by what is left of the linearisation error of the last step (the model
met them without virtual control), the loop takes up to ``max_polish_steps`` more steps from
it, each with the radius shrunk below the last step (the error is second order in the step),
before it stops.

The loop is an engine over an explicit state (after OpenSCvx's Algorithm.step /
AlgorithmState): :meth:`ScvxEngine.start` makes a :class:`ScvxState`, :meth:`ScvxEngine.step`
does one subproblem solve and its update, :meth:`ScvxEngine.run` steps until done, a deadline
or an abort, and :meth:`ScvxEngine.result` reads the current reference out of a state. A state
that stopped early resumes where it stopped and reaches the same answer; :func:`solve` is one
``run`` from ``start``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.scvx.problem import Evaluation, ScvxProblem
from companion.scvx.settings import ScvxSettings
from companion.scvx.subproblem import ConvexSubproblem, SubproblemSolution, subproblem_for

__all__ = [
    "ConvexSubproblem",
    "subproblem_for",
    "IterationRecord",
    "ScvxResult",
    "ScvxState",
    "ScvxEngine",
    "merit",
    "solve",
]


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
    #: "step" (a trust-region step), "correction" (the second-order correction of the step
    #: before it) or "polish" (a step taken at convergence to remove a linearisation error)
    kind: str = "step"
    #: how much of the radius the step used: max over trust blocks of |dz| / (factor x radius)
    #: (1: it reached the boundary)
    step: float = math.nan

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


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


#: A point whose worst violation is within this many times its tolerance is left to the next
#: ordinary step rather than restored (see ScvxEngine._step).
NEAR_FEASIBLE = 10.0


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


IterationCallback = Callable[[IterationRecord], None]


def violation_ratio(eq: np.ndarray, ineq: np.ndarray, tolerances: tuple | None, scalar: float) -> float:
    """max over rows of violation / tolerance (<= 1: within tolerance); ``eq``, ``ineq`` are
    the rows' values h(z), s(z), or the virtual control of a subproblem solution."""
    eq_tol, in_tol = tolerances if tolerances is not None else (scalar, scalar)
    r_eq = np.abs(np.asarray(eq, float)) / eq_tol
    r_in = np.maximum(np.asarray(ineq, float), 0.0) / in_tol
    return float(max(r_eq.max(initial=0.0), r_in.max(initial=0.0)))


@dataclass
class _Pending:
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
    pending: _Pending | None = None  # a restoration step to take next
    failed_finishes: int = 0  # finishing restorations that did not meet the constraints
    #: (violation, cost) of the references that filter-taken steps left behind
    filter: list[tuple[float, float]] = field(default_factory=list)
    filtered: int = 0  # steps taken by the filter
    done: bool = False
    converged: bool = False
    reason: str = ""
    history: list[IterationRecord] = field(default_factory=list)
    iterates: list[np.ndarray] = field(default_factory=list)
    elapsed_s: float = 0.0  # time spent in step() so far
    last_step_s: float = 0.0  # wall time of the last step()
    longest_step_s: float = 0.0  # of the longest step() (run's deadline test)


class ScvxEngine:
    """SCvx on one problem and one (cached, canonicalised) subproblem.

    ``step(state)`` is one subproblem solve and its update; ``run(state, deadline, abort)``
    steps until the loop is done, the deadline (``time.monotonic()`` seconds) would be passed
    by one more step, or ``abort()`` returns True. ``result(state)`` is the state's best point
    (the reference: the last accepted one); ``converged`` is False until the loop ends so.
    """

    def __init__(
        self,
        problem: ScvxProblem,
        settings: ScvxSettings = ScvxSettings(),
        subproblem: ConvexSubproblem | None = None,
        on_iteration: IterationCallback | None = None,
    ):
        self.problem = problem
        self.settings = settings
        self.sub = subproblem or subproblem_for(problem, norm=settings.trust_region_norm)
        self.on_iteration = on_iteration
        self.tolerances = problem.feasibility_tolerances()
        self._groups = problem.trust_groups()

    # --- state ---------------------------------------------------------------------------
    def start(self, z0: np.ndarray | None = None) -> ScvxState:
        """The state before the first solve, from z0 (default: the problem's initial guess)."""
        problem, settings = self.problem, self.settings
        weight = settings.virtual_control_weight or problem.virtual_control_weight()
        z_ref = np.array(problem.initial_guess() if z0 is None else z0, dtype=float)
        # The functions and Jacobians at a point serve both its merit and, once it is the
        # reference, its linearisation: evaluate each point once.
        ref_eval = (problem.equalities(z_ref), problem.inequalities(z_ref))
        j_ref, viol_ref = merit(problem, z_ref, weight, ref_eval)
        convex = problem.equality_pattern.n_rows + problem.inequality_pattern.n_rows == 0
        # A problem with nothing to linearise is solved exactly in one go: no trust region.
        radius = 1e6 if convex else settings.trust_region
        return ScvxState(
            z_ref=z_ref,
            ref_eval=ref_eval,
            j_ref=j_ref,
            viol_ref=viol_ref,
            radius=radius,
            weight=weight,
            judged=settings.initial_guess_feasible,
            convex=convex,
        )

    def result(self, state: ScvxState) -> ScvxResult:
        """The state's reference as a result; ``converged`` only once the loop has ended so."""
        converged = state.done and state.converged
        reason = state.reason or f"stopped after {state.iterations} iterations (not converged)"
        return ScvxResult(
            z=state.z_ref,
            converged=converged,
            reason=reason,
            iterations=len(state.history),
            history=list(state.history),
            max_violation=state.viol_ref,
            feasible=self._ratio(state.ref_eval) <= 1.0,
            wall_time_s=state.elapsed_s,
            iterates=list(state.iterates),
        )

    def run(
        self, state: ScvxState, deadline: float | None = None, abort: Callable[[], bool] | None = None
    ) -> ScvxResult:
        """Step until done; or until ``abort()`` is true; or until one more step (as long as
        the longest so far) would end after ``deadline`` (a ``time.monotonic()`` time). Then
        the result; the state can be run again to resume."""
        while not state.done:
            if abort is not None and abort():
                state.reason = f"aborted after {state.iterations} iterations (not converged)"
                break
            if deadline is not None and time.monotonic() + state.longest_step_s > deadline:
                state.reason = f"stopped at the deadline after {state.iterations} iterations (not converged)"
                break
            self.step(state)
        return self.result(state)

    # --- one step ------------------------------------------------------------------------
    def step(self, state: ScvxState) -> IterationRecord | None:
        """One subproblem solve and its update of ``state``; the record (None when done)."""
        if state.done:
            return None
        start = time.perf_counter()
        state.reason = ""  # an earlier stop (deadline, abort) is over once stepping resumes
        if state.iterations >= self.settings.max_iterations:
            self._finish(state, False, f"no convergence in {self.settings.max_iterations} iterations")
            record = None
        elif state.pending is not None:
            record = self._restore(state)
        else:
            record = self._step(state)
        if not state.done and state.iterations >= self.settings.max_iterations:
            # the limit is reached with this solve (a pending correction is not taken)
            self._finish(state, False, f"no convergence in {self.settings.max_iterations} iterations")
        state.last_step_s = time.perf_counter() - start
        state.longest_step_s = max(state.longest_step_s, state.last_step_s)
        state.elapsed_s += state.last_step_s
        return record

    def _step(self, state: ScvxState) -> IterationRecord:
        problem, s = self.problem, self.settings
        state.iterations += 1
        k = state.iterations
        radius = state.radius
        sol: SubproblemSolution = self._solve(state.z_ref, state.ref_eval, radius, state.weight)
        if not np.all(np.isfinite(sol.z)):
            rec = _record(k, sol, math.nan, math.nan, math.nan, math.nan, math.nan, radius, math.nan, False)
            self._emit(state, rec)
            state.failures += 1
            # An infeasible first subproblem means the convex constraints alone cannot be met.
            # Later, a numerical failure (tiny radius, ill-conditioning) is treated as a
            # rejected step; three in a row end the solve.
            if k == 1 or state.failures >= 3:
                self._finish(state, False, f"convex subproblem failed at iteration {k}: {sol.status}")
            else:
                state.radius = max(radius / s.shrink, s.min_trust_region)
            return rec
        state.failures = 0
        state.iterates.append(sol.z)
        new_eval = (problem.equalities(sol.z), problem.inequalities(sol.z))
        j_new, viol_new = merit(problem, sol.z, state.weight, new_eval)
        predicted = state.j_ref - sol.linear_cost
        actual = state.j_ref - j_new
        used = self._step_length(sol.z, state.z_ref, radius)
        kind = "polish" if state.polishes else "step"

        def record(rho, accepted):
            rec = _record(
                k,
                sol,
                problem.cost(sol.z),
                j_new,
                predicted,
                actual,
                viol_new,
                radius,
                rho,
                accepted,
                kind=kind,
                step=used,
            )
            self._emit(state, rec)
            return rec

        if state.convex:  # e.g. a fixed-final-time problem without couplings: the CMETP
            rec = record(1.0, True)
            self._take(state, sol.z, new_eval, j_new, viol_new)
            self._finish(state, True, "converged (convex problem: one solve)")
            return rec
        if not state.judged:
            # The initial guess need not satisfy the convex constraints, so J(z0) is no yardstick:
            # the first solution (which does) is taken as the first reference.
            rec = record(math.nan, True)
            self._take(state, sol.z, new_eval, j_new, viol_new)
            state.judged = True
            return rec
        inaccurate = sol.status != "optimal"
        if predicted <= s.tolerance and not inaccurate:
            # The model sees no further decrease: converged. Take z* if it is no worse (and,
            # when zr meets the constraints, meets them too).
            # (An inaccurate solve never declares convergence: its prediction is not trusted.)
            rho = actual / predicted if predicted > 0 else 1.0
            accept = actual >= -s.tolerance and (
                self._ratio(new_eval) <= 1.0 or self._ratio(state.ref_eval) > 1.0
            )
            rec = record(rho, accept)
            if accept:
                self._take(state, sol.z, new_eval, j_new, viol_new)
            self._converge_or_polish(state, sol, used)
            return rec
        rho = actual / predicted if predicted > 0 else -math.inf
        if inaccurate:
            pass  # judged as it is: no finish, no filter, no restoration from an untrusted solve
        elif (
            rho >= s.rho0
            and state.failed_finishes < 2
            and self._cost_converged(state, sol.z, used, predicted)
        ):
            # The cost has converged (an acceptable step, not held back by the radius, that
            # changes it by less than the relative tolerance): done if z* meets the non-linear
            # constraints, else one restoration step from it to meet them.
            rec = record(rho, True)
            self._take(state, sol.z, new_eval, j_new, viol_new)
            left = self._ratio(state.ref_eval)
            if left <= 1.0:
                self._finish(state, True, "converged")
            elif s.restoration and left > NEAR_FEASIBLE:
                # (nearer than that, the next step meets them as well, and a restoration's own
                # residue is at the solver's precision: whether it passes is then the backend's
                # arithmetic, not the method's)
                state.pending = _Pending(
                    "finish", state.z_ref, state.ref_eval, predicted, rho, used, radius * min(used, 1.0)
                )
            return rec
        elif rho < s.rho0 and self._filter_takes(state, sol.z, j_new):
            rec = record(rho, True)
            f_ref = problem.cost(state.z_ref)
            state.filter.append(((state.j_ref - f_ref) / state.weight, f_ref))
            state.filtered += 1
            self._take(state, sol.z, new_eval, j_new, viol_new)
            return rec
        elif rho < s.rho0 and s.restoration and predicted > 0:
            # judged after its restoration (the next solve)
            rec = record(rho, False)
            state.pending = _Pending(
                "correct", sol.z, new_eval, predicted, rho, used, radius * min(used, 1.0)
            )
            return rec
        accept = rho >= s.rho0
        rec = record(rho, accept)
        converged = (
            accept
            and not inaccurate
            and self._ratio(new_eval) <= 1.0
            and self._cost_converged(state, sol.z, used, predicted)
        )
        if accept:
            self._take(state, sol.z, new_eval, j_new, viol_new)
        self._update_radius(state, rho, used)
        if converged:  # a feasible point, and the step changed the cost by next to nothing
            self._finish(state, True, "converged")
        return rec

    def _restore(self, state: ScvxState) -> IterationRecord:
        """The restoration step: linearised at the pending point, the frozen groups held (a
        free-time problem's time step: then its dynamics are linear and the step meets them
        exactly), inside the pending radius. For a correction the restored point is judged
        against the trial's prediction: taken if rho >= rho0 (converged if it meets the
        constraints and the two steps changed the cost by next to nothing), else the radius is
        cut as for a rejection. For a finish it is taken, converged, if it meets the constraints
        at no more cost than the converged one."""
        problem, s = self.problem, self.settings
        pend, state.pending = state.pending, None
        state.iterations += 1
        k = state.iterations
        frozen = {name: 0.0 for name in s.frozen_groups}
        sol = self._solve(pend.z, pend.evaluation, pend.radius, state.weight, radius_factors=frozen)
        finite = np.all(np.isfinite(sol.z))
        if finite:
            state.iterates.append(sol.z)
            new_eval = (problem.equalities(sol.z), problem.inequalities(sol.z))
            j_new, viol_new = merit(problem, sol.z, state.weight, new_eval)
            actual = state.j_ref - j_new
            rho = actual / pend.predicted if pend.predicted > 0 else math.nan
            used = self._step_length(sol.z, state.z_ref, state.radius)
            # judged by the true functions at the point: an "inaccurate" end of a small step
            # (Clarabel's insufficient progress) is as good as its point
            good = sol.status in ("optimal", "optimal_inaccurate")
        else:
            new_eval, good = None, False
            j_new = viol_new = actual = rho = used = math.nan
        if pend.purpose == "finish":
            # the constraints met, at no more cost than the converged cost allows
            c_ref = problem.cost(state.z_ref)
            accept = (
                good
                and self._ratio(new_eval) <= 1.0
                and problem.cost(sol.z) <= c_ref + s.tolerance + s.relative_tolerance * abs(c_ref)
            )
        else:
            accept = good and rho >= s.rho0
        rec = _record(
            k,
            sol,
            problem.cost(sol.z) if finite else math.nan,
            j_new,
            pend.predicted,
            actual,
            viol_new,
            pend.radius,
            rho,
            accept,
            kind="restoration",
            step=used,
        )
        self._emit(state, rec)
        if pend.purpose == "finish":
            if accept:
                self._take(state, sol.z, new_eval, j_new, viol_new)
                self._finish(state, True, "converged")
            else:
                state.failed_finishes += 1
                self._update_radius(state, -math.inf, pend.step)
            return rec
        if accept:
            converged = self._ratio(new_eval) <= 1.0 and self._cost_converged(
                state, pend.z, pend.step, pend.predicted
            )
            self._take(state, sol.z, new_eval, j_new, viol_new)
            self._update_radius(state, rho, max(used, pend.step))
            if converged:  # the step and its restoration changed the cost by next to nothing
                self._finish(state, True, "converged")
        else:
            self._update_radius(state, -math.inf, pend.step if not finite else max(used, pend.step))
        return rec

    # --- rules ---------------------------------------------------------------------------
    def _cost_converged(self, state: ScvxState, z: np.ndarray, used: float, predicted: float) -> bool:
        """The step was predicted to lower the merit by no more than tolerance +
        relative_tolerance x |J(zr)| (so it was not a step that mostly removes violation: the
        model at a point far from feasible sees little of the cost it could still gain) and
        changes the cost by no more than tolerance + relative_tolerance x |cost|, and the trust
        region did not hold it back (the step stayed inside it, or at least in the frozen
        groups, which carry a free-time problem's cost)."""
        s = self.settings
        if predicted > s.tolerance + s.relative_tolerance * abs(state.j_ref):
            return False
        c_ref = self.problem.cost(state.z_ref)
        if abs(c_ref - self.problem.cost(z)) > s.tolerance + s.relative_tolerance * abs(c_ref):
            return False
        frozen = [g for g in self._groups if g.name in s.frozen_groups]
        if frozen:
            return self._step_length(z, state.z_ref, state.radius, frozen) < 1.0 - 1e-6
        return used < 1.0 - 1e-6

    def _filter_takes(self, state: ScvxState, z: np.ndarray, j_new: float) -> bool:
        """A rejected step the filter takes: it lowers the cost, its violation x lambda is
        within filter_ratio x that gain, no earlier (violation, cost) pair dominates it, and
        the filter has taken fewer than filter_steps steps in this solve."""
        s = self.settings
        if state.filtered >= s.filter_steps:
            return False
        f_ref, f_new = self.problem.cost(state.z_ref), self.problem.cost(z)
        theta = (j_new - f_new) / state.weight
        gain = f_ref - f_new
        if not (gain > s.tolerance and state.weight * theta <= s.filter_ratio * gain):
            return False
        return all(theta < (1 - 1e-5) * th or f_new < f - 1e-5 * theta for th, f in state.filter)

    def _update_radius(self, state: ScvxState, rho: float, used: float) -> None:
        """Mao et al.'s update (shrink below rho1, hold, grow from rho2), a rejection cutting
        the radius below the step's own length when the step stayed inside it."""
        s = self.settings
        radius = state.radius
        if rho < s.rho0 and s.shrink_from_step and np.isfinite(used) and used < 1.0:
            new = max(used, s.min_trust_region / radius) * radius / s.shrink
        elif rho < s.rho1:
            new = radius / s.shrink
        elif rho < s.rho2:
            new = radius
        else:
            new = radius * s.grow
        # Mao et al.: the radius is kept within [r_min, r_max] and the loop goes on
        state.radius = min(max(new, s.min_trust_region), s.max_trust_region)

    def _converge_or_polish(self, state: ScvxState, sol: SubproblemSolution, used: float = 1.0) -> None:
        s = self.settings
        left = self._ratio(state.ref_eval)
        if left <= 1.0:
            self._finish(state, True, "converged")
            return
        # The model removed (nearly) all of it without virtual control: what is left is the
        # last step's linearisation error, not an infeasible point.
        nu = violation_ratio(sol.nu_eq, sol.nu_ineq, self.tolerances, s.feasibility_tolerance)
        model_met = nu <= max(1.0, 0.1 * left)
        if model_met and state.polishes < s.max_polish_steps:
            # a linearisation error, not an infeasible point: step again, with a smaller
            # radius (the error of a step is second order in its length)
            state.polishes += 1
            reach = min(used, 1.0) if s.shrink_from_step and np.isfinite(used) else 1.0
            state.radius = max(state.radius * reach / s.shrink, s.min_trust_region)
            return
        self._finish(
            state,
            True,
            f"converged to an infeasible point: non-linear constraints violated by up to "
            f"{left:.3g} x their tolerance"
            + (
                f" (a linearisation error left after {state.polishes} polishing steps)"
                if model_met
                else " (virtual control left)"
            ),
        )

    # --- helpers -------------------------------------------------------------------------
    def _solve(self, z, evaluation, radius, weight, radius_factors=None) -> SubproblemSolution:
        # A cached subproblem serves every problem of its structure and holds the data of the
        # last one bound to it: an engine stepped in turn with another of the same structure
        # (two missions of one shape planned side by side) binds its own problem back first.
        if self.sub.problem is not self.problem:
            self.sub.bind(self.problem)
        return self.sub.solve(z, *evaluation, radius, weight, radius_factors=radius_factors)

    def _ratio(self, evaluation) -> float:
        return violation_ratio(
            evaluation[0].values, evaluation[1].values, self.tolerances, self.settings.feasibility_tolerance
        )

    def _step_length(self, z: np.ndarray, z_ref: np.ndarray, radius: float, groups=None) -> float:
        """max over trust blocks of |z - z_ref| (the trust-region norm) / (factor x radius)."""
        norm = self.settings.trust_region_norm
        worst = 0.0
        for g in self._groups if groups is None else groups:
            if g.factor <= 0:
                continue
            d = z[g.blocks] - z_ref[g.blocks]  # (n_blocks, block_size)
            if norm == "inf" or g.blocks.shape[1] == 1:
                size = np.abs(d).max(initial=0.0)
            else:
                size = np.linalg.norm(d, ord=1 if norm == "1" else 2, axis=1).max(initial=0.0)
            worst = max(worst, float(size) / (g.factor * radius))
        return worst

    @staticmethod
    def _take(state: ScvxState, z, evaluation, j, viol) -> None:
        state.z_ref, state.ref_eval, state.j_ref, state.viol_ref = z, evaluation, j, viol

    @staticmethod
    def _finish(state: ScvxState, converged: bool, reason: str) -> None:
        state.done, state.converged, state.reason, state.pending = True, converged, reason, None

    def _emit(self, state: ScvxState, rec: IterationRecord) -> None:
        state.history.append(rec)
        if self.on_iteration is not None:
            self.on_iteration(rec)


def solve(
    problem: ScvxProblem,
    settings: ScvxSettings = ScvxSettings(),
    z0: np.ndarray | None = None,
    subproblem: ConvexSubproblem | None = None,
    on_iteration: IterationCallback | None = None,
    deadline: float | None = None,
    abort: Callable[[], bool] | None = None,
) -> ScvxResult:
    """Run SCvx from z0 (default: the problem's initial guess) until convergence or the limit
    (or the deadline / abort: see ScvxEngine.run)."""
    engine = ScvxEngine(problem, settings, subproblem=subproblem, on_iteration=on_iteration)
    return engine.run(engine.start(z0), deadline=deadline, abort=abort)


def _record(
    k, sol, cost, j_new, predicted, actual, viol, radius, rho, accepted, kind="step", step=math.nan
) -> IterationRecord:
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
