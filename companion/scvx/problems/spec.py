"""What a trajectory problem is asked: the vehicles, the time grid and the couplings (SI, NED)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.scvx.problems.couplings import CylinderSpec, RodSpec, SeparationSpec


@dataclass(frozen=True)
class VehicleSpec:
    start_position: np.ndarray
    start_velocity: np.ndarray
    goal_position: np.ndarray
    goal_velocity: np.ndarray
    max_speed: float
    max_thrust_accel: float
    #: rad, bound on the angle of the thrust a from straight up (-z): |a_xy| <= tan(tilt) (-a_z),
    #: a convex second-order cone. None: no bound.
    max_tilt: float | None = None


@dataclass(frozen=True)
class TrajectorySpec:
    vehicles: Sequence[VehicleSpec]
    nodes: int = 40
    final_time: float | None = None  # None: free final time, minimise T
    time_guess: float | None = None  # T at the initial guess; None: estimated
    rods: Sequence[RodSpec] = ()
    cylinders: Sequence[CylinderSpec] = ()
    separations: Sequence[SeparationSpec] = ()
    state_trust_factor: float = 0.0  # >0 adds p and v to the trust region (x radius)
    time_trust_factor: float = 1.0  # dt^ radius relative to the thrust radius
    # What the plan's users check (SI): SCvx calls a point feasible only within half of these
    defect_tolerance_m: float = 1e-6  # position dynamics defect per interval
    defect_tolerance_mps: float = 1e-6  # velocity dynamics defect per interval
    rod_tolerance_rel: float = 1e-3  # rod length at the nodes, relative to the length
    # rod length at the middle of each interval within (1 +- this) x length (couplings.RodMidLength),
    # when rod_mid_bands (the planner's dense refinement asks for them where a rod needs them)
    rod_mid_band_rel: float = 5e-3
    rod_mid_bands: bool = False
    clearance_tolerance_m: float = 1e-6  # keep-outs and separation

    @property
    def free_time(self) -> bool:
        return self.final_time is None
