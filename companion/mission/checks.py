"""Pass 2 of reading a mission: the checks across fields that need the whole mission.

Limits inherited from ``defaults``, speeds against limits, rods against vehicle positions,
obstacles, separation, and the resource limits that combine several fields
(:mod:`companion.mission.resources`). They run on the values ``SCHEMA`` read
(:mod:`companion.mission.schema`): a value that failed to read is ``INVALID``, and the checks
that need it are skipped, so one mistake is reported once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from companion.scvx.geometry import band_segment_distance, in_height_band

from .limits import ROD_LENGTH_TOLERANCE_ABS, ROD_LENGTH_TOLERANCE_REL
from .model import Cylinder, Limits, Link, Mission, Vehicle
from .reader import ABSENT, INVALID, Reader, num, show, valid, vec
from .resources import check_resources
from .schema import LIMITS, OPTIONAL_LIMITS
from .yaml12 import clip, quote


def _build_vehicles(raw: dict[str, Any], rd: Reader) -> list[tuple[int, Vehicle]]:
    """Vehicles with their limits resolved; reports unset limits and too-fast boundary states."""
    defaults = raw.get("defaults", {})
    shared = defaults.get("limits", {}) if valid(defaults) else INVALID
    built: list[tuple[int, Vehicle]] = []
    for i, entry in enumerate(raw["vehicles"] if valid(raw.get("vehicles", INVALID)) else []):
        if not valid(entry):
            continue
        path = f"vehicles[{i}]"
        limits = _resolve_limits(entry.get("limits", {}), shared, rd, path)
        parts = (entry["name"], entry["start"], entry["goal"], limits)
        if not all(valid(p) for p in parts):
            continue
        vehicle = Vehicle(*parts)
        for end in ("start", "goal"):
            speed = float(np.linalg.norm(getattr(vehicle, end).velocity))
            if speed > limits.max_speed:
                rd.report_at(
                    f"{path}.{end}.velocity",
                    f"speed {num(speed)} m/s exceeds max_speed = {show(limits.max_speed)} m/s",
                )
        built.append((i, vehicle))
    return built


def _resolve_limits(own: Any, shared: Any, rd: Reader, path: str) -> Any:
    """A vehicle's Limits: its own keys, else defaults.limits; INVALID if any is unavailable."""
    values: dict[str, Any] = {}
    for name in LIMITS.names():
        value = own.get(name, ABSENT) if valid(own) else INVALID
        if value is ABSENT:
            value = shared.get(name, ABSENT) if valid(shared) else INVALID
        if value is ABSENT and name in OPTIONAL_LIMITS:
            value = None
        if value is ABSENT:
            rd.report(
                rd.line_of(f"{path}.limits"),
                f"{path}.limits.{name}",
                "not set: give it in this vehicle's limits or in defaults.limits",
            )
            value = INVALID
        values[name] = value
    if not all(v is None or valid(v) for v in values.values()):
        return INVALID
    return Limits(**values)


def _check_names(raw: dict[str, Any], rd: Reader) -> dict[str, int]:
    """First index of every vehicle name given; reports duplicates."""
    first: dict[str, int] = {}
    for i, entry in enumerate(raw["vehicles"] if valid(raw.get("vehicles", INVALID)) else []):
        if not valid(entry) or not valid(entry.get("name", INVALID)):
            continue
        name = entry["name"]
        if name in first:
            rd.report_at(
                f"vehicles[{i}].name",
                f"duplicate vehicle name {name!r} (also vehicles[{first[name]}], "
                f"line {rd.line_of(f'vehicles[{first[name]}].name')})",
            )
        else:
            first[name] = i
    return first


def _check_links(
    links: Sequence[Any], declared: dict[str, int], vehicles: dict[str, Vehicle], rd: Reader
) -> list[tuple[int, Link]]:
    """Links naming known, distinct vehicles, once each; checks them against start and goal."""
    good: list[tuple[int, Link]] = []
    seen: dict[frozenset, int] = {}
    for k, link in enumerate(links):
        if not valid(link):
            continue
        path = f"links[{k}]"
        unknown = [j for j, name in enumerate(link.between) if name not in declared]
        for j in unknown:
            rd.report_at(
                f"{path}.between[{j}]",
                f"unknown vehicle {quote(link.between[j])}; vehicles: "
                f"{clip(', '.join(declared), 200) or 'none'}",
            )
        if unknown:
            continue
        pair = frozenset(link.between)
        if pair in seen:
            rd.report_at(
                f"{path}.between",
                f"duplicate link between {link.between[0]!r} and {link.between[1]!r} "
                f"(also links[{seen[pair]}])",
            )
            continue
        seen[pair] = k
        good.append((k, link))
        if all(name in vehicles for name in link.between):
            _check_rod_geometry(link, path, vehicles, rd)
    return good


def _check_rod_geometry(link: Link, path: str, vehicles: dict[str, Vehicle], rd: Reader) -> None:
    """At start and goal the endpoints must be a rod length apart and within the slope bound."""
    a, b = (vehicles[n] for n in link.between)
    tolerance = ROD_LENGTH_TOLERANCE_REL * link.length + ROD_LENGTH_TOLERANCE_ABS
    for end in ("start", "goal"):
        pa = np.array(getattr(a, end).position)
        pb = np.array(getattr(b, end).position)
        distance = float(np.linalg.norm(pa - pb))
        if abs(distance - link.length) > tolerance:
            rd.report_at(
                f"{path}.length",
                f"at {end}, {a.name!r} and {b.name!r} are {num(distance)} m apart, not the rod "
                f"length {show(link.length)} m (tolerance {num(tolerance)} m)",
            )
        allowed = link.max_height_difference
        if allowed is not None:
            rise = abs(float(pa[2] - pb[2]))
            if rise > allowed + tolerance:
                slope = math.degrees(math.asin(min(1.0, rise / link.length)))
                rd.report_at(
                    f"{path}.max_slope_deg",
                    f"at {end}, the rod slopes {num(slope)} deg (|dz| = {num(rise)} m), more "
                    f"than max_slope_deg = {show(link.max_slope_deg)}",
                )


