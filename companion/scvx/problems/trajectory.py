"""Quadcopter trajectories as an SCvx problem: the seed's CMETP (section 3) and its
free-final-time minimum-time problem, for one or several vehicles sharing one time grid.

Conventions (SI, NED, gravity g = [0, 0, +9.80665]):
  * nodes i = 0..N-1 at t_i = i*dt; ``a[i]`` (i >= 1) is the specific thrust held constant over
    [t_{i-1}, t_i] (zero-order hold), so the seed's discrete dynamics are exact:
        p[i] = p[i-1] + v[i-1]*dt + (a[i] + g)*dt^2/2
        v[i] = v[i-1] + (a[i] + g)*dt
    ``a[0]`` is not in the dynamics; it is tied to a[1] so every node carries the control
    applied from it (the setpoint at t=0 is the first interval's).
  * ``|v[i]| <= max_speed`` and ``|a[i]| <= max_thrust_accel`` at every node.
  * With a fixed final time the dynamics are linear and imposed as convex constraints; the cost
    is the seed's minimum energy sum |a[i]|. With a free final time dt is a variable, the
    dynamics are the non-convex equalities (linearised by the solver as in the seed's (7)-(9),
    derived here from the dynamics with a[i] throughout), and the cost is T.

Scaling (so that the SCvx radii, lambda and tolerance are order-1 numbers for any mission):
  position p = centre + L*p^, velocity v = Vs*v^, thrust a = As*a^, time step dt = tau*dt^,
  with L the largest start-goal distance (or stopping distance, see characteristic_length;
  never floored at a fixed length), Vs the largest max_speed, As the largest thrust limit and
  tau = T_ref/(N-1), T_ref the physical estimate of the flight time (time_estimate; a user's
  time_guess only seeds the initial guess, clamped, and never sets a scale). Cost T/T_ref. Position defects are divided by L and velocity
  defects by As*T_ref: a unit scaled defect then moves T/T_ref by O(1), which is what lets one
  lambda be an exact penalty without being so large that it stalls the trust region.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from companion.constants import GRAVITY
from companion.scvx.graph import connected_components
from companion.scvx.problem import (
    AffineRows,
    ConvexDescription,
    Evaluation,
    NormRows,
    ScvxProblem,
    SparsityPattern,
    TrustGroup,
)
from companion.scvx.problems.couplings import (
    CylinderSpec,
    KeepOut,
    PathKeepOut,
    RodKeepOut,
    RodLength,
    RodSpec,
    Separation,
    SeparationSpec,
)

G_NED = np.array([0.0, 0.0, GRAVITY])
#: Chords between nodes get their own keep-out rows when the estimated node spacing
#: (max_speed * T / (N-1)) exceeds this fraction of a cylinder's keep-out radius.
PATH_KEEP_OUT_SPACING = 0.5


@dataclass(frozen=True)
class VehicleSpec:
    start_position: np.ndarray
    start_velocity: np.ndarray
    goal_position: np.ndarray
    goal_velocity: np.ndarray
    max_speed: float
    max_thrust_accel: float
    #: rad, bound on the angle of the thrust a from straight up (-z): |a_xy| <= tan(tilt) (-a_z),
    #: a convex second-order cone. None: no bound.
    max_tilt: float | None = None


@dataclass(frozen=True)
class TrajectorySpec:
    vehicles: Sequence[VehicleSpec]
    nodes: int = 40
    final_time: float | None = None  # None: free final time, minimise T
    time_guess: float | None = None  # T at the initial guess; None: estimated
    rods: Sequence[RodSpec] = ()
    cylinders: Sequence[CylinderSpec] = ()
    separations: Sequence[SeparationSpec] = ()
    state_trust_factor: float = 0.0  # >0 adds p and v to the trust region (x radius)
    time_trust_factor: float = 1.0  # dt^ radius relative to the thrust radius
    # What the plan's users check (SI): SCvx calls a point feasible only within half of these
    defect_tolerance_m: float = 1e-6  # position dynamics defect per interval
    defect_tolerance_mps: float = 1e-6  # velocity dynamics defect per interval
    rod_tolerance_rel: float = 1e-3  # rod length at the nodes, relative to the length
    clearance_tolerance_m: float = 1e-6  # keep-outs and separation

    @property
    def free_time(self) -> bool:
        return self.final_time is None


@dataclass(frozen=True)
class Layout:
    """Where each quantity lives in the flat vector z."""

    n_vehicles: int
    nodes: int
    free_time: bool

    @property
    def per_vehicle(self) -> int:
        return 9 * self.nodes

    @property
    def size(self) -> int:
        return self.n_vehicles * self.per_vehicle + (1 if self.free_time else 0)

    def block(self, k: int, what: str) -> np.ndarray:
        """Index array (N, 3) of vehicle k's 'p', 'v' or 'a'."""
        base = k * self.per_vehicle + {"p": 0, "v": 3, "a": 6}[what] * self.nodes
        return base + np.arange(3 * self.nodes).reshape(self.nodes, 3)

    @property
    def dt(self) -> int:
        if not self.free_time:
            raise ValueError("fixed-time layout has no dt variable")
        return self.size - 1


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


