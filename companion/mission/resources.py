"""The limits that combine several fields of a mission: what `plan` would allocate and how long
it would run, checked before the planner sees the mission (the numbers and the estimates are in
:mod:`companion.mission.limits`).

Single counts first (vehicles x nodes, separation pairs x nodes, the least flight time of each
vehicle, dense verification samples); the subproblem memory estimate, which combines them, only
when they pass (one clear reason per mission). The estimate is the one of the convex backend the
planner runs (limits.planner_backend: the direct Clarabel path unless COMPANION_SCVX_BACKEND
selects the cvxpy reference).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from companion.scvx.graph import connected_components

from .limits import (
    DENSE_RATE_HZ,
    MAX_DENSE_SAMPLES,
    MAX_FLIGHT_TIME_S,
    MAX_SEPARATION_PAIR_NODES,
    MAX_SUBPROBLEM_BYTES,
    MAX_VEHICLE_NODES,
    PLANNER_CACHED_SUBPROBLEMS,
    dense_samples,
    planner_backend,
    subproblem_estimate,
)
from .model import GRAVITY, Link, PlannerSettings, Vehicle
from .reader import INVALID, Reader, num, show, valid


def _double_integrator_time(dist: float, u0: float, uf: float, acc: float, dec: float, vmax: float) -> float:
    """A lower bound on the time to move ``dist`` > 0 along a line from speed ``u0`` to ``uf``
    with acceleration in [-dec, acc] and |speed| <= vmax: the accelerate-cruise-brake profile,
    which is the minimum time when it exists; else just dist / vmax."""
    u0, uf = min(max(u0, -vmax), vmax), min(max(uf, -vmax), vmax)
    best = dist / vmax
    # peak speed of accelerate-then-brake: dist = (vp^2 - u0^2)/(2 acc) + (vp^2 - uf^2)/(2 dec)
    vp2 = (2 * dist + u0 * u0 / acc + uf * uf / dec) / (1 / acc + 1 / dec)
    if vp2 < max(u0, uf, 0.0) ** 2:  # needs an overshoot: no simple profile, keep the bound
        return best
    vp = math.sqrt(vp2)
    if vp <= vmax:
        return max(best, (vp - u0) / acc + (vp - uf) / dec)
    cruise = dist - (vmax * vmax - u0 * u0) / (2 * acc) - (vmax * vmax - uf * uf) / (2 * dec)
    return max(best, (vmax - u0) / acc + (vmax - uf) / dec + max(cruise, 0.0) / vmax)


def least_flight_time(v: Vehicle) -> float:
    """A lower bound, in s, on ``v``'s flight from start to goal under its limits.

    Projections of the motion are relaxations: along the displacement u the kinematic
    acceleration u.(a + g) lies in [-(amax - u.g), amax + u.g] (|a| <= amax); horizontally it is
    at most amax sin(tilt) with a tilt bound; the velocity changes by at most (amax + g) per s.
    So this never exceeds the true minimum time, and refusing a mission on it is safe."""
    amax, vmax = v.limits.max_thrust_accel, v.limits.max_speed
    p0, pf = np.array(v.start.position), np.array(v.goal.position)
    v0, vf = np.array(v.start.velocity), np.array(v.goal.velocity)
    best = float(np.linalg.norm(vf - v0)) / (amax + GRAVITY)
    d = pf - p0
    dist = float(np.linalg.norm(d))
    if dist > 0:
        u = d / dist
        ug = float(u[2]) * GRAVITY  # gravity is +z (down) in NED
        best = max(
            best, _double_integrator_time(dist, float(u @ v0), float(u @ vf), amax + ug, amax - ug, vmax)
        )
    horizontal = float(np.hypot(d[0], d[1]))
    if horizontal > 0 and v.limits.max_tilt_deg is not None:
        h = np.array([d[0], d[1], 0.0]) / horizontal
        ah = amax * math.sin(math.radians(v.limits.max_tilt_deg))
        best = max(best, _double_integrator_time(horizontal, float(h @ v0), float(h @ vf), ah, ah, vmax))
    return best


def _coupled_groups(names: Sequence[str], links: Sequence[Link], separation: bool) -> list[list[str]]:
    """Vehicles sharing one SCvx problem, as plan/planner.py coupled_groups forms them (the same
    graph routine): joined by rods, and all of them together when a separation is set."""
    index = {n: k for k, n in enumerate(names)}
    edges = [(index[a], index[b]) for a, b in (link.between for link in links) if a in index and b in index]
    if separation:
        edges += [(i, j) for i in range(len(names)) for j in range(i + 1, len(names))]
    return [[names[k] for k in group] for group in connected_components(len(names), edges)]


def _names(names: Sequence[str], most: int = 4) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def check_resources(
    raw: dict[str, Any], vehicles: list[tuple[int, Vehicle]], links: list[tuple[int, Link]], rd: Reader
) -> None:
    """The limits that depend on several fields (constants in limits.py): what `plan` would
    allocate and how long it would run. Single counts first; the subproblem estimate, which
    combines them, only when they pass (one clear reason per mission)."""
    planner, entries = raw.get("planner", INVALID), raw.get("vehicles", INVALID)
    separation = raw.get("separation", None)
    raw_obstacles = raw.get("obstacles", ())
    if not all(valid(v) for v in (planner, entries, separation, raw_obstacles)):
        return  # reported already; the counts below would be guesses
    n, k = planner.nodes, len(entries)
    fits = _check_counts(k, n, links, separation is not None, rd)
    horizon, flights_fit = _horizon(planner, vehicles, rd)
    fits = fits and flights_fit
    groups = _coupled_groups(
        [v.name for _, v in vehicles], [link for _, link in links], separation is not None
    )
    samples = dense_samples(k, horizon, n, len(groups))
    if fits and samples > MAX_DENSE_SAMPLES:
        fits = False
        rd.report_at(
            "planner.final_time",
            f"{k} vehicles flying {num(horizon)} s need {num(samples)} samples to "
            f"verify the plan at {DENSE_RATE_HZ:g} Hz, more than the limit of "
            f"{MAX_DENSE_SAMPLES}: shorten the flight or use fewer vehicles",
        )
    if not fits:
        return
    by_name = {v.name: v for _, v in vehicles}
    _check_subproblems(groups, by_name, links, separation is not None, len(raw_obstacles), planner, rd)


def _check_counts(k: int, n: int, links: list[tuple[int, Link]], separated: bool, rd: Reader) -> bool:
    """Vehicles x nodes and separation pairs x nodes against their limits; True if both fit."""
    fits = True
    if k * n > MAX_VEHICLE_NODES:
        fits = False
        rd.report_at(
            "planner.nodes",
            f"{k} vehicles x {n} nodes = {k * n}, more than the limit of "
            f"{MAX_VEHICLE_NODES} (plan size and planning time): use fewer nodes",
        )
    linked = {frozenset(link.between) for _, link in links}
    pairs = k * (k - 1) // 2 - len(linked) if separated else 0
    if pairs * n > MAX_SEPARATION_PAIR_NODES:
        fits = False
        rd.report_at(
            "separation",
            f"separation constrains every pair of vehicles not joined by a rod at every "
            f"node: {pairs} pairs x {n} nodes = {pairs * n}, more than the limit of "
            f"{MAX_SEPARATION_PAIR_NODES}: use fewer vehicles or nodes, or split the fleet",
        )
    return fits


def _horizon(planner: PlannerSettings, vehicles: list[tuple[int, Vehicle]], rd: Reader) -> tuple[float, bool]:
    """(seconds the plans span, whether every flight fits MAX_FLIGHT_TIME_S): the fixed final
    time, or for a free one the least time any flight can take (reporting those too long)."""
    if planner.final_time is not None:
        return planner.final_time, True
    horizon, fits = planner.time_guess or 0.0, True
    for i, v in vehicles:
        least = least_flight_time(v)
        horizon = max(horizon, least)
        if least > MAX_FLIGHT_TIME_S:
            fits = False
            rd.report_at(
                f"vehicles[{i}].goal.position",
                f"the flight from start to goal takes at least {num(least)} s at max_speed = "
                f"{show(v.limits.max_speed)} m/s and max_thrust_accel = "
                f"{show(v.limits.max_thrust_accel)} m/s^2, more than the limit of "
                f"{MAX_FLIGHT_TIME_S:g} s on a flight",
            )
    return horizon, fits


def _shape(members: list[Vehicle], rods: list[Link]) -> tuple:
    """What decides a group's subproblem structure beyond the mission-wide counts: its vehicles'
    limits, legs and boundary velocities (the planner's time and length scales, and so which
    chord keep-out rows exist) and its rods by position in the group. Groups of one shape share
    one built subproblem; groups that differ here may not, so they are counted apart."""
    index = {v.name: k for k, v in enumerate(members)}
    legs = tuple(
        (
            v.limits,
            tuple(g - s for g, s in zip(v.goal.position, v.start.position)),
            v.start.velocity,
            v.goal.velocity,
        )
        for v in members
    )
    return legs, tuple(
        (index[a], index[b], r.max_slope_deg is not None) for r in rods for a, b in [r.between]
    )


def _check_subproblems(
    groups: list[list[str]],
    by_name: dict[str, Vehicle],
    links: list[tuple[int, Link]],
    separated: bool,
    obstacles: int,
    planner: PlannerSettings,
    rd: Reader,
) -> None:
    """The coupled groups' subproblems against MAX_SUBPROBLEM_BYTES: each group's on its own,
    then the groups' together (the planner keeps up to PLANNER_CACHED_SUBPROBLEMS built, one per
    shape). Reports the first group too big, else the groups too big together."""
    n, backend = planner.nodes, planner_backend()
    how = (
        "to build its convex subproblem through cvxpy (COMPANION_SCVX_BACKEND=cvxpy)"
        if backend == "cvxpy"
        else "to build and factorise its convex subproblem"
    )
    shapes: dict[tuple, tuple[float, str]] = {}
    for group in groups:
        members = set(group)
        rods = [link for _, link in links if link.between[0] in members and link.between[1] in members]
        group_pairs = len(group) * (len(group) - 1) // 2 - len(rods) if separated else 0
        counts = (
            f"{len(group)} coupled vehicle(s), {len(rods)} rod(s), {group_pairs} separation pair(s), "
            f"{obstacles} obstacle(s), {n} nodes"
        )
        size = subproblem_estimate(
            len(group), len(rods), group_pairs, obstacles, n, planner.final_time is None, backend
        )
        if size > MAX_SUBPROBLEM_BYTES:
            rd.report_at(
                "planner.nodes",
                f"planning {_names(group)} ({counts}) needs about {size / 2**20:.0f} MiB {how}, "
                f"more than the limit of {MAX_SUBPROBLEM_BYTES / 2**20:.0f} MiB: use fewer nodes, "
                f"obstacles or coupled vehicles",
            )
            return
        key = (len(group), group_pairs, _shape([by_name[name] for name in group], rods))
        shapes.setdefault(key, (size, f"{_names(group, 2)} ({counts}): ~{size / 2**20:.0f} MiB"))
    held = sorted(shapes.values(), key=lambda item: -item[0])[:PLANNER_CACHED_SUBPROBLEMS]
    total = sum(size for size, _ in held)
    if total > MAX_SUBPROBLEM_BYTES:
        shown = "; ".join(text for _, text in held[:3]) + (
            f"; and {len(held) - 3} more" if len(held) > 3 else ""
        )
        rd.report_at(
            "planner.nodes",
            f"the planner keeps the convex subproblems of up to {PLANNER_CACHED_SUBPROBLEMS} "
            f"coupled groups of different shapes built at once: these {len(held)} need about "
            f"{total / 2**20:.0f} MiB together, more than the limit of "
            f"{MAX_SUBPROBLEM_BYTES / 2**20:.0f} MiB ({shown}): use fewer nodes or obstacles, or "
            f"plan the groups as separate missions",
        )
