"""The first reference point of a trajectory problem: straight lines at T_guess, bent to break
the symmetries SCvx cannot break itself.

Vehicles joined by rods move as one rigid body: their centroid follows the Hermite path and
their offsets rotate smoothly from the start to the goal attitude (a rod that turns round would
otherwise shrink to nothing mid-flight, where its gradient vanishes).

A straight path through a pillar's axis, or four vehicles meeting at one point, give
linearisations with zero gradient (the push-out direction is undefined) and SCvx would stall
there. So: every rigid cluster (vehicles joined by rods) is translated sideways around each
obstacle its path crosses (rods keep their length under a translation), and with separation
constraints every cluster keeps to its right, roundabout-style. Velocities and thrusts are
finite differences of the bent paths: the guess is nearly dynamically consistent, so the first
linearisation is a good one.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from companion.scvx.graph import connected_components
from companion.scvx.problems.dynamics import G_NED
from companion.scvx.problems.spec import TrajectorySpec, VehicleSpec

if TYPE_CHECKING:
    from companion.scvx.problems.trajectory import TrajectoryProblem


def initial_guess(problem: TrajectoryProblem) -> np.ndarray:
    """The guess of :meth:`TrajectoryProblem.initial_guess` (see the module docstring)."""
    N, T = problem.N, problem.T_guess
    s = np.linspace(0.0, 1.0, N)
    vs = problem.spec.vehicles
    p = _hermite(vs, s, T)
    for members in rigid_clusters(problem.spec):
        if len(members) > 1:
            p[members] = _rigid_interpolation(p[members], s)
        centroid = p[members].mean(axis=0)  # (N, 3)
        extent = max(float(np.linalg.norm(p[m, 0] - centroid[0])) for m in members)
        p[members, :, :2] += _cluster_shift(centroid, extent, s, problem.spec)[None]
    dt = T / (N - 1)
    v, a = _kinematics(p, vs, dt)
    return problem.pack(p, v, a, dt)


def rigid_clusters(spec: TrajectorySpec) -> list[list[int]]:
    """The vehicles joined by rods, cluster by cluster."""
    return connected_components(len(spec.vehicles), [(r.i, r.j) for r in spec.rods])


def _hermite(vs: Sequence[VehicleSpec], s: np.ndarray, T: float) -> np.ndarray:
    """Cubic Hermite paths (K, N, 3) between the boundary states: smooth, and right at both
    ends."""
    p0, pf = (
        np.array([getattr(v, f) for v in vs], float)[:, None, :] for f in ("start_position", "goal_position")
    )
    v0, vf = (
        np.array([getattr(v, f) for v in vs], float)[:, None, :] for f in ("start_velocity", "goal_velocity")
    )
    h = s[None, :, None]
    return (
        (2 * h**3 - 3 * h**2 + 1) * p0
        + (h**3 - 2 * h**2 + h) * T * v0
        + (-2 * h**3 + 3 * h**2) * pf
        + (h**3 - h**2) * T * vf
    )


def _cluster_shift(centroid: np.ndarray, extent: float, s: np.ndarray, spec: TrajectorySpec) -> np.ndarray:
    """The sideways translation (N, 2) of a cluster with this centroid path (N, 3) and extent
    (its members' largest distance from the centroid): keep right with separation, and round
    every pillar the path passes too close to, on the side it passes on."""
    heading = centroid[-1, :2] - centroid[0, :2]
    heading = heading / np.linalg.norm(heading) if np.linalg.norm(heading) > 1e-9 else np.array([1.0, 0.0])
    left = np.array([heading[1], -heading[0]])  # NED: north x east, left of travel
    shift = np.zeros((s.size, 2))
    if spec.separations:
        gap = max(sp_.distance for sp_ in spec.separations)
        shift += -left * gap * np.sin(np.pi * s)[:, None]  # keep right
    for group in _walls(spec, extent):
        path = centroid[:, :2] + shift
        passes = [_pass(path, s, cyl, extent) for cyl in group]
        near = [ps for ps in passes if ps is not None and ps[0] < ps[1]]
        if not near:
            continue
        if len(group) == 1:  # push sideways (across the direction of travel), to the side it passes on
            _, need, rel, peak = near[0]
            lateral = float(rel @ left)
            away = left if lateral >= 0 else -left
            shift += away * (need - abs(lateral)) * _bump(s, peak)[:, None]
            continue
        # Pillars whose keep-outs overlap are one wall: pushed round one of them, the path
        # would go into the next (a guess inside a keep-out is a local point SCvx may keep).
        # Round all of them, on the side that needs the smaller push.
        crossing = [ps for ps in passes if ps is not None]
        pushes = {
            side: max(need - float(rel @ (sign * left)) for _, need, rel, _ in crossing)
            for side, sign in (("left", 1.0), ("right", -1.0))
        }
        side = min(pushes, key=lambda k: pushes[k])
        away = left if side == "left" else -left
        peak = float(np.mean([ps[3] for ps in crossing]))
        shift += away * max(pushes[side], 0.0) * _bump(s, peak)[:, None]
    return shift


#: The guess passes a pillar at this many times its keep-out (plus the cluster's extent): a
#: margin, so that the first linearisation sees the pillar from outside.
PASS_MARGIN = 1.3


def _pass(path: np.ndarray, s: np.ndarray, cyl, extent: float):
    """(distance, need, rel, peak) of a path's closest approach to a pillar: the distance of the
    closest point of its chords (not just its nodes: coarse nodes can straddle a pillar), the
    distance it should keep, the offset from the axis, and where along the path (0..1); None
    when the closest approach is at an end (nothing to bend)."""
    need = PASS_MARGIN * (cyl.keep_out + extent)
    i, u = _closest_chord(path, np.asarray(cyl.center))
    closest = path[i] + u * (path[i + 1] - path[i])
    rel = closest - np.asarray(cyl.center)
    peak = s[i] + u * (s[i + 1] - s[i])
    if peak <= 0.0 or peak >= 1.0:
        return None
    return float(np.linalg.norm(rel)), need, rel, peak


def _walls(spec: TrajectorySpec, extent: float) -> list[list]:
    """The pillars in groups whose passing distances (PASS_MARGIN x (keep-out + extent))
    overlap: each group is passed as one wall, in the order of the mission's first member."""
    cyls = list(spec.cylinders)
    reach = [PASS_MARGIN * (c.keep_out + extent) for c in cyls]
    edges = [
        (a, b)
        for a in range(len(cyls))
        for b in range(a + 1, len(cyls))
        if np.hypot(*(np.asarray(cyls[a].center) - np.asarray(cyls[b].center))) < reach[a] + reach[b]
    ]
    return [[cyls[k] for k in sorted(group)] for group in connected_components(len(cyls), edges)]


def _kinematics(p: np.ndarray, vs: Sequence[VehicleSpec], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and thrusts (K, N, 3) of the paths p: finite differences, the boundary
    velocities exact, then moved inside the convex bounds (so that the first trust region
    meets the feasible set)."""
    v = np.gradient(p, dt, axis=1)
    v[:, 0] = [veh.start_velocity for veh in vs]
    v[:, -1] = [veh.goal_velocity for veh in vs]
    a = np.empty_like(p)
    a[:, 1:] = np.diff(v, axis=1) / dt - G_NED
    a[:, 0] = a[:, 1]
    v = _clip_norm(v, np.array([veh.max_speed for veh in vs])[:, None])
    a = _clip_norm(a, np.array([veh.max_thrust_accel for veh in vs])[:, None])
    for k, veh in enumerate(vs):
        if veh.max_tilt is not None:
            a[k] = _into_tilt_cone(a[k], veh.max_tilt)
    return v, a


def _rigid_interpolation(paths: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Members' paths (M, N, 3) replaced by a rigid motion between their end configurations:
    centroid along the mean path, offsets rotated by a slerp from identity to the rotation that
    best maps the start offsets onto the goal offsets (Kabsch), with zero rate at both ends."""
    centroid = paths.mean(axis=0)
    start, goal = paths[:, 0] - centroid[0], paths[:, -1] - centroid[-1]
    with warnings.catch_warnings():  # two members: the rotation about the rod is arbitrary
        warnings.simplefilter("ignore", UserWarning)
        rotation, _ = Rotation.align_vectors(goal, start)
    if np.allclose(rotation.apply(start), goal, atol=1e-6) is False and len(start) == 2:
        # a rod turning right round: align_vectors picks any axis; turn about the vertical
        rotation = Rotation.from_rotvec([0.0, 0.0, np.pi])
    ease = s * s * (3 - 2 * s)
    # the slerp from the identity: the rotation vector scaled (Slerp's own call costs 0.2 ms)
    turn = Rotation.from_rotvec(ease[:, None] * rotation.as_rotvec())
    offsets = np.stack([turn.apply(o) for o in start])  # (M, N, 3)
    return centroid[None] + offsets


def _closest_chord(path: np.ndarray, centre: np.ndarray) -> tuple[int, float]:
    """Index i and parameter u in [0, 1] of the point of chord [path[i], path[i+1]] (2-D)
    closest to centre."""
    a, b = path[:-1], path[1:]
    d = b - a
    dd = np.maximum(np.sum(d * d, axis=1), 1e-300)
    u = np.clip(np.sum((centre - a) * d, axis=1) / dd, 0.0, 1.0)
    dist = np.linalg.norm(a + u[:, None] * d - centre, axis=1)
    i = int(np.argmin(dist))
    return i, float(u[i])


def _into_tilt_cone(a: np.ndarray, tilt: float) -> np.ndarray:
    """Thrust vectors (M, 3) moved inside |a_xy| <= tan(tilt) (-a_z), keeping the vertical part
    (at least a little upward) and shortening the horizontal one: norms only shrink."""
    a = a.copy()
    a[:, 2] = np.minimum(a[:, 2], -1e-3)
    horizontal = np.linalg.norm(a[:, :2], axis=1)
    cap = math.tan(tilt) * -a[:, 2]
    a[:, :2] *= np.minimum(1.0, cap / np.maximum(horizontal, 1e-300))[:, None]
    return a


def _clip_norm(x: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Scale the vectors along x's last axis down to norm <= limit (broadcast)."""
    norm = np.linalg.norm(x, axis=-1)
    return x * np.minimum(1.0, limit / np.maximum(norm, 1e-300))[..., None]


def _bump(s: np.ndarray, peak: float) -> np.ndarray:
    """A smooth bump on [0, 1]: 0 at both ends, 1 at `peak`."""
    tent = np.where(s <= peak, s / max(peak, 1e-9), (1 - s) / max(1 - peak, 1e-9))
    tent = np.clip(tent, 0.0, 1.0)
    return tent * tent * (3 - 2 * tent)
