"""Mission -> SCvx problems -> verified plan.

Vehicles coupled by a rod or a separation constraint share one time grid (one final time,
minimised together); uncoupled vehicles are planned independently, each on its own grid.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.mission.limits import DENSE_RATE_HZ
from companion.mission.model import Mission, Vehicle
from companion.plan.trajectory import VehicleTrajectory
from companion.plan.verify import (
    REFINE_BELOW_M,
    Tolerances,
    Verification,
    check_times,
    continuous_minimum,
    obstacle_margin,
    rod_obstacle_margin,
    separation_margin,
    verify,
)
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
from companion.scvx.settings import ScvxSettings

ProgressCallback = Callable[[str, scvx.IterationRecord, float], None]  # group, record, cost in SI


@dataclass
class GroupPlan:
    vehicles: list[str]
    converged: bool
    reason: str
    iterations: int
    history: list[dict]
    plan_time_s: float
    # positions of every SCvx iterate (accepted or not), for the iteration plot
    iterate_positions: list[dict[str, np.ndarray]] = field(default_factory=list)
    #: the final SCvx point meets the non-linear constraints at the nodes (False: SCvx
    #: converged to an infeasible point, the seed's warning; the reason says so)
    feasible_point: bool = True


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
        return "infeasible" if self.converged else "not_converged"

    @property
    def reasons(self) -> list[str]:
        out = [
            f"{', '.join(g.vehicles)}: {g.reason}"
            for g in self.groups
            if not (g.converged and g.feasible_point)
        ]
        return out + self.verification.violations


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
    return all(
        np.allclose(v.start.position, v.goal.position, rtol=0.0, atol=1e-9)
        and not np.any(v.start.velocity)
        and not np.any(v.goal.velocity)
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
            None if link.max_slope_deg is None else link.length * math.sin(math.radians(link.max_slope_deg)),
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
        clearance_tolerance_m=tol.clearance_m,
    )
    return TrajectoryProblem(spec)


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
        pos, vel = np.empty_like(p), np.empty_like(v)
        pos[0], vel[0] = p[0], v[0]
        for i in range(1, n):
            pos[i] = pos[i - 1] + vel[i - 1] * dt + acc[i - 1] * dt * dt / 2
            vel[i] = vel[i - 1] + acc[i - 1] * dt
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
        label = ",".join(names)
        # history costs in SI: T [s] for minimum time, mean |a| [m/s^2] for minimum energy
        scale = problem.T_ref if problem.layout.free_time else problem.As

        count = [0]  # iterations numbered across the dense-refinement rounds

        def report(rec: scvx.IterationRecord, _label=label, _scale=scale, _count=count) -> None:
            _count[0] += 1
            if on_iteration is not None:
                on_iteration(_label, dataclasses.replace(rec, iteration=_count[0]), rec.cost * _scale)

        z0 = initial_guess(problem, vehicles) if initial_guess is not None else None
        result, history, iterates = _solve_with_dense_refinement(
            problem, settings, vehicles, report, scale, z0
        )
        trajectories.update(trajectories_from(problem, result.z, vehicles))
        positions = [{v.name: p for v, p in zip(vehicles, problem.unpack(z)["p"])} for z in iterates]
        groups.append(
            GroupPlan(
                names,
                result.converged,
                result.reason,
                len(history),
                history,
                time.perf_counter() - t0,
                positions,
                feasible_point=result.feasible,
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


#: Rounds of "inflate the node constraints by what the dense check found, re-solve".
DENSE_REFINEMENT_ROUNDS = 8
#: Largest inflation of a node-level bound, relative to the keep-out radius or separation.
MAX_INFLATION = 0.5
#: Times lambda is raised when SCvx converged to a point that misses the non-linear
#: constraints (beyond the problem's feasibility tolerances) with virtual control left.
LAMBDA_ESCALATIONS = 2
#: ... and by how much each time: an order of magnitude, so that two escalations take the
#: default lambda (10) to 1000, short of the 1e4 at which every step's linearisation error
#: weighs so much that the trust region collapses (README, SCvx settings).
LAMBDA_ESCALATION_FACTOR = 10.0
#: A bound the dense check found cut is inflated by this many times the deficit, on top of its
#: inflation so far: 50 % over what the last plan missed, because the re-plan moves its nodes
#: (and the chord's dip with them); inflating by the deficit alone closes in from below.
DEFICIT_MARGIN = 1.5
#: ... and to no less than this many times the dip between the two nodes around the worst
#: point (25 % over it): a node-level bound inflated by less leaves the worst point of the
#: chord inside, and a fast crossing between two slack nodes would close by 1.5^-rounds only.
DIP_MARGIN = 1.25
#: Added to every inflation, in metres: every round moves every bound it inflates by at least a
#: tenth of a millimetre (small beside any keep-out), a hundred times the verifier's clearance
#: tolerance (Tolerances.clearance_m), so that a bound met only to SCvx's tolerances still clears.
INFLATION_FLOOR_M = 1e-4
#: A resumed solve starts with this fraction of the settings' initial radius (scaled units): it
#: starts from a converged point of a problem changed only a little (bounds by millimetres, or
#: lambda), so its steps are short, and a full radius would first be cut back by rejections.
RESUME_TRUST_REGION_FRACTION = 0.25


@dataclass
class _Candidate:
    """A converged SCvx result of one round of _solve_with_dense_refinement."""

    result: scvx.ScvxResult
    #: meets the non-linear constraints at the nodes (result.feasible) and the dense check
    #: between them: what the final verification will find
    feasible: bool
    stage: str  # which solve: "the first solve", "lambda escalation 1", ...


def _solve_with_dense_refinement(
    problem: TrajectoryProblem,
    settings: ScvxSettings,
    vehicles: Sequence[Vehicle],
    report: scvx.IterationCallback,
    scale: float,
    z0: np.ndarray | None = None,
) -> tuple[scvx.ScvxResult, list[dict], list[np.ndarray]]:
    """SCvx, then two repairs of a converged point, each resuming SCvx from it on the same,
    already-canonicalised subproblem:

    * virtual control left at convergence (a non-linear constraint still violated: lambda was
      not an exact penalty here, e.g. a vehicle "jumping" into a cage) -> lambda x
      LAMBDA_ESCALATION_FACTOR, at most LAMBDA_ESCALATIONS times;
    * keep-out and separation are imposed at the nodes; between two nodes a vehicle flies a
      chord that can cut a few millimetres into a keep-out. The plan is checked continuously
      in time, as verify() checks it, and every constraint whose margin goes negative gets its
      node-level bound inflated by the deficit (with 50 % extra), or by the dip between the
      two nodes around the worst point if that is more, at most DENSE_REFINEMENT_ROUNDS times.

    Every converged result is a candidate, and the one returned is the best (_kept): a repair
    round that does not converge does not lose the converged point it started from. History
    and iterates hold every round's rows. The final verification is the judge; this only
    makes it pass where it can. Returns (result, history rows, iterates).
    """
    sub = scvx.subproblem_for(problem, norm=settings.trust_region_norm)
    result = scvx.solve(problem, settings, z0=z0, subproblem=sub, on_iteration=report)
    history = [_history_entry(rec, scale) for rec in result.history]
    iterates = list(result.iterates)
    weight = settings.virtual_control_weight or problem.default_virtual_control_weight()
    escalations = rounds = 0
    candidates: list[_Candidate] = []
    stage = "the first solve"
    while result.converged:
        if not result.feasible and escalations < LAMBDA_ESCALATIONS:
            candidates.append(_Candidate(result, False, stage))
            escalations += 1
            weight *= LAMBDA_ESCALATION_FACTOR
            stage = f"lambda escalation {escalations}"
        else:
            deficits = _dense_deficits(problem, trajectories_from(problem, result.z, vehicles))
            short = any(deficit > 0 for _, deficit, _ in deficits)
            candidates.append(_Candidate(result, result.feasible and not short, stage))
            if not short or rounds >= DENSE_REFINEMENT_ROUNDS:
                break
            if not _inflate(deficits):
                break
            rounds += 1
            stage = f"dense refinement round {rounds}"
        # the converged point satisfies every convex constraint: judge its first step normally
        resumed = dataclasses.replace(
            settings,
            trust_region=settings.trust_region * RESUME_TRUST_REGION_FRACTION,
            initial_guess_feasible=True,
            virtual_control_weight=weight,
        )
        result = scvx.solve(problem, resumed, z0=result.z, subproblem=sub, on_iteration=report)
        history += [
            dict(_history_entry(rec, scale), iteration=len(history) + n + 1)
            for n, rec in enumerate(result.history)
        ]
        iterates += result.iterates
    return _kept(problem, candidates, result, stage), history, iterates


def _inflate(deficits: list) -> bool:
    """Inflate the node-level bound of every term in ``deficits`` (_dense_deficits) for the
    next round; False (nothing inflated) when a bound would grow past MAX_INFLATION x its own
    size: that is no longer a repair of a chord (nodes too coarse for this flight, e.g. a chord
    spanning a pillar), and the verification reports it."""
    inflations = [
        max(term.inflation + DEFICIT_MARGIN * deficit, DIP_MARGIN * dip) + INFLATION_FLOOR_M
        for term, deficit, dip in deficits
    ]
    if any(inflation > MAX_INFLATION * _size(term) for (term, _, _), inflation in zip(deficits, inflations)):
        return False
    for (term, _, _), inflation in zip(deficits, inflations):
        term.inflation = inflation
    return True


def _kept(
    problem: TrajectoryProblem, candidates: list[_Candidate], last: scvx.ScvxResult, last_stage: str
) -> scvx.ScvxResult:
    """The best candidate: the feasible one of least cost; if none is feasible, the latest
    (the one the most repairs went into; the verification says what it still misses); if none
    converged, ``last``, the first solve's result. A kept result that is not the last solve's
    says so in its reason."""
    if not candidates:
        return last
    feasible = [c for c in candidates if c.feasible]
    best = min(feasible, key=lambda c: problem.cost(c.result.z)) if feasible else candidates[-1]
    if best.result is last:
        return last
    later = (
        f"the resumed solve of {last_stage} did not converge ({last.reason})"
        if not last.converged
        else "a later round converged to a worse point"
    )
    return dataclasses.replace(
        best.result, reason=f"{best.result.reason}; {later}: the converged point of {best.stage} is kept"
    )


def _size(term) -> float:
    """The metres a term keeps: its keep-out radius or its separation distance."""
    return term.sep.distance if hasattr(term, "sep") else term.cyl.keep_out


def _dense_deficits(problem: TrajectoryProblem, trajectories: dict[str, VehicleTrajectory]) -> list:
    """(term, metres short, dip) for each inequality term violated between the nodes, measured
    exactly as verify() measures it (continuous in time), and (term, 0, dip) for each term clear
    by less than its dip (the re-plan that repairs the others may well cut it: it is inflated
    with them, which saves a round). ``dip`` is how far the margin falls between the two nodes
    around the worst point below the smaller of their margins: a node-level bound must be
    inflated by at least that much to lift the worst point clear."""
    tracks = list(trajectories.values())
    t = check_times(tracks, DENSE_RATE_HZ)
    out = []

    def judge(term, margin, nodes):
        gap, at = continuous_minimum(margin, t, REFINE_BELOW_M)
        if not np.isfinite(gap):
            return None
        i = int(np.clip(np.searchsorted(nodes, at), 1, nodes.size - 1))
        ends = margin(nodes[i - 1 : i + 1])
        dip = max(float(ends.min()) - gap if np.isfinite(ends).all() else 0.0, 0.0)
        if gap < 0:
            out.append((term, -gap, dip))
            return -gap
        if gap < dip:  # clear, but by less than the chord dips: the next plan may cut it
            out.append((term, 0.0, dip))
        return None

    for term in problem.keep_out_terms:
        tr = tracks[term.k]
        short = judge(term, obstacle_margin(tr, term.cyl.center, term.cyl.keep_out, term.cyl.z_range), tr.t)
        if short is not None:  # the chords' own rows need only the deficit
            out += [
                (path, short, 0.0)
                for path in problem.path_keep_out_terms
                if path.k == term.k and path.cyl is term.cyl
            ]
    for rod_term in problem.rod_keep_out_terms:
        a, b = tracks[rod_term.rod.i], tracks[rod_term.rod.j]
        cyl = rod_term.cyl
        judge(rod_term, rod_obstacle_margin(a, b, cyl.center, cyl.keep_out, cyl.z_range), a.t)
    for sep_term in problem.separation_terms:
        a, b = tracks[sep_term.sep.i], tracks[sep_term.sep.j]
        judge(sep_term, separation_margin(a, b, sep_term.sep.distance), a.t)
    return out


#: History keys in the solver's scaled units (dimensionless, not SI): the trust-region radius
#: bounds blocks of z that are each scaled by their own reference (positions by L, thrusts by
#: As, the time step by tau: companion.scvx.problems.trajectory), times the group's factor; the
#: virtual control, the defect (the worst row's violation) and the predicted decrease of the
#: merit sum or compare rows of different physical units (position and velocity defects, rod
#: lengths, clearances), each scaled to order one. No one SI conversion fits them: they are
#: written as SCvx saw them.
SCALED_HISTORY_KEYS = ("virtual_control", "trust_region", "predicted_decrease", "defect")


def history_units(free_time: bool) -> dict[str, str]:
    """The units of the plan JSON's history rows (the plan JSON's ``scvx.history_units``):
    cost in SI (minimum time: the flight time, s; minimum energy: the vehicles' mean |a| summed,
    m/s^2), rho a ratio, times in s, and SCALED_HISTORY_KEYS "scaled"."""
    units = {
        "cost": "s" if free_time else "m/s^2",
        "rho": "1",
        "solver_time_s": "s",
        "wall_time_s": "s",
    }
    return units | {key: "scaled" for key in SCALED_HISTORY_KEYS}


def _history_entry(rec: scvx.IterationRecord, cost_scale: float) -> dict:
    """One row of the plan JSON's history; units as history_units says (cost in SI, seconds
    for minimum time; SCALED_HISTORY_KEYS in the solver's scaled units)."""

    def num(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    return {
        "iteration": rec.iteration,
        "cost": num(rec.cost * cost_scale),
        "virtual_control": num(rec.virtual_control),
        "trust_region": num(rec.trust_region),
        "accepted": rec.accepted,
        "rho": num(rec.rho),
        "predicted_decrease": num(rec.predicted_decrease),
        "defect": num(rec.defect),
        "solver_time_s": num(rec.solver_time_s),
        "wall_time_s": num(rec.wall_time_s),
        "status": rec.status,
    }
