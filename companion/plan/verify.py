"""Checks a plan against the NON-linearised constraints, at the nodes and densely between them.

SCvx can converge to a point that violates the true constraints (the seed, section 5), and a
vehicle flies between nodes where no constraint was imposed. ``feasible`` is true only if every
check below passes; the worst margins are reported either way (SI units, negative = violated).

Dense checks sample the trajectories at ``dense_rate_hz`` (the setpoint rate) with the same
interpolation the daemon streams (:meth:`VehicleTrajectory.sample`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List

import numpy as np

from companion.mission.model import Mission
from companion.plan.trajectory import VehicleTrajectory, dense_times
from companion.scvx.geometry import clip_segments_to_band, in_height_band, segment_point_distance
from companion.scvx.problems.trajectory import G_NED


@dataclass(frozen=True)
class Tolerances:
    defect_m: float = 1e-6  # position dynamics defect per interval
    defect_mps: float = 1e-6  # velocity dynamics defect per interval
    limit_rel: float = 1e-6  # |v| <= vmax (1 + tol), |a| <= amax (1 + tol)
    rod_node_rel: float = 1e-3  # |p_i - p_j| within length (1 +- tol) at nodes
    rod_dense_rel: float = 1e-2  # ... and between nodes (a rod's ends fly chords, not arcs)
    clearance_m: float = 1e-6  # obstacle clearance and separation >= -tol
    dense_rate_hz: float = 50.0


@dataclass
class Verification:
    feasible: bool
    margins: Dict[str, float] = field(default_factory=dict)
    violations: List[str] = field(default_factory=list)


class _Checker:
    def __init__(self) -> None:
        self.margins: Dict[str, float] = {}
        self.violations: List[str] = []

    def worst(self, key: str, value: float, smaller_is_worse: bool = True) -> None:
        old = self.margins.get(key)
        if old is None or (value < old if smaller_is_worse else value > old):
            self.margins[key] = float(value)

    def fail(self, message: str) -> None:
        self.violations.append(message)


def verify(mission: Mission, trajectories: Dict[str, VehicleTrajectory], tol: Tolerances = Tolerances()) -> Verification:
    c = _Checker()
    for v in mission.vehicles:
        _check_vehicle(c, v, trajectories[v.name], tol)
    times = dense_times(trajectories.values(), tol.dense_rate_hz)
    dense = {name: tr.sample(times) for name, tr in trajectories.items()}
    nodes = {name: tr.position for name, tr in trajectories.items()}
    # Node-wise pairing is valid: a rod or a separation constraint puts both vehicles on one
    # time grid (see planner.coupled_groups).
    for where, pos in (("nodes", nodes), ("dense", {n: s.position for n, s in dense.items()})):
        _check_obstacles(c, mission, pos, where, tol)
        _check_links(c, mission, pos, where, tol)
        _check_separation(c, mission, pos, where, tol)
    return Verification(not c.violations, c.margins, c.violations)


def _check_vehicle(c: _Checker, v, tr: VehicleTrajectory, tol: Tolerances) -> None:
    p, vel, a, t = tr.position, tr.velocity, tr.thrust_accel, tr.t
    dt = np.diff(t)[:, None]
    acc = a[1:] + G_NED
    hp = np.abs(p[1:] - p[:-1] - vel[:-1] * dt - acc * dt * dt / 2).max(initial=0.0)
    hv = np.abs(vel[1:] - vel[:-1] - acc * dt).max(initial=0.0)
    c.worst("dynamics_position_defect_m", hp, smaller_is_worse=False)
    c.worst("dynamics_velocity_defect_mps", hv, smaller_is_worse=False)
    if hp > tol.defect_m or hv > tol.defect_mps:
        c.fail(f"{v.name}: dynamics defect {hp:.2e} m / {hv:.2e} m/s exceeds {tol.defect_m:g}")
    vmax, amax = v.limits.max_speed, v.limits.max_thrust_accel
    speed = np.linalg.norm(vel, axis=1).max()
    thrust = np.linalg.norm(a, axis=1).max()
    c.worst("speed_margin_mps", vmax - speed)
    c.worst("thrust_margin_mps2", amax - thrust)
    if speed > vmax * (1 + tol.limit_rel):
        c.fail(f"{v.name}: speed {speed:.6f} m/s exceeds max_speed {vmax:g}")
    if thrust > amax * (1 + tol.limit_rel):
        c.fail(f"{v.name}: thrust {thrust:.6f} m/s^2 exceeds max_thrust_accel {amax:g}")
    if v.limits.max_tilt_deg is not None:
        tilt = float(np.degrees(np.arctan2(np.linalg.norm(a[:, :2], axis=1), -a[:, 2])).max())
        c.worst("tilt_margin_deg", v.limits.max_tilt_deg - tilt)
        if tilt > v.limits.max_tilt_deg * (1 + tol.limit_rel):
            c.fail(f"{v.name}: thrust tilt {tilt:.4f} deg exceeds max_tilt_deg {v.limits.max_tilt_deg:g}")
    bc = max(np.abs(p[0] - v.start.position).max(), np.abs(vel[0] - v.start.velocity).max(),
             np.abs(p[-1] - v.goal.position).max(), np.abs(vel[-1] - v.goal.velocity).max())
    c.worst("boundary_error", bc, smaller_is_worse=False)
    if bc > 0:
        c.fail(f"{v.name}: boundary conditions off by {bc:.2e}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(a)) and np.all(np.isfinite(t))):
        c.fail(f"{v.name}: non-finite values in the trajectory")


def _check_obstacles(c: _Checker, mission: Mission, pos: Dict[str, np.ndarray], where: str, tol: Tolerances) -> None:
    for j, ob in enumerate(mission.obstacles):
        centre = np.array(ob.center, float)
        for name, p in pos.items():
            inside = in_height_band(p[:, 2], ob.z_range)
            if not inside.any():
                continue
            clearance = (np.linalg.norm(p[inside, :2] - centre, axis=1) - ob.keep_out).min()
            c.worst(f"obstacle_clearance_{where}_m", clearance)
            if clearance < -tol.clearance_m:
                c.fail(f"{name} enters obstacle {j} keep-out by {-clearance:.3f} m ({where})")
        for link in mission.links:
            a, b = link.between
            pa, pb = clip_segments_to_band(pos[a], pos[b], ob.z_range)
            if pa is None:
                continue
            clearance = (segment_point_distance(pa[:, :2], pb[:, :2], centre) - ob.keep_out).min()
            c.worst(f"rod_obstacle_clearance_{where}_m", clearance)
            if clearance < -tol.clearance_m:
                c.fail(f"rod {a}-{b} enters obstacle {j} keep-out by {-clearance:.3f} m ({where})")


def _check_links(c: _Checker, mission: Mission, pos: Dict[str, np.ndarray], where: str, tol: Tolerances) -> None:
    rel = tol.rod_node_rel if where == "nodes" else tol.rod_dense_rel
    for link in mission.links:
        a, b = link.between
        diff = pos[a] - pos[b]
        err = np.abs(np.linalg.norm(diff, axis=1) - link.length).max()
        c.worst(f"rod_length_error_{where}_m", err, smaller_is_worse=False)
        if err > rel * link.length:
            c.fail(f"rod {a}-{b} length off by {err:.4f} m ({where}; allowed {rel * link.length:.4f})")
        if link.max_slope_deg is not None and where == "nodes":
            allowed = link.length * np.sin(np.radians(link.max_slope_deg))
            slope_margin = (allowed - np.abs(diff[:, 2])).min()
            c.worst("rod_slope_margin_m", slope_margin)
            if slope_margin < -tol.clearance_m:
                c.fail(f"rod {a}-{b} exceeds max_slope_deg {link.max_slope_deg:g} by {-slope_margin:.4f} m of height")


def _check_separation(c: _Checker, mission: Mission, pos: Dict[str, np.ndarray], where: str, tol: Tolerances) -> None:
    if mission.separation is None:
        return
    linked = {frozenset(link.between) for link in mission.links}
    names = [v.name for v in mission.vehicles]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if frozenset((a, b)) in linked:
                continue
            margin = (np.linalg.norm(pos[a] - pos[b], axis=1) - mission.separation).min()
            c.worst(f"separation_margin_{where}_m", margin)
            if margin < -tol.clearance_m:
                c.fail(f"{a} and {b} closer than separation {mission.separation:g} m by {-margin:.3f} m ({where})")
