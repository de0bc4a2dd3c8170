"""The SCvx loop's rules on plain numbers (no state, no solve): the length of a step against
the trust region, Mao et al.'s radius update with its cut from the step's own length, and the
filter's test. companion.scvx.solver's docstring says why each is there."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.scvx.problem import TrustGroup
from companion.scvx.settings import ScvxSettings

#: A step "reached" the trust-region boundary when it used at least 1 - BOUNDARY_SLACK of the
#: radius: the solver meets the radius only to its own precision (Clarabel's default tolerances
#: are 1e-8), so a step on the boundary measures a hair under 1.
BOUNDARY_SLACK = 1e-6
#: The filter's envelope (the gamma of Fletcher and Leyffer's filter; Ipopt's gamma_theta
#: default is 1e-5 too): a point is new to the filter only if it improves on every entry's
#: violation by this fraction, or on its cost by this fraction of the point's violation; by
#: rounding alone it is not.
FILTER_ENVELOPE = 1e-5


def step_length(
    groups: Sequence[TrustGroup], norm: str, z: np.ndarray, z_ref: np.ndarray, radius: float
) -> float:
    """max over trust blocks of |z - z_ref| (the trust-region norm) / (factor x radius)."""
    worst = 0.0
    for g in groups:
        if g.factor <= 0:
            continue
        d = z[g.blocks] - z_ref[g.blocks]  # (n_blocks, block_size)
        if norm == "inf" or g.blocks.shape[1] == 1:
            size = np.abs(d).max(initial=0.0)
        else:
            size = np.linalg.norm(d, ord=1 if norm == "1" else 2, axis=1).max(initial=0.0)
        worst = max(worst, float(size) / (g.factor * radius))
    return worst


def inside_trust_region(used: float) -> bool:
    """A step of length ``used`` (fraction of the radius) stayed inside the trust region: the
    radius did not hold it back."""
    return used < 1.0 - BOUNDARY_SLACK


def updated_radius(s: ScvxSettings, radius: float, rho: float, used: float) -> float:
    """Mao et al.'s update (shrink below rho1, hold, grow from rho2), a rejection cutting
    the radius below the step's own length when the step stayed inside it."""
    if rho < s.rho0 and s.shrink_from_step and np.isfinite(used) and used < 1.0:
        new = max(used, s.min_trust_region / radius) * radius / s.shrink
    elif rho < s.rho1:
        new = radius / s.shrink
    elif rho < s.rho2:
        new = radius
    else:
        new = radius * s.grow
    # Mao et al.: the radius is kept within [r_min, r_max] and the loop goes on
    return min(max(new, s.min_trust_region), s.max_trust_region)


#: The largest proximal weight rules.proximal_weight gives (at radii below 1e-3 with the
#: default resolution): the term's diagonal (2 w) stays of the order of the subproblem's other
#: data, whose scaling Clarabel fixed when the solver was built (companion.scvx.convex.direct).
MAX_PROXIMAL_WEIGHT = 1.0


def proximal_weight(s: ScvxSettings, radius: float) -> float:
    """The proximal term's weight for a solve at trust radius ``radius``: proximal_weight, and
    at least proximal_resolution / radius^2 (ScvxSettings.proximal_resolution), at most
    MAX_PROXIMAL_WEIGHT; none at all when proximal_weight is 0. The penalty stays exact: the
    term's slope at the boundary, 2 w r, is at most 2 x max(resolution / r, r), which at the
    default resolution is 2e-3 at most, far below lambda."""
    if s.proximal_weight <= 0:
        return 0.0
    scaled = s.proximal_resolution / (radius * radius) if radius > 0 else math.inf
    return min(max(s.proximal_weight, scaled), max(MAX_PROXIMAL_WEIGHT, s.proximal_weight))


def filter_admits(filter_: Sequence[tuple[float, float]], theta: float, cost: float) -> bool:
    """(violation theta, cost) is dominated by no (violation, cost) entry of the filter, by
    the envelope FILTER_ENVELOPE."""
    return all(theta < (1 - FILTER_ENVELOPE) * th or cost < f - FILTER_ENVELOPE * theta for th, f in filter_)
