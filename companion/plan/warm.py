"""Replanning in flight: from the vehicles' current states to the same goals, warm-started
from what is left of the plan being flown.

Pure numerics (no I/O). The guess for the new plan is the previous plan's remainder from
``at`` seconds onwards, resampled onto the new plan's nodes, with the gap between where the
vehicle is and where the old plan said it would be (the disturbance) blended out linearly
over the remainder: the guess starts exactly at the measured state and ends exactly at the
goal, so SCvx begins next to a dynamically consistent, nearly optimal trajectory and the
subproblem of this mission's shape is reused from the cache (no build).

Convention: NED, SI; ``thrust_accel`` is the paper's specific thrust ``a`` (the kinematic
acceleration is ``a + g``), exactly as VehicleTrajectory stores it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ..mission.model import BoundaryState, Mission, Vehicle
from ..scvx.problems.trajectory import TrajectoryProblem
from .planner import Plan, ProgressCallback, plan_mission
from .trajectory import VehicleTrajectory

#: A remainder shorter than this is not worth a warm start (the straight-line guess is as good).
MIN_REMAINDER_S = 1e-3


@dataclasses.dataclass(frozen=True)
class MeasuredState:
    """Where a vehicle is now, in the mission frame (NED m, m/s)."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)


def mission_from_states(mission: Mission, states: Mapping[str, MeasuredState]) -> Mission:
    """The same mission with each named vehicle starting at its measured state."""
    unknown = sorted(set(states) - {v.name for v in mission.vehicles})
    if unknown:
        raise KeyError(f"no vehicle named {', '.join(unknown)} in mission {mission.name!r}")

    def moved(v: Vehicle) -> Vehicle:
        s = states.get(v.name)
        if s is None:
            return v
        px, py, pz = (float(x) for x in s.position)
        vx, vy, vz = (float(x) for x in s.velocity)
        start = BoundaryState((px, py, pz), (vx, vy, vz))
        return dataclasses.replace(v, start=start)

    return dataclasses.replace(mission, vehicles=tuple(moved(v) for v in mission.vehicles))


def remainder_guess(
    previous: Mapping[str, VehicleTrajectory],
    names: Sequence[str],
    at: float,
    starts: Mapping[str, BoundaryState],
    nodes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """(p, v, a, dt) of shape (K, N, 3) x3 and the time step: the previous plans of ``names``
    from ``at`` seconds on, on ``nodes`` uniform nodes over the longest remainder, shifted so
    that node 0 is each vehicle's new start. None when there is nothing left to warm-start
    from (a name missing, or the remainder shorter than MIN_REMAINDER_S)."""
    if any(n not in previous for n in names):
        return None
    remaining = max(previous[n].final_time for n in names) - at
    if not remaining > MIN_REMAINDER_S:
        return None
    t = at + np.linspace(0.0, remaining, nodes)
    fade = (1.0 - np.linspace(0.0, 1.0, nodes))[:, None]  # 1 at the start, 0 at the goal
    p, v, a = [], [], []
    for n in names:
        s = previous[n].sample(t)
        start = starts[n]
        p.append(s.position + fade * (np.asarray(start.position) - s.position[0]))
        v.append(s.velocity + fade * (np.asarray(start.velocity) - s.velocity[0]))
        a.append(s.thrust_accel)
    return np.stack(p), np.stack(v), np.stack(a), remaining / (nodes - 1)


def replan(
    mission: Mission,
    previous: Plan | Mapping[str, VehicleTrajectory],
    at: float,
    states: Mapping[str, MeasuredState],
    on_iteration: ProgressCallback | None = None,
) -> Plan:
    """Plan ``mission`` again from the vehicles' measured ``states``, ``at`` seconds into the
    flight of ``previous`` (its Plan, or its trajectories by name, mission frame), warm-started
    from its remainder. Given the Plan, the warm start also carries its dense repairs
    (:func:`carry_inflations`). Vehicles without a state start where ``mission`` says. Returns
    a Plan, verified like any other; the new plan's time 0 is the moment of the states."""
    moved = mission_from_states(mission, states)
    starts = {v.name: v.start for v in moved.vehicles}
    flown = previous.trajectories if isinstance(previous, Plan) else previous

    def guess(problem, vehicles) -> np.ndarray | None:
        names = [v.name for v in vehicles]
        if isinstance(previous, Plan):
            carry_inflations(previous, problem, names)
        found = remainder_guess(flown, names, at, starts, problem.N)
        return None if found is None else problem.pack(*found)

    return plan_mission(moved, on_iteration, initial_guess=guess)


def carry_inflations(previous: Plan, problem: TrajectoryProblem, names: Sequence[str]) -> bool:
    """Start ``problem`` (the group ``names``) with the node-bound inflations its group's
    problem in ``previous`` ended with: what the dense refinement found the nodes need so that
    the chords between them clear the keep-outs and separations (companion.plan.repair). The
    remainder is flown on the same number of nodes over less time, so its chords are shorter
    and the inflations (millimetres) are if anything generous; the refinement still checks the
    new plan and adds to them where they fall short. Without them a replan repeats the round
    that found them: the rod pair's replan took 3 + 1 iterations. Only between problems of one
    structure (the same terms in the same order). True when they were carried."""
    old = next((g.problem for g in previous.groups if list(g.vehicles) == list(names)), None)
    if old is None or old.structure_key() != problem.structure_key():
        return False
    for before, now in zip(old.inequality_terms, problem.inequality_terms, strict=True):
        now.inflation = before.inflation
    return True