def _horizontal_distance_inside(p: np.ndarray, cylinder: Cylinder) -> float | None:
    """Horizontal distance from ``p`` to the axis if ``p`` is in the keep-out, else None."""
    if not in_height_band(p[2], cylinder.z_range):
        return None
    distance = float(np.hypot(p[0] - cylinder.center[0], p[1] - cylinder.center[1]))
    return distance if distance < cylinder.keep_out else None


def _segment_clearance(pa: np.ndarray, pb: np.ndarray, cylinder: Cylinder) -> float:
    """Least horizontal distance from the axis to the part of segment pa-pb within the
    cylinder's vertical extent; +inf if no part of the segment is within it. Exact."""
    distance = band_segment_distance(pa[None, :], pb[None, :], np.array(cylinder.center), cylinder.z_range)
    return float(distance[0])


def _check_obstacles(
    vehicles: list[tuple[int, Vehicle]],
    by_name: dict[str, Vehicle],
    links: list[tuple[int, Link]],
    obstacles: list[tuple[int, Cylinder]],
    rd: Reader,
) -> None:
    """Start positions, and the rods between them, must be outside every keep-out.

    A start inside an obstacle is bad input (the vehicle cannot be there). A goal inside one is
    a well-formed but impossible mission: the planner reports it as infeasible, naming the
    violated constraint (exit 1), so it is not rejected here.
    """
    inside: set = set()  # (vehicle name, end) already reported, so its rods are not reported too
    for i, vehicle in vehicles:
        for end in ("start",):
            p = np.array(getattr(vehicle, end).position)
            for k, cyl in obstacles:
                d = _horizontal_distance_inside(p, cyl)
                if d is not None:
                    inside.add((vehicle.name, end))
                    rd.report_at(
                        f"vehicles[{i}].{end}.position",
                        f"{end} position {vec(p)} is inside the keep-out of obstacles[{k}]: "
                        f"{num(d)} m from its axis, less than radius + margin = "
                        f"{num(cyl.keep_out)} m",
                    )
    for k, link in links:
        if not all(n in by_name for n in link.between):
            continue
        a, b = (by_name[n] for n in link.between)
        for end in ("start",):
            if (a.name, end) in inside or (b.name, end) in inside:
                continue
            pa, pb = np.array(getattr(a, end).position), np.array(getattr(b, end).position)
            for j, cyl in obstacles:
                d = _segment_clearance(pa, pb, cyl)
                if d < cyl.keep_out:
                    rd.report_at(
                        f"links[{k}]",
                        f"at {end}, the rod between {a.name!r} and {b.name!r} passes "
                        f"{num(d)} m from the axis of obstacles[{j}], inside its keep-out "
                        f"radius + margin = {num(cyl.keep_out)} m",
                    )


def _check_separation(
    vehicles: list[tuple[int, Vehicle]],
    links: list[tuple[int, Link]],
    separation: float,
    rd: Reader,
) -> None:
    """Vehicles not joined by a rod must be ``separation`` apart at start and at goal."""
    linked = {frozenset(link.between) for _, link in links}
    for m, (i, a) in enumerate(vehicles):
        for j, b in vehicles[m + 1 :]:
            if frozenset((a.name, b.name)) in linked:
                continue
            for end in ("start", "goal"):
                d = float(np.linalg.norm(np.subtract(getattr(a, end).position, getattr(b, end).position)))
                if d < separation:
                    rd.report_at(
                        f"vehicles[{j}].{end}.position",
                        f"{end} position is {num(d)} m from {a.name!r} (vehicles[{i}]), less "
                        f"than separation = {show(separation)} m",
                    )


def check_mission(raw: dict[str, Any], rd: Reader) -> Mission | None:
    """Pass 2 over the values read by SCHEMA; the Mission if nothing at all was wrong."""
    declared = _check_names(raw, rd)
    vehicles = _build_vehicles(raw, rd)
    # Only the first vehicle of a duplicated name takes part in the geometric checks.
    by_name: dict[str, Vehicle] = {}
    for i, v in vehicles:
        if declared.get(v.name) == i:
            by_name[v.name] = v
    raw_links = raw["links"] if valid(raw.get("links", INVALID)) else []
    links = _check_links(raw_links, declared, by_name, rd)
    raw_obstacles = raw["obstacles"] if valid(raw.get("obstacles", INVALID)) else []
    obstacles = [(k, o) for k, o in enumerate(raw_obstacles) if valid(o)]
    _check_obstacles(vehicles, by_name, links, obstacles, rd)
    separation = raw.get("separation", INVALID)
    if separation is not None and valid(separation):
        _check_separation(vehicles, links, separation, rd)
    check_resources(raw, vehicles, links, rd)
    if rd.problems:
        return None
    return Mission(
        name=raw["name"],
        origin=raw["origin"],
        planner=raw["planner"],
        vehicles=tuple(v for _, v in vehicles),
        links=tuple(link for _, link in links),
        obstacles=tuple(o for _, o in obstacles),
        separation=separation,
        source=rd.source,
    )
