"""One SCvx iteration over a state (companion.scvx.records.ScvxState): a subproblem solve from
the reference, or a restoration step from a pending point, and its judgement: acceptance,
the trust-region update, restoration, the filter, polish steps and the stopping tests, as
companion.scvx.solver's docstring describes them. :class:`ScvxSteps` is the base of
companion.scvx.solver.ScvxEngine, which adds the lifecycle (start, step, run, result)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.scvx.merit import merit, violation_ratio
from companion.scvx.problem import Evaluation, ScvxProblem
from companion.scvx.records import (
    IterationCallback,
    IterationRecord,
    Pending,
    ScvxState,
    failed_record,
    make_record,
)
from companion.scvx.rules import (
    filter_admits,
    inside_trust_region,
    proximal_weight,
    step_length,
    updated_radius,
)
from companion.scvx.settings import ScvxSettings
from companion.scvx.subproblem import ConvexBackend, SubproblemSolution, subproblem_for

#: A point whose worst violation is within this many times its tolerance is left to the next
#: ordinary step rather than restored (see ScvxSteps._cost_settled).
NEAR_FEASIBLE = 10.0
#: Consecutive failed subproblem solves that end the solve. Each failure is treated as a
#: rejected step (radius / shrink); when the subproblem still fails at a quarter of the radius
#: (shrink = 2), a smaller radius is not what it lacks. A judgement, not a measured value.
MAX_FAILED_SOLVES = 3
#: Finishing restorations that may fail before the relative stopping test stops asking for
#: them: after two, the loop goes on with ordinary steps (and stops by their own tests) rather
#: than spend a solve per step on a restoration that does not meet the constraints.
MAX_FAILED_FINISHES = 2
#: An inaccurate solve is trusted (ScvxSteps._trusted) when its objective gap is within this
#: fraction of the tolerance: the prediction it gives is then accurate to 1 % of what the
#: stopping test resolves.
TRUSTED_GAP_FRACTION = 0.01
#: At a model optimum with violation left, "the model met the constraints" when the virtual
#: control (x its tolerance) is within tolerance or within this fraction of what is left at the
#: point: what is left is then the last step's linearisation error (polish), not an infeasible
#: point.
MODEL_MET_FRACTION = 0.1


@dataclass
class _Trial:
    """A subproblem solution and the numbers it is judged by (this step's, or a restoration's)."""

    k: int  # the solve's number
    sol: SubproblemSolution
    evaluation: tuple[Evaluation, Evaluation]  # h, s at sol.z
    cost: float  # cost(sol.z)
    merit: float  # J(sol.z)
    violation: float  # max non-linear violation at sol.z
    predicted: float  # J(zr) - L(z*)
    actual: float  # J(zr) - J(z*)
    used: float  # step length, fraction of the radius
    radius: float  # the radius of this solve
    kind: str


class ScvxSteps:
    """The SCvx update rules on one problem and one (cached, canonicalised) subproblem: each
    ``_step`` / ``_restore`` is one subproblem solve and its update of a state."""

    def __init__(
        self,
        problem: ScvxProblem,
        settings: ScvxSettings = ScvxSettings(),
        subproblem: ConvexBackend | None = None,
        on_iteration: IterationCallback | None = None,
    ):
        self.problem = problem
        self.settings = settings
        self.sub: ConvexBackend = subproblem or subproblem_for(problem, norm=settings.trust_region_norm)
        self.on_iteration = on_iteration
        self.tolerances = problem.feasibility_tolerances()
        self._groups = problem.trust_groups()

    # --- one iteration -------------------------------------------------------------------
    def _step(self, state: ScvxState) -> IterationRecord:
        """A trust-region step from the reference, judged (see the module docstring)."""
        state.iterations += 1
        radius = state.radius
        # (a convex problem is solved once, exactly: no proximal term to pull it to the guess)
        proximal = 0.0 if state.convex else proximal_weight(self.settings, radius)
        sol = self._solve(state.z_ref, state.ref_eval, radius, state.weight, proximal=proximal)
        if not np.all(np.isfinite(sol.z)):
            return self._failed_solve(state, sol, radius)
        state.failures = 0
        state.iterates.append(sol.z)
        trial = self._trial(state, sol, radius, "polish" if state.polishes else "step")
        if state.convex:  # e.g. a fixed-final-time problem without couplings: the CMETP
            rec = self._record(state, trial, 1.0, True)
            self._take_trial(state, trial)
            self._finish(state, True, "converged (convex problem: one solve)")
            return rec
        if not state.judged:
            # The initial guess need not satisfy the convex constraints, so J(z0) is no yardstick:
            # the first solution (which does) is taken as the first reference.
            rec = self._record(state, trial, math.nan, True)
            self._take_trial(state, trial)
            state.judged = True
            return rec
        # (An untrusted solve never declares convergence: see _trusted.)
        if trial.predicted <= self.settings.tolerance and self._trusted(sol):
            return self._at_model_optimum(state, trial)
        return self._judge(state, trial)

    def _failed_solve(self, state: ScvxState, sol: SubproblemSolution, radius: float) -> IterationRecord:
        k = state.iterations
        rec = failed_record(k, sol, radius)
        self._emit(state, rec)
        state.failures += 1
        # An infeasible first subproblem means the convex constraints alone cannot be met.
        # Later, a numerical failure (tiny radius, ill-conditioning) is treated as a
        # rejected step; MAX_FAILED_SOLVES in a row end the solve.
        if k == 1 or state.failures >= MAX_FAILED_SOLVES:
            self._finish(state, False, f"convex subproblem failed at iteration {k}: {sol.status}")
        else:
            state.radius = max(radius / self.settings.shrink, self.settings.min_trust_region)
        return rec

    def _at_model_optimum(self, state: ScvxState, t: _Trial) -> IterationRecord:
        """The model sees no further decrease: converged. Take z* if it is no worse (and, when
        zr meets the constraints, meets them too); polish if a linearisation error is left."""
        rho = t.actual / t.predicted if t.predicted > 0 else 1.0
        accept = t.actual >= -self.settings.tolerance and (
            self._ratio(t.evaluation) <= 1.0 or self._ratio(state.ref_eval) > 1.0
        )
        rec = self._record(state, t, rho, accept)
        if accept:
            self._take_trial(state, t)
        self._converge_or_polish(state, t.sol, t.used)
        return rec

    def _judge(self, state: ScvxState, t: _Trial) -> IterationRecord:
        """An ordinary step by its rho: the relative stopping test, the filter, a restoration,
        or Mao et al.'s acceptance and radius update. An inaccurate solve is judged as it is:
        no finish, no filter, no restoration from an untrusted solve."""
        s = self.settings
        rho = t.actual / t.predicted if t.predicted > 0 else -math.inf
        inaccurate = not self._trusted(t.sol)
        if not inaccurate:
            if (
                rho >= s.rho0
                and state.failed_finishes < MAX_FAILED_FINISHES
                and self._cost_converged(state, t.sol.z, t.used, t.predicted, self._model_exact(t))
            ):
                return self._cost_settled(state, t, rho)
            if rho < s.rho0 and self._filter_takes(state, t.sol.z, t.merit):
                rec = self._record(state, t, rho, True)
                f_ref = self.problem.cost(state.z_ref)
                state.filter.append(((state.j_ref - f_ref) / state.weight, f_ref))
                state.filtered += 1
                self._take_trial(state, t)
                return rec
            if rho < s.rho0 and s.restoration and t.predicted > 0:
                # judged after its restoration (the next solve)
                rec = self._record(state, t, rho, False)
                state.pending = Pending(
                    "correct", t.sol.z, t.evaluation, t.predicted, rho, t.used, t.radius * min(t.used, 1.0)
                )
                return rec
        accept = rho >= s.rho0
        rec = self._record(state, t, rho, accept)
        converged = (
            accept
            and not inaccurate
            and self._ratio(t.evaluation) <= 1.0
            and self._cost_converged(state, t.sol.z, t.used, t.predicted, self._model_exact(t))
        )
        if accept:
            self._take_trial(state, t)
        self._update_radius(state, rho, t.used)
        if converged:  # a feasible point, and the step changed the cost by next to nothing
            self._finish(state, True, "converged")
        return rec

    def _cost_settled(self, state: ScvxState, t: _Trial, rho: float) -> IterationRecord:
        """The cost has converged (an acceptable step, not held back by the radius, that
        changes it by less than the relative tolerance): done if z* meets the non-linear
        constraints, else one restoration step from it to meet them."""
        rec = self._record(state, t, rho, True)
        self._take_trial(state, t)
        left = self._ratio(state.ref_eval)
        if left <= 1.0:
            self._finish(state, True, "converged")
        elif self.settings.restoration and left > NEAR_FEASIBLE:
            # (nearer than that, the next step meets them as well, and a restoration's own
            # residue is at the solver's precision: whether it passes is then the backend's
            # arithmetic, not the method's)
            if not self.settings.finish_restoration:  # the caller restores it
                state.restoration_due = True
                self._finish(state, True, "converged in cost (its finishing restoration left to the caller)")
                return rec
            state.pending = Pending(
                "finish", state.z_ref, state.ref_eval, t.predicted, rho, t.used, t.radius * min(t.used, 1.0)
            )
        return rec

    def _restore(self, state: ScvxState, pend: Pending) -> IterationRecord:
        """The restoration step: linearised at the pending point, the frozen groups held (a
        free-time problem's time step: then its dynamics are linear and the step meets them
        exactly), inside the pending radius; judged by _finish_restored or _correct_restored.
        A failed solve cuts the radius as a rejection does."""
        state.pending = None
        state.iterations += 1
        frozen = {name: 0.0 for name in self.settings.frozen_groups}
        sol = self._solve(
            pend.z,
            pend.evaluation,
            pend.radius,
            state.weight,
            radius_factors=frozen,
            proximal=proximal_weight(self.settings, pend.radius),
        )
        if not np.all(np.isfinite(sol.z)):
            rec = failed_record(state.iterations, sol, pend.radius, pend.predicted, "restoration")
            self._emit(state, rec)
            self._update_radius(state, -math.inf, pend.step)
            if pend.purpose == "finish":
                state.failed_finishes += 1
            return rec
        state.iterates.append(sol.z)
        t = self._trial(state, sol, pend.radius, "restoration", predicted=pend.predicted)
        rho = t.actual / pend.predicted if pend.predicted > 0 else math.nan
        # judged by the true functions at the point: an "inaccurate" end of a small step
        # (Clarabel's insufficient progress) is as good as its point
        good = sol.status in ("optimal", "optimal_inaccurate")
        if pend.purpose == "finish":
            return self._finish_restored(state, pend, t, rho, good)
        return self._correct_restored(state, pend, t, rho, good)

    def _finish_restored(
        self, state: ScvxState, pend: Pending, t: _Trial, rho: float, good: bool
    ) -> IterationRecord:
        """A finishing restoration is taken, converged, if it meets the constraints at no more
        cost than the converged cost allows; else the radius is cut as for a rejection."""
        s = self.settings
        c_ref = self.problem.cost(state.z_ref)
        accept = (
            good
            and self._ratio(t.evaluation) <= 1.0
            and t.cost <= c_ref + s.tolerance + s.relative_tolerance * abs(c_ref)
        )
        rec = self._record(state, t, rho, accept)
        if accept:
            self._take_trial(state, t)
            self._finish(state, True, "converged")
        else:
            state.failed_finishes += 1
            self._update_radius(state, -math.inf, pend.step)
        return rec

    def _correct_restored(
        self, state: ScvxState, pend: Pending, t: _Trial, rho: float, good: bool
    ) -> IterationRecord:
        """A correction is judged against the trial's prediction: taken if rho >= rho0
        (converged if it meets the constraints and the step and its restoration changed the
        cost by next to nothing), else the radius is cut as for a rejection."""
        accept = good and rho >= self.settings.rho0
        rec = self._record(state, t, rho, accept)
        if accept:
            converged = self._ratio(t.evaluation) <= 1.0 and self._cost_converged(
                state, pend.z, pend.step, pend.predicted
            )
            self._take_trial(state, t)
            # The trial was rejected at its own length (pend.radius): the radius over-reached,
            # so the correction's rho updates the radius from that length. From the radius
            # itself, a rho of 0.25-0.7 held it, and the next step, as long or longer, was
            # rejected again (a rod pair, sweep seed 1: 16 -> 12 iterations; no swap changed).
            state.radius = updated_radius(self.settings, min(state.radius, pend.radius), rho, 1.0)
            if converged:
                self._finish(state, True, "converged")
        else:
            self._update_radius(state, -math.inf, max(t.used, pend.step))
        return rec

    # --- rules ---------------------------------------------------------------------------
    def _cost_converged(
        self,
        state: ScvxState,
        z: np.ndarray,
        used: float,
        predicted: float,
        model_exact: bool = False,
    ) -> bool:
        """The step was predicted to lower the merit by no more than tolerance +
        relative_tolerance x |J(zr)|, or the model was exact on it (``model_exact``, see
        _model_exact), and it changes the cost by no more than tolerance + relative_tolerance x
        |cost|, and the trust region did not hold it back (the step stayed inside it, or at
        least in the frozen groups, which carry a free-time problem's cost).

        The predicted-merit part keeps the loop from stopping after a step that mostly removed
        violation while the linearisation was still bending under it: the model at such a point
        sees little of the cost it could still gain. A step on which the model was exact is not
        that step: the linearisation did not bend over it, the step's point is the optimum of a
        model that is right there, and the next model (at that point) differs from it by no
        more than that error. Measured: a dense-refinement round of an 8-vehicle swap, whose
        first step removes the millimetres of violation the inflation added (predicted 0.052,
        error 2e-5), stops after it instead of after a second solve that finds nothing (2e-5)."""
        s = self.settings
        if predicted > s.tolerance + s.relative_tolerance * abs(state.j_ref) and not model_exact:
            return False
        c_ref = self.problem.cost(state.z_ref)
        if abs(c_ref - self.problem.cost(z)) > s.tolerance + s.relative_tolerance * abs(c_ref):
            return False
        frozen = [g for g in self._groups if g.name in s.frozen_groups]
        if frozen:
            return inside_trust_region(step_length(frozen, s.trust_region_norm, z, state.z_ref, state.radius))
        return inside_trust_region(used)

    def _model_exact(self, t: _Trial) -> bool:
        """The model was exact on this step: its prediction missed the actual decrease by no
        more than tolerance, and the step's point meets the non-linear constraints. (A point
        that still misses them would stop after a finishing restoration, whose residue is the
        solver's precision rather than a step's: on one random pillar mission that residue, of
        one sign all along, re-integrated to 4.5e-5 m off the plan.)"""
        return abs(t.actual - t.predicted) <= self.settings.tolerance and self._ratio(t.evaluation) <= 1.0

    def _trusted(self, sol: SubproblemSolution) -> bool:
        """The solve's point and prediction can be judged as an optimal solve's: it is optimal,
        or it ended short of the solver's full accuracy ("optimal_inaccurate") with its
        feasibility met in full and an objective gap within TRUSTED_GAP_FRACTION x tolerance,
        so the model's optimum is no further from its point than that. Measured: one random rod
        pair (bench sweep, seed 1) whose every subproblem from the second on stalled at a gap
        of 5e-7 (the full tolerance is 1e-8) never converged: predicted decreases of 1e-6,
        below the tolerance, were not believed, and 47 solves repeated one rejected step at
        the smallest radius."""
        if sol.status == "optimal":
            return True
        return (
            sol.status == "optimal_inaccurate" and sol.gap <= TRUSTED_GAP_FRACTION * self.settings.tolerance
        )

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
        return filter_admits(state.filter, theta, f_new)

    def _update_radius(self, state: ScvxState, rho: float, used: float) -> None:
        state.radius = updated_radius(self.settings, state.radius, rho, used)

    def _converge_or_polish(self, state: ScvxState, sol: SubproblemSolution, used: float = 1.0) -> None:
        s = self.settings
        left = self._ratio(state.ref_eval)
        if left <= 1.0:
            self._finish(state, True, "converged")
            return
        # The model removed (nearly) all of it without virtual control: what is left is the
        # last step's linearisation error, not an infeasible point.
        nu = violation_ratio(sol.nu_eq, sol.nu_ineq, self.tolerances, s.feasibility_tolerance)
        model_met = nu <= max(1.0, MODEL_MET_FRACTION * left)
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
    def _solve(
        self,
        z: np.ndarray,
        evaluation: tuple[Evaluation, Evaluation],
        radius: float,
        weight: float,
        radius_factors: dict[str, float] | None = None,
        proximal: float = 0.0,
    ) -> SubproblemSolution:
        # A cached subproblem serves every problem of its structure and holds the data of the
        # last one bound to it: an engine stepped in turn with another of the same structure
        # (two missions of one shape planned side by side) binds its own problem back first.
        if self.sub.problem is not self.problem:
            self.sub.bind(self.problem)
        eq, ineq = evaluation
        return self.sub.solve(z, eq, ineq, radius, weight, radius_factors=radius_factors, proximal=proximal)

    def _trial(
        self,
        state: ScvxState,
        sol: SubproblemSolution,
        radius: float,
        kind: str,
        predicted: float | None = None,
    ) -> _Trial:
        """``sol`` (finite) evaluated at its point against the reference; ``predicted`` defaults
        to this solve's own prediction J(zr) - L(z*). The step length is measured against the
        state's radius (a restoration's own ``radius`` is smaller)."""
        problem = self.problem
        evaluation = (problem.equalities(sol.z), problem.inequalities(sol.z))
        j_new, viol_new = merit(problem, sol.z, state.weight, evaluation)
        return _Trial(
            k=state.iterations,
            sol=sol,
            evaluation=evaluation,
            cost=problem.cost(sol.z),
            merit=j_new,
            violation=viol_new,
            predicted=state.j_ref - sol.linear_cost if predicted is None else predicted,
            actual=state.j_ref - j_new,
            used=self._step_length(sol.z, state.z_ref, state.radius),
            radius=radius,
            kind=kind,
        )

    def _record(self, state: ScvxState, t: _Trial, rho: float, accepted: bool) -> IterationRecord:
        rec = make_record(
            t.k,
            t.sol,
            t.cost,
            t.merit,
            t.predicted,
            t.actual,
            t.violation,
            t.radius,
            rho,
            accepted,
            t.kind,
            t.used,
        )
        self._emit(state, rec)
        return rec

    def _ratio(self, evaluation: tuple[Evaluation, Evaluation]) -> float:
        return violation_ratio(
            evaluation[0].values, evaluation[1].values, self.tolerances, self.settings.feasibility_tolerance
        )

    def _step_length(self, z: np.ndarray, z_ref: np.ndarray, radius: float) -> float:
        return step_length(self._groups, self.settings.trust_region_norm, z, z_ref, radius)

    @staticmethod
    def _take(
        state: ScvxState, z: np.ndarray, evaluation: tuple[Evaluation, Evaluation], j: float, viol: float
    ) -> None:
        state.z_ref, state.ref_eval, state.j_ref, state.viol_ref = z, evaluation, j, viol

    def _take_trial(self, state: ScvxState, t: _Trial) -> None:
        self._take(state, t.sol.z, t.evaluation, t.merit, t.violation)

    @staticmethod
    def _finish(state: ScvxState, converged: bool, reason: str) -> None:
        state.done, state.converged, state.reason, state.pending = True, converged, reason, None

    def _emit(self, state: ScvxState, rec: IterationRecord) -> None:
        state.history.append(rec)
        if self.on_iteration is not None:
            self.on_iteration(rec)
