"""Planned nodes -> trajectories as the thrusts fly them: the SCvx point unpacked, and the
nodes re-integrated exactly from the start with the least correction that lands on the goal.

Convention: NED, SI; ``a`` is the paper's specific thrust, the kinematic acceleration ``a + g``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.mission.model import Vehicle
from companion.plan.trajectory import VehicleTrajectory
from companion.plan.verify import Tolerances
from companion.scvx.problems.trajectory import G_NED, TrajectoryProblem


def trajectories_from(
    problem: TrajectoryProblem, z: np.ndarray, vehicles: Sequence[Vehicle]
) -> dict[str, VehicleTrajectory]:
    x = problem.unpack(z)
    out = {}
    for k, v in enumerate(vehicles):
        p, vel, a = x["p"][k].copy(), x["v"][k].copy(), x["a"][k].copy()
        # Boundary conditions are equality constraints met to solver precision; write them
        # exactly so the plan starts and ends where the mission says, to the bit.
        p[0], vel[0] = v.start.position, v.start.velocity
        p[-1], vel[-1] = v.goal.position, v.goal.velocity
        a[0] = a[1]
        if problem.layout.free_time:
            flown = _flown(p, vel, a, x["dt"])
            # kept unless it takes speed, thrust or tilt past a tenth of the verifier's slack
            if (
                _limit_excess(v, *flown[1:])
                <= max(_limit_excess(v, vel, a), 0.0) + 0.1 * Tolerances().limit_rel
            ):
                p, vel, a = flown
        out[v.name] = VehicleTrajectory(v.name, x["t"].copy(), p, vel, a)
    return out


#: Largest difference (m, m/s) between the planned nodes and the thrusts integrated from the
#: start that is left alone by _flown (a tenth of the re-check's 1e-5).
FLOWN_DRIFT = 1e-6


def _limit_excess(v: Vehicle, vel: np.ndarray, a: np.ndarray) -> float:
    """How far the worst of speed, thrust and tilt is beyond its limit (relative; < 0: inside)."""
    lim = v.limits
    out = (
        max(
            float(np.linalg.norm(vel, axis=1).max()) / lim.max_speed,
            float(np.linalg.norm(a, axis=1).max()) / lim.max_thrust_accel,
        )
        - 1.0
    )
    if lim.max_tilt_deg is not None:
        tilt = np.degrees(np.arctan2(np.linalg.norm(a[:, :2], axis=1), -a[:, 2]))
        out = max(out, float(tilt.max()) / lim.max_tilt_deg - 1.0)
    return out


def _flown(p: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float):
    """The nodes as the thrusts fly them. SCvx meets each interval's dynamics to about 1e-9 in
    scaled units, and that residue can have one sign all along: summed over the flight it moved
    the re-integrated end 1e-5 m off the planned one. So the thrusts get the least-squares
    correction that makes the discrete dynamics, integrated exactly from the start, end on the
    goal state (per axis a constant plus a ramp, 1e-7 m/s^2 here, on the intervals whose thrust
    is clear of zero), and the nodes are that integration: consistent with the thrusts to
    rounding, which is what the autopilot's feed-forward and the independent re-check assume.
    A plan that drifts by at most FLOWN_DRIFT is returned as it is, and trajectories_from keeps
    the correction only if it takes speed, thrust and tilt no more than a tenth of the
    verifier's slack past their limits. Returns (p, v, a)."""
    n = p.shape[0]
    if n < 3 or not dt > 0.0:
        return p, v, a
    acc = a[1:] + G_NED  # kinematic acceleration per interval 1..N-1

    def integrate(acc):
        # exact integration of piecewise-constant acceleration, as running sums (numpy's cumsum
        # adds in order: the velocities are the loop's to the bit, the positions to rounding)
        vel = np.cumsum(np.vstack([v[:1], acc * dt]), axis=0)
        pos = np.cumsum(np.vstack([p[:1], vel[:-1] * dt + acc * dt * dt / 2]), axis=0)
        return pos, vel

    pos, vel = integrate(acc)
    drift = max(float(np.abs(pos - p).max()), float(np.abs(vel - v).max()))
    if drift <= FLOWN_DRIFT:
        return p, v, a  # consistent already
    # Only thrusts clear of zero take the correction: at the tilt cone's apex (free fall) a
    # nanometre per second squared is any tilt at all.
    clear = np.linalg.norm(a[1:], axis=1) >= 0.05 * np.linalg.norm(a[1:], axis=1).max(initial=0.0)
    # weight of interval i's acceleration in the end position, in units of dt^2
    w = ((n - 1 - np.arange(1, n)) + 0.5) * clear
    one = clear.astype(float)
    e_p, e_v = pos[-1] - p[-1], vel[-1] - v[-1]
    # d(v_end) = dt (alpha sum 1 + beta sum w), d(p_end) = dt^2 (alpha sum w + beta sum w^2)
    system = np.array([[dt * one.sum(), dt * w.sum()], [dt * dt * w.sum(), dt * dt * (w @ w)]])
    if not np.linalg.cond(system) < 1e12:
        return p, v, a
    coef = np.linalg.solve(system, -np.vstack([e_v, e_p]))  # (2, 3): alpha, beta per axis
    acc = acc + one[:, None] * coef[0][None, :] + w[:, None] * coef[1][None, :]
    pos, vel = integrate(acc)
    pos[-1], vel[-1] = p[-1], v[-1]  # equal to rounding: the goal state, to the bit
    thrust = np.empty_like(a)
    thrust[1:] = acc - G_NED
    thrust[0] = thrust[1]
    return pos, vel, thrust
