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
  could still gain: stopping there cost a swap 3 % of its flight time), unless the model was
  exact on that step (its prediction within ``tolerance`` of the actual decrease) and its point
  meets the constraints: then the linearisation did not bend under it, and the next model, at
  its point, sees what this one saw. A dense-refinement round of an 8-vehicle swap stops after
  one step instead of two.

Refinements of Mao et al.'s update, each against a measured stall (README, "How the planner
works"):

* **Restoration.** A free-time problem's only bilinear terms are its time step times velocity
  and thrust: with the time step held the dynamics are linear, and a step then meets them
  exactly. A rejected step is followed by a restoration step from it (linearised at the trial
  point, ``frozen_groups`` held, inside the trial's own length) and the restored point is judged
  against the trial's prediction. Measured on an 8-vehicle swap: from an exactly feasible
  point a step that shortens T by 0.2 % leaves 11 x its gain in L1 defects (the re-timing
  error, summed over every interval of every vehicle), so rho = -10 and Mao et al.'s rule cut
  the radius to 1e-3; the restored point keeps the whole gain (rho = 1.000). A restored point
  that is taken updates the radius from the trial's length, where the model over-reached, not
  from the radius the trial came from.
* **Restoration on the caller's terms.** ``finish_restoration=False`` ends a solve whose cost
  has converged at a point that misses the constraints (``restoration_due``) instead of taking
  the finishing restoration; ``restore_first`` starts a solve with that restoration, from z0.
  The planner's dense refinement uses both: it checks the point between the nodes first, and
  its round restores the point in the solve that repairs it (companion/plan/repair.py).
* **Filter.** A rejected step that lowers the cost, with its violation (times lambda) within
  ``filter_ratio`` x the gain and not dominated by an earlier (violation, cost) pair, is taken
  as the new reference without its restoration, at most ``filter_steps`` times per solve (the
  next step removes what it left, and the finish restores the rest): a filter in the sense of
  Fletcher and Leyffer, which saves a restoration solve per step in the swaps.
* **Proximal term.** The subproblem's objective has ``proximal_weight x ||z - zr||^2`` (1e-5,
  scaled) over the trust region's variables. A minimum-time model's optimum is often a face
  (not every thrust is pinned), and an interior-point solver returns its centre: a step along
  the face that gains nothing but meets the curvature of the rods and keep-outs. One rod pair
  took 21 iterations so, every step from iteration 4 rejected (rho -3 to -30, the radius cut
  to 0.003); with the term it takes 8, and a 0.2 % shorter flight. Over 50 random rod pairs
  the solves fell from 336 to 219. The term vanishes at a fixed point and is not part of L.
  Its weight is at least ``proximal_resolution / r^2`` at trust radius r (rules.proximal_weight):
  what the term adds for a coordinate moved the whole radius, w r^2, must stay well above the
  solver's tolerances, or at small radii the face's centre is back. Two rod pairs (sweep seeds 1
  and 2) restored their points at radii of 0.01-0.05 for 17 solves so, each step on the
  boundary and rejected; with the floor they take 11 and 13 iterations instead of 22.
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

This module is the engine's lifecycle and the one to import (it re-exports the names below).
The judgement of one iteration is :class:`companion.scvx.steps.ScvxSteps` (the engine's base),
the loop's data (records, result, state) :mod:`companion.scvx.records`, the merit and the
violation measure :mod:`companion.scvx.merit`, the radius update, step length and filter test
on plain numbers :mod:`companion.scvx.rules`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from companion.scvx.merit import merit, violation_ratio
from companion.scvx.problem import ScvxProblem
from companion.scvx.records import IterationCallback, IterationRecord, Pending, ScvxResult, ScvxState
from companion.scvx.settings import ScvxSettings
from companion.scvx.steps import NEAR_FEASIBLE, ScvxSteps
from companion.scvx.subproblem import ConvexBackend, ConvexSubproblem, subproblem_for

__all__ = [
    "ConvexSubproblem",
    "subproblem_for",
    "IterationCallback",
    "IterationRecord",
    "ScvxResult",
    "ScvxState",
    "ScvxEngine",
    "merit",
    "violation_ratio",
    "solve",
    "NEAR_FEASIBLE",
]

#: The radius of a problem with nothing to linearise (solved exactly in one go): the subproblem
#: always has a trust region, and in scaled units (order-1 entries) this one never binds.
UNBOUNDED_RADIUS = 1e6


class ScvxEngine(ScvxSteps):
    """SCvx on one problem and one (cached, canonicalised) subproblem.

    ``step(state)`` is one subproblem solve and its update; ``run(state, deadline, abort)``
    steps until the loop is done, the deadline (``time.monotonic()`` seconds) would be passed
    by one more step, or ``abort()`` returns True. ``result(state)`` is the state's best point
    (the reference: the last accepted one); ``converged`` is False until the loop ends so.
    """

    # --- state ---------------------------------------------------------------------------
    def start(self, z0: np.ndarray | None = None) -> ScvxState:
        """The state before the first solve, from z0 (default: the problem's initial guess)."""
        problem, settings = self.problem, self.settings
        weight = settings.virtual_control_weight or problem.default_virtual_control_weight()
        z_ref = np.array(problem.initial_guess() if z0 is None else z0, dtype=float)
        # The functions and Jacobians at a point serve both its merit and, once it is the
        # reference, its linearisation: evaluate each point once.
        ref_eval = (problem.equalities(z_ref), problem.inequalities(z_ref))
        j_ref, viol_ref = merit(problem, z_ref, weight, ref_eval)
        convex = problem.equality_pattern.n_rows + problem.inequality_pattern.n_rows == 0
        state = ScvxState(
            z_ref=z_ref,
            ref_eval=ref_eval,
            j_ref=j_ref,
            viol_ref=viol_ref,
            radius=UNBOUNDED_RADIUS if convex else settings.trust_region,
            weight=weight,
            judged=settings.initial_guess_feasible,
            convex=convex,
        )
        if settings.restore_first and not convex:
            # (no step to judge it against: rho is not defined, the restoration its own judge)
            state.pending = Pending("finish", z_ref, ref_eval, math.nan, math.nan, 1.0, settings.trust_region)
        return state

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
            restoration_due=converged and state.restoration_due,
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
        record: IterationRecord | None
        if state.iterations >= self.settings.max_iterations:
            self._finish(state, False, f"no convergence in {self.settings.max_iterations} iterations")
            record = None
        elif state.pending is not None:
            record = self._restore(state, state.pending)
        else:
            record = self._step(state)
        if not state.done and state.iterations >= self.settings.max_iterations:
            # the limit is reached with this solve (a pending correction is not taken)
            self._finish(state, False, f"no convergence in {self.settings.max_iterations} iterations")
        state.last_step_s = time.perf_counter() - start
        state.longest_step_s = max(state.longest_step_s, state.last_step_s)
        state.elapsed_s += state.last_step_s
        return record


def solve(
    problem: ScvxProblem,
    settings: ScvxSettings = ScvxSettings(),
    z0: np.ndarray | None = None,
    subproblem: ConvexBackend | None = None,
    on_iteration: IterationCallback | None = None,
    deadline: float | None = None,
    abort: Callable[[], bool] | None = None,
) -> ScvxResult:
    """Run SCvx from z0 (default: the problem's initial guess) until convergence or the limit
    (or the deadline / abort: see ScvxEngine.run)."""
    engine = ScvxEngine(problem, settings, subproblem=subproblem, on_iteration=on_iteration)
    return engine.run(engine.start(z0), deadline=deadline, abort=abort)
