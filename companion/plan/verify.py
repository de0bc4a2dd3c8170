"""Checks a plan against the NON-linearised constraints, at the nodes and densely between them.

SCvx can converge to a point that violates the true constraints (the seed, section 5), and a
vehicle flies between nodes where no constraint was imposed. ``feasible`` is true only if every
check below passes; the worst margins are reported either way (SI units, negative = violated).

Dense checks evaluate the trajectories with the same interpolation the daemon streams
(:meth:`VehicleTrajectory.sample`), on a grid at ``dense_rate_hz`` (the setpoint rate) plus
``SAMPLES_PER_INTERVAL`` points inside every interval. Obstacle clearance (vehicles and rods)
and separation are continuous in time: every local minimum of the sampled margin is refined by
a zooming search (ZOOM_INTERVALS), so a chord that dips into a keep-out between two samples is caught
(a 50 Hz sampling alone misses cuts of a fraction of a millimetre between its samples).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.mission.limits import DENSE_RATE_HZ, DENSE_SAMPLES_PER_INTERVAL
from companion.mission.model import Mission
from companion.plan.trajectory import VehicleTrajectory, dense_times
from companion.scvx.geometry import (
    band_segment_distance,
    clip_segments_to_band,
    in_height_band,
    segment_point_distance,
)
from companion.scvx.problems.trajectory import G_NED


@dataclass(frozen=True)
class Tolerances:
    defect_m: float = 1e-6  # position dynamics defect per interval
    defect_mps: float = 1e-6  # velocity dynamics defect per interval
    limit_rel: float = 1e-6  # |v| <= vmax (1 + tol), |a| <= amax (1 + tol)
    rod_node_rel: float = 1e-3  # |p_i - p_j| within length (1 +- tol) at nodes
    rod_dense_rel: float = 1e-2  # ... and between nodes (a rod's ends fly chords, not arcs)
    clearance_m: float = 1e-6  # obstacle clearance and separation >= -tol
    dense_rate_hz: float = DENSE_RATE_HZ


@dataclass
class Verification:
    feasible: bool
    margins: dict[str, float] = field(default_factory=dict)
    violations: list[str] = field(default_factory=list)


def _m(x: float) -> str:
    """metres for a message: millimetres shown, smaller amounts not rounded away to 0.000"""
    return f"{x:.3f}" if abs(x) >= 1e-3 else f"{x:.1e}"


class _Checker:
    def __init__(self) -> None:
        self.margins: dict[str, float] = {}
        self.violations: list[str] = []

    def worst(self, key: str, value: float, smaller_is_worse: bool = True) -> None:
        old = self.margins.get(key)
        if old is None or (value < old if smaller_is_worse else value > old):
            self.margins[key] = float(value)

    def fail(self, message: str) -> None:
        self.violations.append(message)


#: Points inside every interval on top of the setpoint-rate grid (see the module docstring);
#: defined with the limits, where `validate` bounds the cost of these checks.
SAMPLES_PER_INTERVAL = DENSE_SAMPLES_PER_INTERVAL
#: Each local minimum is refined by zooming: its bracket (two grid steps) is sampled at
#: ZOOM_INTERVALS + 1 evenly spaced points in one call of the margin, and the two intervals
#: around the lowest sample are the next bracket (a unimodal function's minimum lies in them,
#: the same guarantee as a golden-section step). The bracket shrinks by ZOOM_INTERVALS / 2 per
#: call where golden-section search shrinks it by 0.618 per call: the calls, not the points,
#: are what the checks pay for (each is a few numpy operations on small arrays).
ZOOM_INTERVALS = 64
#: ... ZOOM_STEPS times: (2/64)^6 = 9e-10, the 40 golden-section steps' 0.618^40 = 4e-9 or
#: better, so a 40 ms bracket ends below 40 ps (a margin changing at 10 m/s then moves by less
#: than a nanometre across it, and at a smooth minimum by far less). Six calls of 65 points
#: cost less than ten of 17 (measured: the rod mission's dense checks, 30 % less), for the same
#: final bracket.
ZOOM_STEPS = 6
#: Only local minima of a sampled margin below this (m) are refined: between two samples of
#: this grid a margin cannot fall by anything near 0.1 m (that would take a curvature of
#: thousands of m/s^2), so higher ones cannot hide a violation. Hold phases and parallel
#: flight make long plateaus of equal samples: each is refined once.
REFINE_BELOW_M = 0.1
MAX_REFINED = 512


def check_times(trajectories, rate_hz: float) -> np.ndarray:
    """The grid of the dense checks (shared with the planner's refinement)."""
    return dense_times(list(trajectories), rate_hz, per_interval=SAMPLES_PER_INTERVAL)


def continuous_minimum(
    f: Callable[[np.ndarray], np.ndarray], times: np.ndarray, refine_below: float = math.inf
) -> tuple[float, float]:
    """(min, where) of f over [times[0], times[-1]]: the sampled minimum, with every local
    minimum of the samples below ``refine_below`` refined by zooming in on its two
    neighbouring grid steps (a plateau once, at its start; the MAX_REFINED lowest if there are
    more). ``f`` maps an array of times to values (+inf where it does not apply); ``where`` is
    nan if f never applies."""
    t = np.asarray(times, float)
    v = np.asarray(f(t), float)
    if t.size == 0 or not np.isfinite(v).any():
        return math.inf, math.nan
    k0 = int(np.argmin(v))
    best, at = float(v[k0]), float(t[k0])
    if t.size < 2:
        return best, at
    left, right = np.r_[math.inf, v[:-1]], np.r_[v[1:], math.inf]
    k = np.flatnonzero(np.isfinite(v) & (v <= left) & (v <= right) & (v != left) & (v < refine_below))
    if k.size == 0:
        return best, at
    if k.size > MAX_REFINED:
        k = k[np.argsort(v[k], kind="stable")[:MAX_REFINED]]
    a, b = t[np.maximum(k - 1, 0)], t[np.minimum(k + 1, t.size - 1)]
    fractions = np.linspace(0.0, 1.0, ZOOM_INTERVALS + 1)
    rows = np.arange(k.size)
    for _ in range(ZOOM_STEPS):
        x = a[:, None] + (b - a)[:, None] * fractions  # (brackets, ZOOM_INTERVALS + 1)
        fx = np.asarray(f(x.reshape(-1)), float).reshape(x.shape)
        j = np.argmin(fx, axis=1)
        low = fx[rows, j]
        i = int(np.argmin(low))
        if low[i] < best:
            best, at = float(low[i]), float(x[i, j[i]])
        a = x[rows, np.maximum(j - 1, 0)]
        b = x[rows, np.minimum(j + 1, ZOOM_INTERVALS)]
    return best, at


def obstacle_margin(
    tr: VehicleTrajectory, center, keep_out: float, z_range
) -> Callable[[np.ndarray], np.ndarray]:
    """t -> horizontal distance to the axis minus keep_out, where the vehicle is inside the
    height band (+inf elsewhere)."""
    centre = np.asarray(center, float)

    def margin(t):
        p = tr.position_at(t)
        return np.where(
            in_height_band(p[:, 2], z_range), np.linalg.norm(p[:, :2] - centre, axis=1) - keep_out, math.inf
        )

    return margin


def rod_obstacle_margin(
    tr_a: VehicleTrajectory, tr_b: VehicleTrajectory, center, keep_out: float, z_range
) -> Callable[[np.ndarray], np.ndarray]:
    """The same for the rod, the segment between two vehicles (its part inside the band)."""
    centre = np.asarray(center, float)

    def margin(t):
        return band_segment_distance(tr_a.position_at(t), tr_b.position_at(t), centre, z_range) - keep_out

    return margin


def rod_length_margin(
    tr_a: VehicleTrajectory, tr_b: VehicleTrajectory, length: float, allowed: float
) -> Callable[[np.ndarray], np.ndarray]:
    """t -> how far the rod between two vehicles is inside ``length +- allowed`` (m)."""

    def margin(t):
        return allowed - np.abs(np.linalg.norm(tr_a.position_at(t) - tr_b.position_at(t), axis=1) - length)

    return margin


def separation_margin(
    tr_a: VehicleTrajectory, tr_b: VehicleTrajectory, distance: float
) -> Callable[[np.ndarray], np.ndarray]:
    """t -> distance between two vehicles minus the separation."""

    def margin(t):
        return np.linalg.norm(tr_a.position_at(t) - tr_b.position_at(t), axis=1) - distance

    return margin


def verify(
    mission: Mission, trajectories: dict[str, VehicleTrajectory], tol: Tolerances = Tolerances()
) -> Verification:
    c = _Checker()
    for v in mission.vehicles:
        _check_vehicle(c, v, trajectories[v.name], tol)
    if not (mission.obstacles or mission.links or mission.separation is not None):
        # (no keep-out, rod or separation: nothing more to check, at the nodes or between them)
        return Verification(not c.violations, c.margins, c.violations)
    times = check_times(trajectories.values(), tol.dense_rate_hz)
    nodes = {name: tr.position for name, tr in trajectories.items()}
    # Node-wise pairing is valid: a rod or a separation constraint puts both vehicles on one
    # time grid (see planner.coupled_groups).
    _check_obstacles(c, mission, nodes, "nodes", tol)
    _check_links(c, mission, nodes, "nodes", tol)
    _check_separation(c, mission, nodes, "nodes", tol)
    _check_obstacles_continuous(c, mission, trajectories, times, tol)
    _check_links(c, mission, {name: tr.position_at(times) for name, tr in trajectories.items()}, "dense", tol)
    _check_separation_continuous(c, mission, trajectories, times, tol)
    return Verification(not c.violations, c.margins, c.violations)


def boundary_violations(mission: Mission, tol: Tolerances = Tolerances()) -> list[str]:
    """What no plan of ``mission`` can pass: :func:`verify`'s node checks at the vehicles'
    start and goal states, which every plan keeps exactly (its first and last nodes), and their
    speeds. The loader refuses a mission file with any of these (companion.mission.checks); a
    mission made from measured states (companion.plan.warm.replan: a gust can push a vehicle
    into a keep-out, or a rod through one) is checked here, so that the planner can say so at
    once instead of spending its iterations on a point the verification must reject (a rigid
    triangle pushed into a pillar: 79 iterations, then infeasible)."""
    c = _Checker()
    for end in ("start", "goal"):
        states = {v.name: getattr(v, end) for v in mission.vehicles}
        for v in mission.vehicles:
            speed = float(np.linalg.norm(states[v.name].velocity))
            if speed > v.limits.max_speed * (1 + tol.limit_rel):
                c.fail(f"{v.name}: {end} speed {speed:.6f} m/s exceeds max_speed {v.limits.max_speed:g}")
        nodes = {name: np.array([state.position], float) for name, state in states.items()}
        _check_obstacles(c, mission, nodes, end, tol)
        _check_links(c, mission, nodes, end, tol)
        _check_separation(c, mission, nodes, end, tol)
    return c.violations


def _check_obstacles_continuous(
    c: _Checker, mission: Mission, tracks: dict[str, VehicleTrajectory], times: np.ndarray, tol: Tolerances
) -> None:
    for j, ob in enumerate(mission.obstacles):
        for name, tr in tracks.items():
            clearance, _ = continuous_minimum(
                obstacle_margin(tr, ob.center, ob.keep_out, ob.z_range), times, REFINE_BELOW_M
            )
            if not math.isfinite(clearance):
                continue
            c.worst("obstacle_clearance_dense_m", clearance)
            if clearance < -tol.clearance_m:
                c.fail(f"{name} enters obstacle {j} keep-out by {_m(-clearance)} m (dense)")
        for link in mission.links:
            a, b = link.between
            clearance, _ = continuous_minimum(
                rod_obstacle_margin(tracks[a], tracks[b], ob.center, ob.keep_out, ob.z_range),
                times,
                REFINE_BELOW_M,
            )
            if not math.isfinite(clearance):
                continue
            c.worst("rod_obstacle_clearance_dense_m", clearance)
            if clearance < -tol.clearance_m:
                c.fail(f"rod {a}-{b} enters obstacle {j} keep-out by {_m(-clearance)} m (dense)")


def _check_separation_continuous(
    c: _Checker, mission: Mission, tracks: dict[str, VehicleTrajectory], times: np.ndarray, tol: Tolerances
) -> None:
    separation = mission.separation
    for a, b in mission.separated_pairs():
        assert separation is not None  # separated_pairs() is empty without a separation
        margin, _ = continuous_minimum(
            separation_margin(tracks[a], tracks[b], separation), times, REFINE_BELOW_M
        )
        c.worst("separation_margin_dense_m", margin)
        if margin < -tol.clearance_m:
            c.fail(f"{a} and {b} closer than separation {separation:g} m by {_m(-margin)} m (dense)")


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
    bc = max(
        np.abs(p[0] - v.start.position).max(),
        np.abs(vel[0] - v.start.velocity).max(),
        np.abs(p[-1] - v.goal.position).max(),
        np.abs(vel[-1] - v.goal.velocity).max(),
    )
    c.worst("boundary_error", bc, smaller_is_worse=False)
    if bc > 0:
        c.fail(f"{v.name}: boundary conditions off by {bc:.2e}")
    if not (
        np.all(np.isfinite(p))
        and np.all(np.isfinite(vel))
        and np.all(np.isfinite(a))
        and np.all(np.isfinite(t))
    ):
        c.fail(f"{v.name}: non-finite values in the trajectory")


def _check_obstacles(
    c: _Checker, mission: Mission, pos: dict[str, np.ndarray], where: str, tol: Tolerances
) -> None:
    for j, ob in enumerate(mission.obstacles):
        centre = np.array(ob.center, float)
        for name, p in pos.items():
            inside = in_height_band(p[:, 2], ob.z_range)
            if not inside.any():
                continue
            clearance = (np.linalg.norm(p[inside, :2] - centre, axis=1) - ob.keep_out).min()
            c.worst(f"obstacle_clearance_{where}_m", clearance)
            if clearance < -tol.clearance_m:
                c.fail(f"{name} enters obstacle {j} keep-out by {_m(-clearance)} m ({where})")
        for link in mission.links:
            a, b = link.between
            pa, pb = clip_segments_to_band(pos[a], pos[b], ob.z_range)
            if pa is None:
                continue
            clearance = (segment_point_distance(pa[:, :2], pb[:, :2], centre) - ob.keep_out).min()
            c.worst(f"rod_obstacle_clearance_{where}_m", clearance)
            if clearance < -tol.clearance_m:
                c.fail(f"rod {a}-{b} enters obstacle {j} keep-out by {_m(-clearance)} m ({where})")


def _check_links(
    c: _Checker, mission: Mission, pos: dict[str, np.ndarray], where: str, tol: Tolerances
) -> None:
    rel = tol.rod_dense_rel if where == "dense" else tol.rod_node_rel  # nodes, start or goal
    for link in mission.links:
        a, b = link.between
        diff = pos[a] - pos[b]
        err = np.abs(np.linalg.norm(diff, axis=1) - link.length).max()
        c.worst(f"rod_length_error_{where}_m", err, smaller_is_worse=False)
        if err > rel * link.length:
            c.fail(f"rod {a}-{b} length off by {err:.4f} m ({where}; allowed {rel * link.length:.4f})")
        allowed = link.max_height_difference
        if allowed is not None and where != "dense":
            slope_margin = (allowed - np.abs(diff[:, 2])).min()
            c.worst("rod_slope_margin_m", slope_margin)
            if slope_margin < -tol.clearance_m:
                c.fail(
                    f"rod {a}-{b} exceeds max_slope_deg {link.max_slope_deg:g} by {-slope_margin:.4f} m of height"
                )


def _check_separation(
    c: _Checker, mission: Mission, pos: dict[str, np.ndarray], where: str, tol: Tolerances
) -> None:
    for a, b in mission.separated_pairs():
        margin = (np.linalg.norm(pos[a] - pos[b], axis=1) - mission.separation).min()
        c.worst(f"separation_margin_{where}_m", margin)
        if margin < -tol.clearance_m:
            c.fail(
                f"{a} and {b} closer than separation {mission.separation:g} m by {_m(-margin)} m ({where})"
            )
