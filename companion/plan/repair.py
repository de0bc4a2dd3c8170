"""SCvx for one coupled group, with the repairs of a converged point: lambda escalation when
virtual control is left, and dense refinement when the continuous check finds a chord cutting
a keep-out or a separation between nodes. The best converged candidate is kept."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.mission.limits import DENSE_RATE_HZ
from companion.mission.model import Vehicle
from companion.plan.flown import trajectories_from
from companion.plan.history import history_entry
from companion.plan.trajectory import VehicleTrajectory
from companion.plan.verify import (
    REFINE_BELOW_M,
    Tolerances,
    check_times,
    continuous_minimum,
    obstacle_margin,
    rod_length_margin,
    rod_obstacle_margin,
    separation_margin,
)
from companion.scvx import solver as scvx
from companion.scvx.merit import violation_ratio
from companion.scvx.problems.trajectory import TrajectoryProblem
from companion.scvx.settings import ScvxSettings
from companion.scvx.subproblem import ConvexBackend, discard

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
#: A dense-refinement round of a flight from rest to rest first tries one solve at a fixed time
#: step, for each of these stretches in turn: the converged point flown that much slower
#: (TrajectoryProblem.time_stretched: the same path, every convex constraint and the dynamics
#: still met), restored with its time step held (ScvxSettings.restore_first). With dt fixed the
#: dynamics are linear, so the step meets them exactly, and the separation and keep-out rows
#: are inner approximations: a step that needs no virtual control is feasible, and the round
#: has converged in one solve. Its flight is (1 + stretch) x the converged one, and the inflated
#: problem's optimum is no shorter than that (the inflation only takes away; to SCvx's
#: tolerances). With dt free a round took two solves or more: its first step moves dt, and the
#: dt x thrust linearisation leaves dynamics defects of 100-300 x their tolerance for a second
#: to remove. Why a stretch at all: a minimum-time point has no thrust to spare, and slower it
#: has (the new thrust is a convex combination of the old and hover's). Measured on the bench
#: sweep's 50 swaps: 0.1 % is enough for 32 of 56 rounds, 0.4 % for most of the rest; a round
#: that fails both goes on with dt free, as before. Iterations median / p90 / max 9.5 / 14 / 24
#: -> 8 / 10 / 17 (with the deferred finishing restoration below), flight times +0.14 %
#: median, +0.7 % at most (seed 1's swaps: +0.10 %, +1.4 %, where the old rounds' free solves
#: went on optimising past the first solve's relative stop); the rod pairs' up to +0.1-0.4 %.
ROUND_TIME_STRETCHES = (1e-3, 4e-3)
#: The deferred finishing restoration (nothing to repair between the nodes) of a flight from
#: rest to rest tries the same time step first (no flight time lost), then the round's
#: stretches (ROUND_TIME_STRETCHES), for the same reason as a round: a minimum-time point
#: may have no thrust to spare at its own time step, and a restoration that cannot move the
#: nodes cannot meet what the linearisation left. Found on a rod pair (bench sweep, seed 1,
#: rod_036): its same-dt restoration made the rod-clearance residue worse (126 -> 209 x its
#: tolerance), and the fallback's resumed solve took 14 more iterations (37 in all); at 0.1 %
#: longer it is restored in one solve (24 in all, T + 0.1 %).
DEFERRED_RESTORATION_STRETCHES = (0.0,) + ROUND_TIME_STRETCHES
#: (gain, near): a round's fixed-time restoration that left at most ``gain`` x the violation it
#: started from, and at most ``near`` x the tolerance, is followed by a second one from its
#: point: what is left is the linearisation's second-order residue, which the next one squares.
SECOND_RESTORATION = (1e-2, 100.0)


@dataclass
class _Candidate:
    """A converged SCvx result of one round of solve_with_dense_refinement."""

    result: scvx.ScvxResult
    #: meets the non-linear constraints at the nodes (result.feasible) and the dense check
    #: between them: what the final verification will find
    feasible: bool
    stage: str  # which solve: "the first solve", "lambda escalation 1", ...
    #: the trajectories of result.z if the dense check computed them (the planner's too)
    trajectories: dict[str, VehicleTrajectory] | None = None


def solve_with_dense_refinement(
    problem: TrajectoryProblem,
    settings: ScvxSettings,
    vehicles: Sequence[Vehicle],
    report: scvx.IterationCallback,
    scale: float,
    z0: np.ndarray | None = None,
) -> tuple[
    scvx.ScvxResult, list[dict], list[np.ndarray], dict[str, VehicleTrajectory] | None, TrajectoryProblem
]:
    """SCvx, then two repairs of a converged point, each resuming SCvx from it on the same,
    already-canonicalised subproblem:

    * virtual control left at convergence (a non-linear constraint still violated: lambda was
      not an exact penalty here, e.g. a vehicle "jumping" into a cage) -> lambda x
      LAMBDA_ESCALATION_FACTOR, at most LAMBDA_ESCALATIONS times;
    * keep-out and separation are imposed at the nodes; between two nodes a vehicle flies a
      chord that can cut a few millimetres into a keep-out. The plan is checked continuously
      in time, as verify() checks it, and every constraint whose margin goes negative gets its
      node-level bound inflated by the deficit (with 50 % extra), or by the dip between the
      two nodes around the worst point if that is more, at most DENSE_REFINEMENT_ROUNDS times;
    * a rod is imposed its length at the nodes; between them its ends fly parabolas, which a
      relative thrust well beyond what the rod's turn needs bends in or out. A rod found off its
      length between the nodes by more than its band (TrajectorySpec.rod_mid_band_rel) gets the
      band at every interval's midpoint (RodMidLength): the problem and its subproblem are
      rebuilt with it, in place of the first (the same variables), and the round goes on there.

    A round of a flight from rest to rest first tries one solve at a fixed, slightly longer time
    step (ROUND_TIME_STRETCHES). With terms to check between the nodes the first solve leaves
    its finishing restoration (ScvxSettings.finish_restoration) to what follows the dense
    check: the round's solve restores the point as it repairs it, or, with nothing to repair,
    one solve at the same time step restores it.

    Every converged result is a candidate, and the one returned is the best (_kept): a repair
    round that does not converge does not lose the converged point it started from. History
    and iterates hold every round's rows. The final verification is the judge; this only
    makes it pass where it can. Returns (result, history rows, iterates, the result's
    trajectories if the dense check made them, else None, the problem: ``problem`` or, if a rod
    was found off its length between the nodes by more than its band, the same problem with
    the rods' mid-interval bands, TrajectoryProblem.with_rod_bands).
    """
    sub = scvx.subproblem_for(problem, norm=settings.trust_region_norm)
    dense = _has_dense_terms(problem)
    # With terms to check between the nodes, a converged cost's finishing restoration waits
    # for the dense check: a refinement round restores the point in the solve that repairs it.
    deferring = dataclasses.replace(settings, finish_restoration=not dense)
    result = scvx.solve(problem, deferring, z0=z0, subproblem=sub, on_iteration=report)
    history = [history_entry(rec, scale) for rec in result.history]
    iterates = list(result.iterates)
    weight = settings.virtual_control_weight or problem.default_virtual_control_weight()
    escalations = rounds = 0
    candidates: list[_Candidate] = []
    stage = "the first solve"

    def record(part: scvx.ScvxResult) -> None:
        done = len(history)
        history.extend(
            dict(history_entry(rec, scale), iteration=done + n + 1) for n, rec in enumerate(part.history)
        )
        iterates.extend(part.iterates)

    while result.converged:
        stretches: tuple[float, ...] = ()
        if not result.feasible and not result.restoration_due and escalations < LAMBDA_ESCALATIONS:
            candidates.append(_Candidate(result, False, stage))
            escalations += 1
            weight *= LAMBDA_ESCALATION_FACTOR
            stage = f"lambda escalation {escalations}"
        else:
            # (nothing to check between the nodes: no keep-out, rod or separation terms)
            flown = trajectories_from(problem, result.z, vehicles) if dense else None
            # (one grid of the dense check's times for both checks)
            times = check_times(flown.values(), DENSE_RATE_HZ) if flown is not None else np.zeros(0)
            deficits = _dense_deficits(problem, flown, times) if flown is not None else []
            off_band, rod_short = (
                _rods_off_band(problem, flown, times) if flown is not None else (False, False)
            )
            band = off_band and not problem.spec.rod_mid_bands  # (see RodMidLength)
            short = any(deficit > 0 for _, deficit, _ in deficits)
            candidates.append(
                _Candidate(result, result.feasible and not short and not rod_short, stage, flown)
            )
            if not (short or band) or rounds >= DENSE_REFINEMENT_ROUNDS or not _inflate(deficits):
                if not result.restoration_due:
                    break
                # the deferred finishing restoration: one solve at the same time step (and for
                # a flight from rest to rest, if that cannot, slightly slower)
                stretches = DEFERRED_RESTORATION_STRETCHES if problem.rests_at_both_ends() else (0.0,)
                stage += ", restored"
            else:
                if band:
                    # the rods' mid-interval length bands: the same variables, more rows, so
                    # another subproblem, built in place of this one (one per group is kept)
                    discard(problem, norm=settings.trust_region_norm)
                    problem = problem.with_rod_bands()
                    sub = scvx.subproblem_for(problem, norm=settings.trust_region_norm)
                rounds += 1
                stage = f"dense refinement round {rounds}"
                if problem.rests_at_both_ends():
                    stretches = ROUND_TIME_STRETCHES
                elif result.restoration_due:
                    stretches = (0.0,)
        # the converged point satisfies every convex constraint: judge its first step normally
        resumed = dataclasses.replace(
            settings,
            trust_region=settings.trust_region * RESUME_TRUST_REGION_FRACTION,
            initial_guess_feasible=True,
            virtual_control_weight=weight,
        )
        for stretch in stretches:
            # one solve at a fixed, slightly longer time step (see ROUND_TIME_STRETCHES)
            attempt = _restored(
                problem, resumed, problem.time_stretched(result.z, 1.0 + stretch), sub, report
            )
            record(attempt)
            if attempt.converged:
                result = attempt
                break
        else:
            # (with the engine's own finishing restoration: this solve ends restored or not)
            result = scvx.solve(problem, resumed, z0=result.z, subproblem=sub, on_iteration=report)
            record(result)
    kept = _kept(problem, candidates, result, stage)
    flown = next((c.trajectories for c in candidates if c.result.z is kept.z), None)
    return kept, history, iterates, flown, problem


def _restored(
    problem: TrajectoryProblem,
    settings: ScvxSettings,
    start: np.ndarray,
    sub: ConvexBackend,
    report: scvx.IterationCallback,
) -> scvx.ScvxResult:
    """A round's attempt at a fixed time step: the finishing restoration of ``start``, and, when
    it took the violation most of the way (SECOND_RESTORATION), a second one from its point.
    The result holds both solves' records."""
    once = dataclasses.replace(settings, restore_first=True, max_iterations=1)
    attempt = scvx.solve(problem, once, z0=start, subproblem=sub, on_iteration=report)
    if attempt.converged or not attempt.iterates or not np.all(np.isfinite(attempt.iterates[-1])):
        return attempt
    point = attempt.iterates[-1]
    before, after = _violation(problem, start, settings), _violation(problem, point, settings)
    gain, near = SECOND_RESTORATION
    if not (after <= gain * before and after <= near):
        return attempt
    again = scvx.solve(problem, once, z0=point, subproblem=sub, on_iteration=report)
    return dataclasses.replace(
        again,
        history=attempt.history + again.history,
        iterates=attempt.iterates + again.iterates,
        iterations=attempt.iterations + again.iterations,
    )


def _violation(problem: TrajectoryProblem, z: np.ndarray, settings: ScvxSettings) -> float:
    """The worst non-linear violation at z over its tolerance (<= 1: feasible)."""
    return violation_ratio(
        problem.equalities(z).values,
        problem.inequalities(z).values,
        problem.feasibility_tolerances(),
        settings.feasibility_tolerance,
    )


def _has_dense_terms(problem: TrajectoryProblem) -> bool:
    return bool(problem.keep_out_terms or problem.rod_terms or problem.separation_terms)


def _rods_off_band(
    problem: TrajectoryProblem, trajectories: dict[str, VehicleTrajectory], t: np.ndarray
) -> tuple[bool, bool]:
    """(a rod is off its length between the nodes by more than its mid-interval band,
    TrajectorySpec.rod_mid_band_rel; one is off by more than the verifier allows,
    Tolerances.rod_dense_rel), at the dense check's times ``t``, as verify() samples it (a
    rod's length between two samples a millisecond apart moves by micrometres: no zoom)."""
    if not problem.rod_terms:
        return False, False
    tracks = list(trajectories.values())
    band, allowed = problem.spec.rod_mid_band_rel, Tolerances().rod_dense_rel
    off = short = False
    for term in problem.rod_terms:
        a, b, length = tracks[term.rod.i], tracks[term.rod.j], term.rod.length
        gap = float(rod_length_margin(a, b, length, band * length)(t).min())
        off |= gap < 0
        short |= gap < (band - allowed) * length  # off by more than allowed x length
    return off, short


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


def _dense_deficits(
    problem: TrajectoryProblem, trajectories: dict[str, VehicleTrajectory], t: np.ndarray
) -> list:
    """(term, metres short, dip) for each inequality term violated between the nodes, measured
    exactly as verify() measures it (continuous in time), and (term, 0, dip) for each term clear
    by less than its dip (the re-plan that repairs the others may well cut it: it is inflated
    with them, which saves a round). ``dip`` is how far the margin falls between the two nodes
    around the worst point below the smaller of their margins: a node-level bound must be
    inflated by at least that much to lift the worst point clear. ``t``: the dense check's
    times (verify.check_times of the trajectories at DENSE_RATE_HZ)."""
    tracks = list(trajectories.values())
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
