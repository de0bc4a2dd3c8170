"""Mission -> SCvx problems -> verified plan.

The steps live in their own modules: plan.flown (SCvx point -> trajectories as flown),
plan.repair (SCvx with its repair rounds), plan.history (the JSON history rows); this one
groups the vehicles, builds each group's problem and assembles the verified Plan.

Vehicles coupled by a rod or a separation constraint share one time grid (one final time,
minimised together); uncoupled vehicles are planned independently, each on its own grid.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from companion.mission.model import Mission, Vehicle
from companion.plan import exact
from companion.plan.flown import trajectories_from
from companion.plan.history import history_units
from companion.plan.repair import solve_with_dense_refinement
from companion.plan.trajectory import VehicleTrajectory
from companion.plan.verify import Tolerances, Verification, boundary_violations, verify
from companion.scvx import solver as scvx
from companion.scvx.graph import connected_components
from companion.scvx.problems.couplings import CylinderSpec, RodSpec, SeparationSpec
from companion.scvx.problems.trajectory import (
    G_NED,
    TrajectoryProblem,
    TrajectorySpec,
    VehicleSpec,
    time_estimate,
)

ProgressCallback = Callable[[str, scvx.IterationRecord, float], None]  # group, record, cost in SI


@dataclass
class GroupPlan:
    vehicles: list[str]
    converged: bool
    reason: str
    iterations: int
    history: list[dict]
    plan_time_s: float
    #: every SCvx iterate (accepted or not), scaled, and the problem that reads them: for the
    #: iteration plot, which alone needs their positions (iterate_positions, unpacked on demand)
    iterates: list[np.ndarray] = field(default_factory=list, repr=False)
    problem: TrajectoryProblem | None = field(default=None, repr=False)
    #: the final SCvx point meets the non-linear constraints at the nodes (False: SCvx
    #: converged to an infeasible point, the seed's warning; the reason says so)
    feasible_point: bool = True
    #: False when the group was not planned: a start or goal state breaks a constraint that
    #: every plan keeps at its end nodes (verify.boundary_violations; the reason says which).
    #: Its trajectories are the planner's initial guess, never a plan to fly.
    planned: bool = True
    #: Clarabel's time on the convex solve that gave SCvx its start (companion.plan.exact), 0
    #: without one: solver time outside SCvx's history
    guess_solver_time_s: float = 0.0

    @cached_property
    def iterate_positions(self) -> list[dict[str, np.ndarray]]:
        """The positions (N, 3) of every iterate, by vehicle name."""
        if self.problem is None:
            return []
        unpack = self.problem.unpack
        return [dict(zip(self.vehicles, unpack(z)["p"])) for z in self.iterates]


@dataclass
class Plan:
    mission: str
    free_time: bool
    trajectories: dict[str, VehicleTrajectory]
    groups: list[GroupPlan]
    verification: Verification
    plan_time_s: float

    @property
    def final_time(self) -> float:
        return max(tr.final_time for tr in self.trajectories.values())

    @property
    def converged(self) -> bool:
        return all(g.converged for g in self.groups)

    @property
    def feasible(self) -> bool:
        return self.converged and self.verification.feasible

    @property
    def iterations(self) -> int:
        return sum(g.iterations for g in self.groups)

    @property
    def status(self) -> str:
        """ "feasible" (fly it), "not_converged" (SCvx stopped without converging) or
        "infeasible" (converged, but the plan misses the true constraints: reasons say where)."""
        if self.feasible:
            return "feasible"
        # (a group refused before planning is infeasible as posed, whatever SCvx would do)
        return "infeasible" if all(g.converged or not g.planned for g in self.groups) else "not_converged"

    @property
    def reasons(self) -> list[str]:
        out = [
            f"{', '.join(g.vehicles)}: {g.reason}"
            for g in self.groups
            if not (g.converged and g.feasible_point)
        ]
        return out + self.verification.violations


def _group_mission(mission: Mission, vehicles: Sequence[Vehicle]) -> Mission:
    """The mission as one coupled group sees it: its vehicles and the rods between them."""
    names = {v.name for v in vehicles}
    links = tuple(link for link in mission.links if set(link.between) <= names)
    return dataclasses.replace(mission, vehicles=tuple(vehicles), links=links)


def coupled_groups(mission: Mission) -> list[list[Vehicle]]:
    """Connected components of the coupling graph (rods; separation couples every pair)."""
    index = {v.name: k for k, v in enumerate(mission.vehicles)}
    edges = [(index[link.between[0]], index[link.between[1]]) for link in mission.links]
    if mission.separation is not None:
        edges += [(i, j) for i in range(len(index)) for j in range(i + 1, len(index))]
    return [[mission.vehicles[k] for k in group] for group in connected_components(len(index), edges)]


def vehicle_spec(v: Vehicle) -> VehicleSpec:
    return VehicleSpec(
        start_position=np.array(v.start.position, float),
        start_velocity=np.array(v.start.velocity, float),
        goal_position=np.array(v.goal.position, float),
        goal_velocity=np.array(v.goal.velocity, float),
        max_speed=v.limits.max_speed,
        max_thrust_accel=v.limits.max_thrust_accel,
        max_tilt=None if v.limits.max_tilt_deg is None else math.radians(v.limits.max_tilt_deg),
    )


def _is_stationary(vehicles: Sequence[Vehicle]) -> bool:
    """Every vehicle at its goal (within 1e-9 m) and at rest at both ends. (On the mission's
    tuples: numpy's allclose cost 0.07 ms of a 8 ms plan.)"""
    return all(
        max(abs(s - g) for s, g in zip(v.start.position, v.goal.position)) <= 1e-9
        and not any(v.start.velocity)
        and not any(v.goal.velocity)
        for v in vehicles
    )


def _hover_plan(
    vehicles: Sequence[Vehicle], nodes: int, final_time: float | None
) -> dict[str, VehicleTrajectory]:
    """Every vehicle already at its goal, at rest: it hovers (a = -g) for the fixed final time,
    or for no time at all when the final time is free (minimum time is zero)."""
    t = np.linspace(0.0, final_time or 0.0, nodes)
    out = {}
    for v in vehicles:
        p = np.tile(np.array(v.start.position, float), (nodes, 1))
        p[-1] = v.goal.position  # "at the goal" is within 1e-9 m: end there exactly
        out[v.name] = VehicleTrajectory(
            v.name, t.copy(), p, np.zeros((nodes, 3)), np.tile(-G_NED, (nodes, 1))
        )
    return out


#: Positions and velocities share the trust region (x the thrust radius) when the group has
#: rods, keep-outs or separations: those are functions of positions, and a thrust step of
#: radius r moves a position by up to r x As T^2 / (2 L), tens of times r, so without it a rod's
#: linearisation error is out of the radius's reach (a rod pair turning round a pillar took 30
#: iterations). Without them it would only add rows to every solve.
STATE_TRUST_FACTOR = 1.0


def _hint(time_guess: float | None, vehicles: Sequence[Vehicle]) -> float | None:
    """The final-time hint as the first guess's flight time: never slower than the physical
    estimate (time_estimate, the time-optimal straight flight of the slowest vehicle). A slower
    guess hovers, and its first steps go into shrinking the time: measured, a hint of 10 s for
    a 3.3 s flight cost an iteration, and a hint 30 % above the optimum cost iterations in 42 of
    60 random missions. Below the estimate it is taken (the problem bounds it by the physical
    lower bound)."""
    if not time_guess:
        return time_guess
    return min(float(time_guess), max(time_estimate(vehicle_spec(v)) for v in vehicles))


def build_problem(mission: Mission, vehicles: Sequence[Vehicle]) -> TrajectoryProblem:
    """The SCvx problem of one coupled group: its vehicles, their rods, the obstacles and the
    separation between the group's vehicles that no rod joins."""
    planner = mission.planner
    index = {v.name: k for k, v in enumerate(vehicles)}
    rods = [
        RodSpec(
            index[link.between[0]],
            index[link.between[1]],
            link.length,
            link.max_height_difference,
        )
        for link in mission.links
        if link.between[0] in index
    ]
    linked = {frozenset((r.i, r.j)) for r in rods}
    separations = []
    if mission.separation is not None:
        separations = [
            SeparationSpec(i, j, mission.separation)
            for i in range(len(vehicles))
            for j in range(i + 1, len(vehicles))
            if frozenset((i, j)) not in linked
        ]
    cylinders = [
        CylinderSpec((ob.center[0], ob.center[1]), ob.keep_out, ob.z_range) for ob in mission.obstacles
    ]
    tol = Tolerances()  # what verify() will check: SCvx's "feasible" means the same
    spec = TrajectorySpec(
        vehicles=[vehicle_spec(v) for v in vehicles],
        nodes=planner.nodes,
        final_time=planner.final_time,
        time_guess=_hint(planner.time_guess, vehicles),
        rods=rods,
        cylinders=cylinders,
        separations=separations,
        # positions matter to the non-convex constraints only with rods, keep-outs or separation
        state_trust_factor=STATE_TRUST_FACTOR if (rods or cylinders or separations) else 0.0,
        defect_tolerance_m=tol.defect_m,
        defect_tolerance_mps=tol.defect_mps,
        rod_tolerance_rel=tol.rod_node_rel,
        # half what the verifier allows between the nodes: the rest is for the points off the
        # intervals' middles, where the band does not reach
        rod_mid_band_rel=0.5 * tol.rod_dense_rel,
        clearance_tolerance_m=tol.clearance_m,
    )
    return TrajectoryProblem(spec)


#: Supplies SCvx's starting point for a group: (problem, its vehicles) -> z0, or None for the
#: problem's own initial guess (companion.plan.warm builds one from a previous plan).
InitialGuess = Callable[[TrajectoryProblem, Sequence[Vehicle]], "np.ndarray | None"]


def plan_mission(
    mission: Mission,
    on_iteration: ProgressCallback | None = None,
    initial_guess: InitialGuess | None = None,
) -> Plan:
    start = time.perf_counter()
    trajectories: dict[str, VehicleTrajectory] = {}
    groups: list[GroupPlan] = []
    settings = mission.planner.scvx
    for vehicles in coupled_groups(mission):
        names = [v.name for v in vehicles]
        t0 = time.perf_counter()
        if _is_stationary(vehicles):
            trajectories.update(_hover_plan(vehicles, mission.planner.nodes, mission.planner.final_time))
            groups.append(
                GroupPlan(names, True, "already at the goal: hover plan", 0, [], time.perf_counter() - t0)
            )
            continue
        problem = build_problem(mission, vehicles)
        refused = boundary_violations(_group_mission(mission, vehicles))
        if refused:
            trajectories.update(trajectories_from(problem, problem.initial_guess(), vehicles))
            reason = (
                "not planned: no plan can pass the verification from these boundary states ("
                + "; ".join(refused)
                + ")"
            )
            groups.append(
                GroupPlan(
                    names,
                    False,
                    reason,
                    0,
                    [],
                    time.perf_counter() - t0,
                    problem=problem,
                    feasible_point=False,
                    planned=False,
                )
            )
            continue
        label = ",".join(names)
        # history costs in SI: T [s] for minimum time, mean |a| [m/s^2] for minimum energy
        scale = problem.T_ref if problem.layout.free_time else problem.As

        count = [0]  # iterations numbered across the dense-refinement rounds

        def report(rec: scvx.IterationRecord, _label=label, _scale=scale, _count=count) -> None:
            _count[0] += 1
            if on_iteration is not None:
                on_iteration(_label, dataclasses.replace(rec, iteration=_count[0]), rec.cost * _scale)

        z0 = initial_guess(problem, vehicles) if initial_guess is not None else None
        group_settings, guess_solver_time = settings, 0.0
        found = exact.rest_to_rest(problem) if z0 is None else None
        if found is not None:
            # a lone vehicle from rest to rest: its exact optimum, from one convex solve, which
            # meets every constraint, so SCvx judges its first step and confirms it in one
            z0, guess_solver_time = found.z, found.solver_time_s
            group_settings = dataclasses.replace(settings, initial_guess_feasible=True)
        # (the problem that comes back has the rods' mid-interval bands if the refinement
        # needed them: the same variables)
        result, history, iterates, flown, problem = solve_with_dense_refinement(
            problem, group_settings, vehicles, report, scale, z0
        )
        trajectories.update(flown if flown is not None else trajectories_from(problem, result.z, vehicles))
        groups.append(
            GroupPlan(
                names,
                result.converged,
                result.reason,
                len(history),
                history,
                time.perf_counter() - t0,
                iterates,
                problem,
                feasible_point=result.feasible,
                guess_solver_time_s=guess_solver_time,
            )
        )
    ordered = {v.name: trajectories[v.name] for v in mission.vehicles}
    verification = verify(mission, ordered)
    return Plan(
        mission.name,
        mission.planner.final_time is None,
        ordered,
        groups,
        verification,
        time.perf_counter() - start,
    )


__all__ = [
    "GroupPlan",
    "InitialGuess",
    "Plan",
    "build_problem",
    "coupled_groups",
    "history_units",
    "plan_mission",
    "trajectories_from",
    "vehicle_spec",
]
