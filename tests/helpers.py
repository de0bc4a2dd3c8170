"""Shared builders for tests: missions as typed data, and the bisection reference optimum."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import cvxpy as cp
import numpy as np

from companion.mission.model import (
    BoundaryState,
    Cylinder,
    GeoPoint,
    Limits,
    Link,
    Mission,
    PlannerSettings,
    ScvxSettings,
    Vehicle,
)
from companion.scvx.problems.trajectory import TrajectoryProblem, TrajectorySpec, VehicleSpec

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
#: The repository's folders, wherever pytest is started from.
ROOT = Path(__file__).resolve().parent.parent
MISSION_CONFIGS = ROOT / "mission_configs"

#: The smallest valid mission file as text: one vehicle, a short hop (tests edit it in place).
HOP_MISSION = """\
name: hop
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 5.0, max_thrust_accel: 15.0}
planner: {final_time: free, nodes: 20}
vehicles:
  - name: alpha
    start: {position: [0, 0, -2], velocity: [0, 0, 0]}
    goal:  {position: [8, 3, -4], velocity: [0, 0, 0]}
"""


def vehicle(name: str, start, goal, v0=(0, 0, 0), vf=(0, 0, 0), vmax=5.0, amax=15.0) -> Vehicle:
    f = lambda x: tuple(float(c) for c in x)  # noqa: E731
    return Vehicle(name, BoundaryState(f(start), f(v0)), BoundaryState(f(goal), f(vf)), Limits(vmax, amax))


def mission(
    vehicles: Sequence[Vehicle],
    nodes: int = 40,
    final_time: float | None = None,
    links: Sequence[Link] = (),
    obstacles: Sequence[Cylinder] = (),
    separation=None,
    scvx: ScvxSettings = ScvxSettings(),
    name: str = "test",
) -> Mission:
    return Mission(
        name,
        ORIGIN,
        PlannerSettings(final_time=final_time, nodes=nodes, scvx=scvx),
        tuple(vehicles),
        tuple(links),
        tuple(obstacles),
        separation,
    )


def spec_of(v: Vehicle) -> VehicleSpec:
    """The planner's own translation (its tilt bound included)."""
    from companion.plan.planner import vehicle_spec

    return vehicle_spec(v)


def fixed_time_feasible(v: Vehicle, nodes: int, T: float) -> bool:
    """Is the (convex) fixed-final-time problem feasible? Its own cvxpy problem, no SCvx."""
    problem = TrajectoryProblem(TrajectorySpec([spec_of(v)], nodes=nodes, final_time=T))
    z = cp.Variable(problem.n)
    data = {name: cp.Parameter(np.shape(v), value=v) for name, v in problem.data().items()}
    check = cp.Problem(cp.Minimize(0), problem.convex_constraints(z, data))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "inaccurate" is in the status
            check.solve(solver=cp.CLARABEL)
    except cp.SolverError:  # numerically on the edge: count as infeasible
        return False
    return check.status == cp.OPTIMAL


def bisect_min_time(v: Vehicle, nodes: int, rel_tol: float = 1e-4) -> float:
    """The discretised global minimum time: the fixed-T problem is convex, feasibility is
    monotone in T (quasi-convexity), so bisection finds T* to rel_tol. Returns a feasible T."""
    lo, hi = 0.0, 1.0
    while not fixed_time_feasible(v, nodes, hi):
        lo, hi = hi, 2 * hi
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if fixed_time_feasible(v, nodes, mid):
            hi = mid
        else:
            lo = mid
    return hi


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    from companion.mavlink.ports import free_udp_ports

    return free_udp_ports(1)


def wait_until(condition, timeout_s: float = 3.0, poll_s: float = 0.005) -> bool:
    """Poll ``condition()`` until it is true or ``timeout_s`` passes; returns its last value."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        if condition():
            return True
        if time.monotonic() > deadline:
            return bool(condition())
        time.sleep(poll_s)
