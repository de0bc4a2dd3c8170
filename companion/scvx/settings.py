"""SCvx algorithm settings (Mao, Szmuk, Acikmese, CDC 2016; the seed paper, section 2)."""

from __future__ import annotations

from dataclasses import dataclass

TRUST_REGION_NORMS = ("1", "2", "inf")

#: The environment variable that selects the planner's convex backend ("direct" by default,
#: "cvxpy" for the reference path): read by companion.scvx.subproblem and by the mission
#: loader's memory check (companion.mission.limits), named here once for both.
BACKEND_VARIABLE = "COMPANION_SCVX_BACKEND"
#: How many built subproblems the planner keeps (companion.scvx.subproblem's cache, one per
#: distinct group shape); the loader's memory check adds up that many.
SUBPROBLEM_CACHE_SIZE = 8


@dataclass(frozen=True)
class ScvxSettings:
    """Parameters of the SCvx loop. Radii are in the problem's *scaled* units (order 1).

    Step acceptance follows Mao et al.: with rho = actual / predicted decrease of the penalised
    non-linear cost, a step is rejected when rho < rho0 (radius /= shrink, or below the step's
    own length if it stayed inside the trust region), accepted and the radius shrunk when
    rho0 <= rho < rho1, accepted as is when rho1 <= rho < rho2, accepted and the radius grown
    (radius *= grow) when rho >= rho2. Radii stay in [min, max]. A rejected step is restored or
    taken by the filter first (companion/scvx/solver.py).
    """

    trust_region: float = 1.0  # initial radius
    virtual_control_weight: float | None = None  # lambda; None: ScvxProblem.default_virtual_control_weight()
    tolerance: float = 1e-4  # converged when predicted decrease < tolerance (scaled cost units)
    max_iterations: int = 50
    trust_region_norm: str = "inf"  # per-block norm of the step: "1", "2" or "inf"
    rho0: float = 0.0
    rho1: float = 0.25
    rho2: float = 0.7
    shrink: float = 2.0
    grow: float = 2.0
    min_trust_region: float = 1e-6
    max_trust_region: float = 10.0
    # Scaled violation of the non-convex constraints within which a point counts as feasible,
    # for problems without their own per-row tolerances (ScvxProblem.feasibility_tolerances).
    feasibility_tolerance: float = 1e-6
    # At convergence, steps taken to remove what is left of a linearisation error (the model
    # met the constraints without virtual control, the point misses them by a little).
    max_polish_steps: int = 5
    # True when the initial guess already satisfies the convex constraints (then iteration 1
    # is judged like any other); False: the first subproblem solution is always accepted.
    initial_guess_feasible: bool = False
    # Converged also when an acceptable step that the trust region did not hold back changes
    # the cost by less than tolerance + relative_tolerance x |cost| and its point meets the
    # non-linear constraints (after one restoration step if it does not).
    relative_tolerance: float = 1e-2
    # A rejected step is followed by a restoration step from it (the frozen groups held, inside
    # the step's own length), and the restored point is judged against the step's prediction.
    restoration: bool = True
    # Trust groups held fixed in a restoration step (the trajectory problem's time step: with it
    # fixed the dynamics are linear, so the step meets them exactly).
    frozen_groups: tuple[str, ...] = ("time",)
    # The first solve is a finishing restoration of the starting point (the frozen groups held,
    # inside the initial radius): converged at once if its point meets the non-linear
    # constraints at no more cost (companion/plan/repair.py's refinement rounds).
    restore_first: bool = False
    # False: a converged cost at a point that misses the non-linear constraints ends the solve,
    # converged with ScvxResult.restoration_due, instead of taking the finishing restoration
    # step: for a caller that may change the problem first (companion/plan/repair.py, whose
    # refinement round restores the point as it repairs it, in the same solve).
    finish_restoration: bool = True
    # A rejected step that lowers the cost, whose violation x lambda is within filter_ratio x
    # that gain and that no earlier (violation, cost) pair dominates, is taken without its
    # restoration, at most filter_steps times per solve (0: never).
    filter_steps: int = 20
    filter_ratio: float = 20.0
    # A rejected step that stayed inside the trust region cuts the radius below its own length.
    shrink_from_step: bool = True
    # A proximal term proximal_weight x ||z - zr||^2 (scaled units) in the subproblem's objective,
    # over the trust region's variables. Minimum time rarely pins every thrust, so the model's
    # optimum is often a face, not a point, and an interior-point solver returns the face's
    # centre: a step along the face that gains nothing and meets the curvature of the rods and
    # keep-outs (rejected at rho = -3 to -30, radius cut to 0.003, 21 iterations on one rod
    # pair). The term picks the point of the face nearest the reference. It vanishes at a fixed
    # point (z = zr), so a converged point is one of the same problem; it is not part of the
    # model's prediction L. Small beside every real gain: a step of 0.1 costs 1e-7.
    proximal_weight: float = 1e-5
    # ... and at least proximal_resolution / r^2 at trust radius r (rules.proximal_weight): the
    # term must choose the face's point at the scale of the step. What it adds for a coordinate
    # moved the whole radius is w r^2; at 1e-5 that falls below 1e-6 once r < 0.3, and near
    # 1e-8 (Clarabel's tolerances on an objective of order one) at the radii a rod pair's
    # restoring steps take (0.01-0.05), so the solver returned the face's centre again, on the
    # boundary (steps of 1.000 x r, rejected at rho -0.7 to -3.7 for 17 solves). 1e-6 keeps
    # w r^2 two orders above the tolerances at every radius down to 1e-3 (below it the weight
    # is capped, rules.MAX_PROXIMAL_WEIGHT); the same effect from 3e-7 to 1e-5.
    proximal_resolution: float = 1e-6