def _clamped_guess(hint: float, vehicles: Sequence[VehicleSpec], estimate: float) -> float:
    """The user's final-time hint, kept where it can be a start: no shorter than the time the
    relaxed physics needs (below it the guess flies faster than any vehicle can), no longer
    than GUESS_FACTOR x the estimate (beyond, the guess hovers and every step is spent
    shrinking the time)."""
    low = max(time_lower_bound(v) for v in vehicles)
    high = GUESS_FACTOR * max(estimate, low)
    return float(min(max(hint, low), high))


class TrajectoryProblem(ScvxProblem):
    """Dynamics, bounds and boundary conditions of K vehicles on one time grid."""

    def __init__(self, spec: TrajectorySpec):
        super().__init__()
        self.spec = spec
        self.K, self.N = len(spec.vehicles), spec.nodes
        if self.N < 3:
            raise ValueError("nodes must be at least 3")
        self.layout = Layout(self.K, self.N, spec.free_time)
        self.n = self.layout.size
        vs = spec.vehicles
        ends = np.array([v.start_position for v in vs] + [v.goal_position for v in vs], float)
        self.centre = 0.5 * (ends.min(axis=0) + ends.max(axis=0))
        self.L = characteristic_length(vs)
        self.Vs = max(v.max_speed for v in vs)
        self.As = max(v.max_thrust_accel for v in vs)
        if spec.free_time:
            # The scale comes from the physics, never from the user's hint: time steps, the
            # time trust region and the velocity rows are all in units of T_ref.
            estimate = max(time_estimate(v) for v in vs)
            self.T_ref = max(estimate, math.sqrt(self.L / self.As))
            self.T_guess = (
                self.T_ref if not spec.time_guess else _clamped_guess(spec.time_guess, vs, self.T_ref)
            )
            # No flight is faster than the physics allows: imposed on the time step, this keeps
            # SCvx out of the degenerate corner T = 0, where every time derivative of the
            # dynamics vanishes (v dt, a dt^2) and virtual control would "fly" the mission.
            self.T_min = (1.0 - MIN_TIME_SLACK) * max(time_lower_bound(v) for v in vs)
        else:
            self.T_ref = self.T_guess = float(spec.final_time)
            self.T_min = 0.0
        self.tau = self.T_ref / (self.N - 1)
        self.pos_row, self.vel_row = self.L, self.As * self.T_ref
        lay, L = self.layout, self.L
        self.rod_terms = [RodLength(r, lay, L) for r in spec.rods]
        self.keep_out_terms = [KeepOut(c, k, lay, L) for c in spec.cylinders for k in range(self.K)]
        self.rod_keep_out_terms = [RodKeepOut(c, r, lay, L) for c in spec.cylinders for r in spec.rods]
        # chords between nodes, when the node spacing is coarse next to the keep-out
        spacing = max(v.max_speed for v in vs) * self.T_ref / (self.N - 1)
        self.path_keep_out_terms = [
            PathKeepOut(c, k, lay, L)
            for c in spec.cylinders
            for k in range(self.K)
            if spacing > PATH_KEEP_OUT_SPACING * c.keep_out
        ]
        self.separation_terms = [Separation(sp_, lay, L) for sp_ in spec.separations]
        self.inequality_terms = (
            self.keep_out_terms + self.rod_keep_out_terms + self.path_keep_out_terms + self.separation_terms
        )
        eq_parts = ([self._dynamics_pattern()] if spec.free_time else []) + [
            SparsityPattern(t.rows, t.cols, t.n_rows) for t in self.rod_terms
        ]
        self.equality_pattern = _stack_patterns(eq_parts)
        self.inequality_pattern = _stack_patterns(
            [SparsityPattern(t.rows, t.cols, t.n_rows) for t in self.inequality_terms]
        )

    # --- unit conversion -------------------------------------------------------------------
    def unpack(self, z: np.ndarray) -> dict:
        """Physical arrays: p, v, a of shape (K, N, 3), dt scalar, t (N,)."""
        lay = self.layout
        p = np.stack([self.centre + self.L * z[lay.block(k, "p")] for k in range(self.K)])
        v = np.stack([self.Vs * z[lay.block(k, "v")] for k in range(self.K)])
        a = np.stack([self.As * z[lay.block(k, "a")] for k in range(self.K)])
        # dt >= 0 holds to solver precision only; a time step is never negative
        dt = max(self.tau * z[lay.dt], 0.0) if lay.free_time else self.tau
        return {"p": p, "v": v, "a": a, "dt": float(dt), "t": float(dt) * np.arange(self.N)}

    def pack(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float) -> np.ndarray:
        lay = self.layout
        z = np.zeros(self.n)
        for k in range(self.K):
            z[lay.block(k, "p")] = (p[k] - self.centre) / self.L
            z[lay.block(k, "v")] = v[k] / self.Vs
            z[lay.block(k, "a")] = a[k] / self.As
        if lay.free_time:
            z[lay.dt] = dt / self.tau
        return z

    # --- convex part -----------------------------------------------------------------------
    def cost_expression(self, z: cp.Variable) -> cp.Expression:
        if self.layout.free_time:
            return z[self.layout.dt]  # = T / T_ref
        terms = [
            cp.sum(
                cp.norm(
                    cp.reshape(z[self.layout.block(k, "a")[1:].ravel()], (self.N - 1, 3), order="C"),
                    2,
                    axis=1,
                )
            )
            for k in range(self.K)
        ]
        return cp.sum(cp.hstack(terms)) / (self.N - 1)

    def cost(self, z: np.ndarray) -> float:
        if self.layout.free_time:
            return float(z[self.layout.dt])
        a = np.stack([z[self.layout.block(k, "a")][1:] for k in range(self.K)])
        return float(np.linalg.norm(a, axis=2).sum() / (self.N - 1))

    def _mat(self, z: cp.Variable, k: int, what: str) -> cp.Expression:
        return cp.reshape(z[self.layout.block(k, what).ravel()], (self.N, 3), order="C")

    def structure_key(self):
        spec = self.spec
        return (
            "trajectory",
            self.K,
            self.N,
            spec.free_time,
            tuple((r.i, r.j, r.max_height_difference is not None) for r in spec.rods),
            len(spec.cylinders),
            tuple((q.i, q.j) for q in spec.separations),
            len(self.path_keep_out_terms),
            tuple(v.max_tilt is not None for v in spec.vehicles),
            spec.state_trust_factor,
            spec.time_trust_factor,
        )  # trust groups and their factors

    def data(self) -> dict:
        """Every number of this instance that the convex constraints use (scaled units)."""
        vs = self.spec.vehicles
        d = {
            "start_p": np.array([(v.start_position - self.centre) / self.L for v in vs]),
            "start_v": np.array([v.start_velocity / self.Vs for v in vs]),
            "goal_p": np.array([(v.goal_position - self.centre) / self.L for v in vs]),
            "goal_v": np.array([v.goal_velocity / self.Vs for v in vs]),
            "max_speed": np.repeat([v.max_speed / self.Vs for v in vs], self.N),
            "max_thrust": np.repeat([v.max_thrust_accel / self.As for v in vs], self.N),
        }
        if self.layout.free_time:
            d["min_dt"] = np.array(self.T_min / self.T_ref)  # dt^ = T / T_ref
        tilted = [v for v in vs if v.max_tilt is not None]
        if tilted:
            d["tan_tilt"] = np.repeat([math.tan(v.max_tilt) for v in tilted], self.N)
        slopes = [
            r.max_height_difference / self.L for r in self.spec.rods if r.max_height_difference is not None
        ]
        if slopes:
            d["max_height_difference"] = np.array(slopes)
        if not self.layout.free_time:  # exact fixed-dt dynamics, rows scaled as the defects
            dt = self.tau
            d.update(
                {
                    "pos_v": np.array(dt * self.Vs / self.L),
                    "pos_a": np.array(dt * dt * self.As / (2 * self.L)),
                    "pos_g": dt * dt / (2 * self.L) * G_NED,
                    "vel_v": np.array(self.Vs / self.vel_row),
                    "vel_a": np.array(dt * self.As / self.vel_row),
                    "vel_g": dt / self.vel_row * G_NED,
                }
            )
        return d

    def convex_constraints(self, z: cp.Variable, data: dict) -> list[cp.Constraint]:
        cons: list[cp.Constraint] = []
        for k in range(self.K):
            P, V, A = self._mat(z, k, "p"), self._mat(z, k, "v"), self._mat(z, k, "a")
            cons += [
                P[0] == data["start_p"][k],
                V[0] == data["start_v"][k],
                P[self.N - 1] == data["goal_p"][k],
                V[self.N - 1] == data["goal_v"][k],
                A[0] == A[1],
            ]
            if not self.layout.free_time:
                ones = np.ones((self.N - 1, 1))
                cons += [  # the exact dynamics (dt fixed: linear)
                    P[1:] - P[:-1]
                    == data["pos_v"] * V[:-1]
                    + data["pos_a"] * A[1:]
                    + ones @ cp.reshape(data["pos_g"], (1, 3), order="C"),
                    data["vel_v"] * (V[1:] - V[:-1])
                    == data["vel_a"] * A[1:] + ones @ cp.reshape(data["vel_g"], (1, 3), order="C"),
                ]
        # One cone constraint per kind for the whole fleet: cvxpy's conic formatting costs
        # time per constraint object proportional to (#variables x #parameters).
        lay = self.layout
        V_all = cp.reshape(
            z[np.concatenate([lay.block(k, "v") for k in range(self.K)]).ravel()],
            (self.K * self.N, 3),
            order="C",
        )
        A_all = cp.reshape(
            z[np.concatenate([lay.block(k, "a") for k in range(self.K)]).ravel()],
            (self.K * self.N, 3),
            order="C",
        )
        cons += [
            cp.norm(V_all, 2, axis=1) <= data["max_speed"],
            cp.norm(A_all, 2, axis=1) <= data["max_thrust"],
        ]
        tilted = [k for k, v in enumerate(self.spec.vehicles) if v.max_tilt is not None]
        if tilted:  # thrust inside the tilt cone (convex: exact in every subproblem)
            A_tilt = cp.reshape(
                z[np.concatenate([lay.block(k, "a") for k in tilted]).ravel()],
                (len(tilted) * self.N, 3),
                order="C",
            )
            cons.append(cp.norm(A_tilt[:, :2], 2, axis=1) <= cp.multiply(data["tan_tilt"], -A_tilt[:, 2]))
        sloped = [r for r in self.spec.rods if r.max_height_difference is not None]
        for n, rod in enumerate(sloped):  # the seed's convex slope bound, interior nodes
            zi = self._mat(z, rod.i, "p")[1 : self.N - 1, 2]
            zj = self._mat(z, rod.j, "p")[1 : self.N - 1, 2]
            cons += [zi - zj <= data["max_height_difference"][n], zj - zi <= data["max_height_difference"][n]]
        if self.layout.free_time:
            cons.append(z[self.layout.dt] >= data["min_dt"])
        return cons

    def convex_description(self) -> ConvexDescription:
        """cost_expression and convex_constraints once more as sparse rows (the same constraints,
        one for one, so that every solver path solves the same conic program)."""
        d, lay, N = self.data(), self.layout, self.N
        of = AffineRows.of
        zero: list[AffineRows] = []
        for k in range(self.K):
            P, V, A = lay.block(k, "p"), lay.block(k, "v"), lay.block(k, "a")
            zero += [
                of(P[0], 1.0, -d["start_p"][k]),
                of(V[0], 1.0, -d["start_v"][k]),
                of(P[N - 1], 1.0, -d["goal_p"][k]),
                of(V[N - 1], 1.0, -d["goal_v"][k]),
                of(A[0]) - of(A[1]),
            ]
            if not lay.free_time:  # the exact fixed-dt dynamics
                g_p = np.tile(d["pos_g"], N - 1)
                g_v = np.tile(d["vel_g"], N - 1)
                zero += [
                    of(P[1:]) - of(P[:-1]) - of(V[:-1], d["pos_v"]) - of(A[1:], d["pos_a"], g_p),
                    of(V[1:], d["vel_v"]) - of(V[:-1], d["vel_v"]) - of(A[1:], d["vel_a"], g_v),
                ]
        v_all = np.concatenate([lay.block(k, "v") for k in range(self.K)])
        a_all = np.concatenate([lay.block(k, "a") for k in range(self.K)])
        bounds = [
            (NormRows(of(v_all), 3), AffineRows.constant(d["max_speed"])),
            (NormRows(of(a_all), 3), AffineRows.constant(d["max_thrust"])),
        ]
        tilted = [k for k, v in enumerate(self.spec.vehicles) if v.max_tilt is not None]
        if tilted:
            a_tilt = np.concatenate([lay.block(k, "a") for k in tilted])
            bounds.append((NormRows(of(a_tilt[:, :2]), 2), of(a_tilt[:, 2], -d["tan_tilt"])))
        nonneg: list[AffineRows] = []
        sloped = [r for r in self.spec.rods if r.max_height_difference is not None]
        for n, rod in enumerate(sloped):
            zi = lay.block(rod.i, "p")[1 : N - 1, 2]
            zj = lay.block(rod.j, "p")[1 : N - 1, 2]
            h = d["max_height_difference"][n]
            nonneg += [of(zj, 1.0, h) - of(zi), of(zi, 1.0, h) - of(zj)]
        if lay.free_time:
            nonneg.append(of([lay.dt], 1.0, -float(d["min_dt"])))
            return ConvexDescription(of([lay.dt]), zero, nonneg, bounds)
        a_cost = np.concatenate([lay.block(k, "a")[1:] for k in range(self.K)])
        return ConvexDescription(
            AffineRows.constant([0.0]),
            zero,
            nonneg,
            bounds,
            cost_norms=[(NormRows(of(a_cost), 3), 1.0 / (N - 1))],
        )

    # --- non-convex part: free-time dynamics -----------------------------------------------
    def _dynamics_pattern(self) -> SparsityPattern:
        """Rows: for each vehicle k, interval i=1..N-1: 3 position rows then 3 velocity rows."""
        lay, N = self.layout, self.N
        rows, cols = [], []
        eye_r = np.arange(3)
        for k in range(self.K):
            P, V, A = lay.block(k, "p"), lay.block(k, "v"), lay.block(k, "a")
            for i in range(1, N):
                r0 = (k * (N - 1) + (i - 1)) * 6
                rp, rv = r0 + eye_r, r0 + 3 + eye_r
                for blk in (P[i], P[i - 1], V[i - 1], A[i]):
                    rows.append(rp), cols.append(blk)
                rows.append(rp), cols.append(np.full(3, lay.dt))
                for blk in (V[i], V[i - 1], A[i]):
                    rows.append(rv), cols.append(blk)
                rows.append(rv), cols.append(np.full(3, lay.dt))
        # Per interval, 27 entries in 9 blocks of 3 (see _dynamics). Only the dt column varies
        # freely; the others are constants or constants times dt or dt^2 (shared scalars).
        # Coefficients are +-1 so that they depend on the structure only; the mission's scales
        # live in the group scalars (see _dynamics): [1, dt*Vs/L, dt^2*As/(2L), Vs/vel_row, dt*As/vel_row].
        per_interval = np.repeat([0, 0, 1, 2, -1, 3, 3, 4, -1], 3)
        coef = np.repeat([1.0, -1.0, -1.0, -1.0, 0.0, 1.0, -1.0, -1.0, 0.0], 3)
        M = self.K * (N - 1)
        return SparsityPattern(
            np.concatenate(rows),
            np.concatenate(cols),
            M * 6,
            shared=np.tile(per_interval, M),
            coef=np.tile(coef, M),
        )

    def equalities(self, z: np.ndarray) -> Evaluation:
        parts = [self._dynamics(z)] if self.layout.free_time else []
        if self.rod_terms:
            p = self.unpack(z)["p"]
            parts += [Evaluation(*t.evaluate(p)) for t in self.rod_terms]
        return _stack_evaluations(parts)

    def inequalities(self, z: np.ndarray) -> Evaluation:
        if not self.inequality_terms:
            return Evaluation.empty()
        p = self.unpack(z)["p"]
        return _stack_evaluations([Evaluation(*t.evaluate(p)) for t in self.inequality_terms])

    def _dynamics(self, z: np.ndarray) -> Evaluation:
        x = self.unpack(z)
        p, v, a, dt = x["p"], x["v"], x["a"], x["dt"]
        acc = a[:, 1:] + G_NED  # (K, N-1, 3) kinematic acceleration per interval
        hp = p[:, 1:] - p[:, :-1] - v[:, :-1] * dt - acc * dt * dt / 2
        hv = v[:, 1:] - v[:, :-1] - acc * dt
        values = np.concatenate([hp / self.pos_row, hv / self.vel_row], axis=2).ravel()
        # Jacobian entries in pattern order, per interval: hp wrt p[i], p[i-1], v[i-1], a[i], dt;
        # hv wrt v[i], v[i-1], a[i], dt. Each block is diagonal (3 entries) or a column (dt).
        M = self.K * (self.N - 1)
        one = np.ones((M, 3))
        dhp_dt = (-(v[:, :-1] + acc * dt) * self.tau / self.pos_row).reshape(M, 3)
        dhv_dt = (-acc * self.tau / self.vel_row).reshape(M, 3)
        kp, kv = self.L / self.pos_row, self.Vs / self.vel_row
        jac = np.concatenate(
            [
                one * kp,
                -one * kp,
                -one * dt * self.Vs / self.pos_row,
                -one * dt * dt / 2 * self.As / self.pos_row,
                dhp_dt,
                one * kv,
                -one * kv,
                -one * dt * self.As / self.vel_row,
                dhv_dt,
            ],
            axis=1,
        )
        shared = np.array(
            [
                1.0,
                dt * self.Vs / self.pos_row,
                dt * dt * self.As / (2 * self.pos_row),
                self.Vs / self.vel_row,
                dt * self.As / self.vel_row,
            ]
        )
        return Evaluation(values, jac.ravel(), shared=shared)

    # --- algorithm hints -------------------------------------------------------------------
    def feasibility_tolerances(self) -> tuple:
        """Per-row tolerances in scaled units: half of the SI tolerances of the spec, divided
        by each row's scale (dynamics: L and As*T_ref; rods, keep-outs, separation: L)."""
        spec, half = self.spec, 0.5
        eq = []
        if self.layout.free_time:
            per_interval = np.r_[
                np.full(3, spec.defect_tolerance_m / self.pos_row),
                np.full(3, spec.defect_tolerance_mps / self.vel_row),
            ]
            eq.append(np.tile(per_interval, self.K * (self.N - 1)))
        eq += [np.full(t.n_rows, spec.rod_tolerance_rel * t.rod.length / self.L) for t in self.rod_terms]
        n_in = sum(t.n_rows for t in self.inequality_terms)
        eq_tol = half * (np.concatenate(eq) if eq else np.zeros(0))
        return eq_tol, np.full(n_in, half * spec.clearance_tolerance_m / self.L)

    def trust_groups(self) -> list[TrustGroup]:
        lay = self.layout
        thrust = np.concatenate([lay.block(k, "a") for k in range(self.K)])
        groups = [TrustGroup("thrust", thrust, 1.0)]
        if lay.free_time:
            groups.append(TrustGroup("time", np.array([[lay.dt]]), self.spec.time_trust_factor))
        if self.spec.state_trust_factor > 0:
            state = np.concatenate([lay.block(k, w) for k in range(self.K) for w in ("p", "v")])
            groups.append(TrustGroup("state", state, self.spec.state_trust_factor))
        return groups

    def initial_guess(self) -> np.ndarray:
        """Straight lines at T_guess, bent to break the symmetries SCvx cannot break itself.

        Vehicles joined by rods move as one rigid body: their centroid follows the Hermite path
        and their offsets rotate smoothly from the start to the goal attitude (a rod that turns
        round would otherwise shrink to nothing mid-flight, where its gradient vanishes).

        A straight path through a pillar's axis, or four vehicles meeting at one point, give
        linearisations with zero gradient (the push-out direction is undefined) and SCvx would
        stall there. So: every rigid cluster (vehicles joined by rods) is translated sideways
        around each obstacle its path crosses (rods keep their length under a translation),
        and with separation constraints every cluster keeps to its right, roundabout-style.
        Velocities and thrusts are finite differences of the bent paths: the guess is nearly
        dynamically consistent, so the first linearisation is a good one.
        """
        N, T = self.N, self.T_guess
        s = np.linspace(0.0, 1.0, N)
        vs = self.spec.vehicles
        p0, pf = (
            np.array([getattr(v, f) for v in vs], float)[:, None, :]
            for f in ("start_position", "goal_position")
        )
        v0, vf = (
            np.array([getattr(v, f) for v in vs], float)[:, None, :]
            for f in ("start_velocity", "goal_velocity")
        )
        # cubic Hermite between the boundary states: smooth, and right at both ends
        h = s[None, :, None]
        p = (
            (2 * h**3 - 3 * h**2 + 1) * p0
            + (h**3 - 2 * h**2 + h) * T * v0
            + (-2 * h**3 + 3 * h**2) * pf
            + (h**3 - h**2) * T * vf
        )
        for members in self._rigid_clusters():
            if len(members) > 1:
                p[members] = _rigid_interpolation(p[members], s)
            centroid = p[members].mean(axis=0)  # (N, 3)
            extent = max(float(np.linalg.norm(p[m, 0] - centroid[0])) for m in members)
            heading = centroid[-1, :2] - centroid[0, :2]
            heading = (
                heading / np.linalg.norm(heading) if np.linalg.norm(heading) > 1e-9 else np.array([1.0, 0.0])
            )
            left = np.array([heading[1], -heading[0]])  # NED: north x east, left of travel
            shift = np.zeros((N, 2))
            if self.spec.separations:
                gap = max(sp_.distance for sp_ in self.spec.separations)
                shift += -left * gap * np.sin(np.pi * s)[:, None]  # keep right
            for cyl in self.spec.cylinders:
                path = centroid[:, :2] + shift
                need = 1.3 * (cyl.keep_out + extent)
                # closest approach of the polyline (its chords, not just its nodes: coarse
                # nodes can straddle a pillar)
                i, u = _closest_chord(path, np.asarray(cyl.center))
                closest = path[i] + u * (path[i + 1] - path[i])
                rel = closest - np.asarray(cyl.center)
                peak = s[i] + u * (s[i + 1] - s[i])
                if np.linalg.norm(rel) >= need or peak <= 0.0 or peak >= 1.0:
                    continue
                # push sideways (across the direction of travel), to the side it passes on
                lateral = float(rel @ left)
                away = left if lateral >= 0 else -left
                shift += away * (need - abs(lateral)) * _bump(s, peak)[:, None]
            p[members, :, :2] += shift[None]
        dt = T / (N - 1)
        v = np.gradient(p, dt, axis=1)
        v[:, 0] = [veh.start_velocity for veh in self.spec.vehicles]
        v[:, -1] = [veh.goal_velocity for veh in self.spec.vehicles]
        a = np.empty_like(p)
        a[:, 1:] = np.diff(v, axis=1) / dt - G_NED
        a[:, 0] = a[:, 1]
        # inside the convex bounds, so that the first trust region meets the feasible set
        v = _clip_norm(v, np.array([veh.max_speed for veh in vs])[:, None])
        a = _clip_norm(a, np.array([veh.max_thrust_accel for veh in vs])[:, None])
        for k, veh in enumerate(vs):
            if veh.max_tilt is not None:
                a[k] = _into_tilt_cone(a[k], veh.max_tilt)
        return self.pack(p, v, a, dt)

    def _rigid_clusters(self) -> list[list[int]]:
        return connected_components(self.K, [(r.i, r.j) for r in self.spec.rods])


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
    turn = Slerp([0.0, 1.0], Rotation.concatenate([Rotation.identity(), rotation]))(ease)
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


def _stack_patterns(parts: list[SparsityPattern]) -> SparsityPattern:
    if not parts:
        return SparsityPattern.empty()
    offsets = np.cumsum([0] + [p.n_rows for p in parts])
    shared = [p.shared if p.shared is not None else np.full(p.nnz, -1) for p in parts]
    coef = [p.coef if p.coef is not None else np.zeros(p.nnz) for p in parts]
    # shared-group ids stay valid only if at most the first part declares groups
    assert all(sh.max(initial=-1) < 0 for sh in shared[1:]), "only the first part may share"
    return SparsityPattern(
        np.concatenate([p.rows + o for p, o in zip(parts, offsets)]).astype(int),
        np.concatenate([p.cols for p in parts]).astype(int),
        int(offsets[-1]),
        shared=np.concatenate(shared).astype(int),
        coef=np.concatenate(coef),
    )


def _stack_evaluations(parts: list[Evaluation]) -> Evaluation:
    if not parts:
        return Evaluation.empty()
    return Evaluation(
        np.concatenate([p.values for p in parts]),
        np.concatenate([p.jacobian for p in parts]),
        shared=parts[0].shared,
    )
