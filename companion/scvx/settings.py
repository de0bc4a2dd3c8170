"""SCvx algorithm settings (Mao, Szmuk, Acikmese, CDC 2016; the seed paper, section 2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

TRUST_REGION_NORMS = ("1", "2", "inf")


@dataclass(frozen=True)
class ScvxSettings:
    """Parameters of the SCvx loop. Radii are in the problem's *scaled* units (order 1).

    Step acceptance follows Mao et al.: with rho = actual / predicted decrease of the penalised
    non-linear cost, a step is rejected when rho < rho0 (radius /= shrink), accepted and the
    radius shrunk when rho0 <= rho < rho1, accepted as is when rho1 <= rho < rho2, accepted and
    the radius grown (radius *= grow) when rho >= rho2. Radii stay in [min, max].
    """

    trust_region: float = 1.0  # initial radius
    virtual_control_weight: Optional[float] = None  # lambda; None = the problem's own sizing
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
