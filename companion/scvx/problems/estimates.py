"""Cheap physical estimates of one vehicle's flight: the minimum-time estimate that scales the
problem and seeds the search, lower bounds that no flight beats, the position scale L, and the
clamp on a user's final-time hint."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.constants import GRAVITY
from companion.scvx.problems.dynamics import G_NED
from companion.scvx.problems.spec import VehicleSpec


def time_estimate(vehicle: VehicleSpec) -> float:
    """A cheap estimate of one vehicle's minimum time, used to scale and to seed the search.

    Straight-line motion along the displacement with the boundary velocities projected on it,
    accelerating and braking with the largest kinematic acceleration the thrust bound allows
    along that line against gravity, capped by max_speed (a trapezoidal profile). It is exact
    for rest-to-rest flights in continuous time and within tens of percent otherwise. When the
    boundary velocities do not fit the displacement (a short leg flown at speed, a vehicle
    that must turn round), the per-axis bound of :func:`axis_time_bound` takes over.
    """
    return max(_line_time(vehicle, relaxed=False), axis_time_bound(vehicle))


def time_lower_bound(vehicle: VehicleSpec) -> float:
    """A lower bound on one vehicle's minimum time: the same profile for the motion projected
    on the displacement, where the kinematic acceleration along it can reach amax + u.g (any
    sideways thrust allowed, no tilt bound), and the per-axis bound. Every feasible flight
    projects onto a feasible motion of each relaxation, so none is faster."""
    return max(_line_time(vehicle, relaxed=True), axis_time_bound(vehicle))


def axis_time_bound(vehicle: VehicleSpec) -> float:
    """A lower bound from each axis of NED alone: the motion along axis e is a double
    integrator whose acceleration e.(a + g) lies in [e.g - amax, e.g + amax] and whose speed
    is at most max_speed; its minimum time (bang-bang, overshoot and return included) bounds
    the flight's. This is what sees that a vehicle moving down at 1 m/s and asked to end 1 cm
    lower, moving down again, must first stop, climb and come back."""
    d = np.asarray(vehicle.goal_position, float) - np.asarray(vehicle.start_position, float)
    v0, vf = np.asarray(vehicle.start_velocity, float), np.asarray(vehicle.goal_velocity, float)
    amax, vmax = vehicle.max_thrust_accel, vehicle.max_speed
    out = 0.0
    for e in range(3):
        up, down = amax + G_NED[e], amax - G_NED[e]  # largest acceleration along +e and along -e
        out = max(out, _bang_bang_time(d[e], v0[e], vf[e], up, down), abs(d[e]) / vmax)
    return out


def _bang_bang_time(d: float, v0: float, vf: float, up: float, down: float) -> float:
    """Minimum time of x'' in [-down, up] from (0, v0) to (d, vf), no speed bound: one switch,
    either "push then brake" or "brake then push" (each with either sign of the switching
    speed); the fastest of the valid ones."""
    best = math.inf
    # push (+up) then brake (-down): vm^2 (1/2up + 1/2down) = d + v0^2/2up + vf^2/2down
    s1 = (d + v0 * v0 / (2 * up) + vf * vf / (2 * down)) / (1 / (2 * up) + 1 / (2 * down))
    # brake (-down) then push (+up): vm^2 (1/2down + 1/2up) = v0^2/2down + vf^2/2up - d
    s2 = (v0 * v0 / (2 * down) + vf * vf / (2 * up) - d) / (1 / (2 * down) + 1 / (2 * up))
    eps = 1e-12 * (1.0 + abs(v0) + abs(vf))
    for sq, first, second, sign in ((s1, up, down, 1.0), (s2, down, up, -1.0)):
        if sq < 0:
            continue
        for vm in (math.sqrt(sq), -math.sqrt(sq)):
            t1, t2 = sign * (vm - v0) / first, sign * (vm - vf) / second
            if t1 >= -eps and t2 >= -eps:
                best = min(best, max(t1, 0.0) + max(t2, 0.0))
    return 0.0 if not math.isfinite(best) else best


def _line_time(vehicle: VehicleSpec, relaxed: bool) -> float:
    d = np.asarray(vehicle.goal_position, float) - np.asarray(vehicle.start_position, float)
    dist = float(np.linalg.norm(d))
    amax, vmax = vehicle.max_thrust_accel, vehicle.max_speed
    # A tilt bound caps the horizontal thrust at g tan(tilt) while holding altitude.
    horizontal = math.inf if vehicle.max_tilt is None or relaxed else GRAVITY * math.tan(vehicle.max_tilt)
    if dist < 1e-9:
        dv = float(np.linalg.norm(np.asarray(vehicle.goal_velocity) - np.asarray(vehicle.start_velocity)))
        return dv / (amax + GRAVITY) if relaxed else dv / max(amax - GRAVITY, 1e-3)
    u = d / dist
    ug = float(u @ G_NED)
    if relaxed:
        acc, dec = amax + ug, amax - ug
    else:
        root = math.sqrt(max(ug * ug + amax * amax - GRAVITY * GRAVITY, 0.0))
        acc, dec = ug + root, -ug + root  # kinematic accel available along +u and -u
    along_h = math.hypot(u[0], u[1])
    if along_h > 1e-9:
        acc, dec = min(acc, horizontal / along_h), min(dec, horizontal / along_h)
    u0 = float(np.clip(u @ vehicle.start_velocity, -vmax, vmax))
    uf = float(np.clip(u @ vehicle.goal_velocity, -vmax, vmax))
    # peak speed of accelerate-then-brake: dist = (vp^2-u0^2)/(2acc) + (vp^2-uf^2)/(2dec)
    vp2 = (2 * dist + u0 * u0 / acc + uf * uf / dec) / (1 / acc + 1 / dec)
    vp = math.sqrt(max(vp2, max(u0, uf, 0.0) ** 2))
    if vp <= vmax:
        return max((vp - u0) / acc + (vp - uf) / dec, dist / vmax)
    t_acc, t_dec = (vmax - u0) / acc, (vmax - uf) / dec
    d_acc = (vmax * vmax - u0 * u0) / (2 * acc)
    d_dec = (vmax * vmax - uf * uf) / (2 * dec)
    return t_acc + t_dec + max(dist - d_acc - d_dec, 0.0) / vmax


#: The time step's lower bound is the physical lower bound less this (relative): the bound is
#: never the optimum, and the margin keeps its rounding from cutting one off.
MIN_TIME_SLACK = 1e-3
#: A final-time hint is taken within [lower bound, GUESS_FACTOR x estimate] of the physics.
GUESS_FACTOR = 2.0


def characteristic_length(vehicles: Sequence[VehicleSpec]) -> float:
    """The position scale L: the longest leg, or, when a vehicle must run out and back to
    change its velocity, the distance it takes to stop (v^2 / 2a, braking a descent with only
    amax - g). Not floored at any fixed length: a position defect of one leg must cost what
    flying it costs, or the virtual control "teleports" a short leg instead of flying it
    (lambda is an exact penalty only in these units)."""
    leg = max(
        float(np.linalg.norm(np.asarray(v.goal_position) - np.asarray(v.start_position))) for v in vehicles
    )
    stop = 0.0
    for v in vehicles:
        horizontal = math.sqrt(v.max_thrust_accel**2 - GRAVITY**2)
        for vel in (np.asarray(v.start_velocity, float), np.asarray(v.goal_velocity, float)):
            brake_z = v.max_thrust_accel - GRAVITY if vel[2] > 0 else v.max_thrust_accel + GRAVITY
            stop = max(stop, float(vel[:2] @ vel[:2]) / (2 * horizontal), float(vel[2] ** 2) / (2 * brake_z))
    return max(leg, stop, 1e-9)


def clamped_guess(hint: float, vehicles: Sequence[VehicleSpec], estimate: float) -> float:
    """The user's final-time hint, kept where it can be a start: no shorter than the time the
    relaxed physics needs (below it the guess flies faster than any vehicle can), no longer
    than GUESS_FACTOR x the estimate (beyond, the guess hovers and every step is spent
    shrinking the time)."""
    low = max(time_lower_bound(v) for v in vehicles)
    high = GUESS_FACTOR * max(estimate, low)
    return float(min(max(hint, low), high))
