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
  time_guess only seeds the initial guess, clamped, and never sets a scale). Cost T/T_ref.
  Position defects are divided by L and velocity defects by As*T_ref: a unit scaled defect then
  moves T/T_ref by O(1), which is what lets one lambda be an exact penalty without being so
  large that it stalls the trust region.

The problem is assembled here from its parts, each a module of this package: ``spec`` (what is
asked), ``layout`` (where everything lives in z and in the rows), ``estimates`` (time estimates
and bounds, the position scale), ``dynamics`` (the defects and their Jacobian, from one table),
``couplings`` (rods, keep-outs, separation), ``convex`` (the convex constraints, for cvxpy and
for the direct path) and ``guess`` (the initial guess).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Hashable

import cvxpy as cp
import numpy as np

from companion.scvx.problem import ConvexDescription, Evaluation, ScvxProblem, SparsityPattern, TrustGroup
from companion.scvx.problems import convex, dynamics, guess
from companion.scvx.problems.couplings import (
    CylinderSpec,
    KeepOut,
    PathKeepOut,
    RodKeepOut,
    RodLength,
    RodMidLength,
    RodSpec,
    Separation,
    SeparationSpec,
)
from companion.scvx.problems.dynamics import G_NED
from companion.scvx.problems.estimates import (
    GUESS_FACTOR,
    MIN_TIME_SLACK,
    axis_time_bound,
    characteristic_length,
    clamped_guess,
    time_estimate,
    time_lower_bound,
)
from companion.scvx.problems.layout import Layout, stack_evaluations, stack_patterns
from companion.scvx.problems.spec import TrajectorySpec, VehicleSpec

__all__ = [
    "CylinderSpec",
    "G_NED",
    "GUESS_FACTOR",
    "Layout",
    "MIN_TIME_SLACK",
    "PATH_KEEP_OUT_SPACING",
    "RodSpec",
    "SeparationSpec",
    "TrajectoryProblem",
    "TrajectorySpec",
    "VehicleSpec",
    "axis_time_bound",
    "characteristic_length",
    "time_estimate",
    "time_lower_bound",
]

#: Chords between nodes get their own keep-out rows when the estimated node spacing
#: (max_speed * T / (N-1)) exceeds this fraction of a cylinder's keep-out radius.
PATH_KEEP_OUT_SPACING = 0.5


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
        self._set_scales(spec)
        self._set_terms(spec)
        eq_parts = ([dynamics.pattern(self.layout)] if spec.free_time else []) + [
            SparsityPattern(t.rows, t.cols, t.n_rows) for t in self.rod_terms
        ]
        self.equality_pattern = stack_patterns(eq_parts)
        self.inequality_pattern = stack_patterns(
            [SparsityPattern(t.rows, t.cols, t.n_rows) for t in self.inequality_terms]
        )

    def _set_scales(self, spec: TrajectorySpec) -> None:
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
                self.T_ref if not spec.time_guess else clamped_guess(spec.time_guess, vs, self.T_ref)
            )
            # No flight is faster than the physics allows: imposed on the time step, this keeps
            # SCvx out of the degenerate corner T = 0, where every time derivative of the
            # dynamics vanishes (v dt, a dt^2) and virtual control would "fly" the mission.
            self.T_min = (1.0 - MIN_TIME_SLACK) * max(time_lower_bound(v) for v in vs)
        else:
            assert spec.final_time is not None
            self.T_ref = self.T_guess = float(spec.final_time)
            self.T_min = 0.0
        self.tau = self.T_ref / (self.N - 1)
        self.pos_row, self.vel_row = self.L, self.As * self.T_ref

    def _set_terms(self, spec: TrajectorySpec) -> None:
        lay, L = self.layout, self.L
        self.rod_terms = [RodLength(r, lay, L) for r in spec.rods]
        self.keep_out_terms = [KeepOut(c, k, lay, L) for c in spec.cylinders for k in range(self.K)]
        self.rod_keep_out_terms = [RodKeepOut(c, r, lay, L) for c in spec.cylinders for r in spec.rods]
        # chords between nodes, when the node spacing is coarse next to the keep-out
        spacing = max(v.max_speed for v in spec.vehicles) * self.T_ref / (self.N - 1)
        self.path_keep_out_terms = [
            PathKeepOut(c, k, lay, L)
            for c in spec.cylinders
            for k in range(self.K)
            if spacing > PATH_KEEP_OUT_SPACING * c.keep_out
        ]
        self.separation_terms = [Separation(sp_, lay, L) for sp_ in spec.separations]
        # (last: the other terms keep their rows)
        self.rod_mid_terms = [
            RodMidLength(r, spec.rod_mid_band_rel, lay, L, (self.Vs, self.As, self.tau))
            for r in (spec.rods if spec.rod_mid_bands else ())
        ]
        self.inequality_terms: list[KeepOut | RodKeepOut | PathKeepOut | Separation | RodMidLength] = [
            *self.keep_out_terms,
            *self.rod_keep_out_terms,
            *self.path_keep_out_terms,
            *self.separation_terms,
            *self.rod_mid_terms,
        ]

    # --- unit conversion -------------------------------------------------------------------
    def unpack(self, z: np.ndarray) -> dict:
        """Physical arrays: p, v, a of shape (K, N, 3), dt scalar, t (N,)."""
        lay = self.layout
        x = lay.states(z)
        p, v, a = self.centre + self.L * x[:, 0], self.Vs * x[:, 1], self.As * x[:, 2]
        # dt >= 0 holds to solver precision only; a time step is never negative
        dt = max(self.tau * z[lay.dt_index], 0.0) if lay.free_time else self.tau
        return {"p": p, "v": v, "a": a, "dt": float(dt), "t": float(dt) * np.arange(self.N)}

    def pack(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float) -> np.ndarray:
        lay = self.layout
        z = np.zeros(self.n)
        for k in range(self.K):
            z[lay.block(k, "p")] = (p[k] - self.centre) / self.L
            z[lay.block(k, "v")] = v[k] / self.Vs
            z[lay.block(k, "a")] = a[k] / self.As
        if lay.free_time:
            z[lay.dt_index] = dt / self.tau
        return z

    def with_rod_bands(self) -> TrajectoryProblem:
        """This problem with every rod's mid-interval length band (couplings.RodMidLength),
        its other terms' inflations kept: the same variables (a point of one is a point of the
        other), more rows, another structure."""
        if self.spec.rod_mid_bands:
            return self
        banded = TrajectoryProblem(dataclasses.replace(self.spec, rod_mid_bands=True))
        # (the bands are the last terms: the others are in the same order)
        for before, now in zip(self.inequality_terms, banded.inequality_terms):
            now.inflation = before.inflation
        return banded

    def rests_at_both_ends(self) -> bool:
        """Every vehicle starts and ends at rest (what :meth:`time_stretched` needs)."""
        return all(not np.any(v.start_velocity) and not np.any(v.goal_velocity) for v in self.spec.vehicles)

    def time_stretched(self, z: np.ndarray, factor: float) -> np.ndarray:
        """z flown ``factor`` (>= 1) times slower along the same path: dt x factor, v / factor,
        and the kinematic acceleration (a + g) / factor^2 (NED, a the specific thrust), so the
        zero-order-hold dynamics still hold exactly and the positions are z's. The new thrust
        c a + (1 - c)(-g), c = 1 / factor^2, is a convex combination of z's thrust and hover's,
        so it keeps the thrust and tilt limits (hover meets both); the speeds shrink. Only the
        boundary velocities change (divided by factor): for vehicles at rest at both ends
        (:meth:`rests_at_both_ends`) the stretched point meets every convex constraint z meets."""
        if not self.layout.free_time or factor < 1.0:
            raise ValueError("a time stretch needs a free-time problem and a factor >= 1")
        x = self.unpack(z)
        return self.pack(x["p"], x["v"] / factor, (x["a"] + G_NED) / factor**2 - G_NED, x["dt"] * factor)

    # --- convex part -----------------------------------------------------------------------
    def cost_expression(self, z: cp.Variable) -> cp.Expression:
        return convex.cost_expression(self, z)

    def cost(self, z: np.ndarray) -> float:
        if self.layout.free_time:
            return float(z[self.layout.dt_index])
        a = np.stack([z[self.layout.block(k, "a")][1:] for k in range(self.K)])
        return float(np.linalg.norm(a, axis=2).sum() / (self.N - 1))

    def structure_key(self) -> Hashable:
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
            spec.rod_mid_bands,
        )  # trust groups and their factors

    def data(self) -> dict[str, np.ndarray]:
        """Every number of this instance that the convex constraints use (scaled units)."""
        return convex.data(self)

    def convex_constraints(self, z: cp.Variable, data: dict) -> list[cp.Constraint]:
        return convex.constraints(self, z, data)

    def convex_description(self) -> ConvexDescription:
        return convex.description(self)

    # --- non-convex part -------------------------------------------------------------------
    def equalities(self, z: np.ndarray) -> Evaluation:
        parts = [self._dynamics(z)] if self.layout.free_time else []
        if self.rod_terms:
            p = self.unpack(z)["p"]
            parts += [Evaluation(*t.evaluate(p)) for t in self.rod_terms]
        return stack_evaluations(parts)

    def inequalities(self, z: np.ndarray) -> Evaluation:
        if not self.inequality_terms:
            return Evaluation.empty()
        x = self.unpack(z)
        return stack_evaluations(
            [
                Evaluation(*(t.evaluate_states(x) if isinstance(t, RodMidLength) else t.evaluate(x["p"])))
                for t in self.inequality_terms
            ]
        )

    def _dynamics(self, z: np.ndarray) -> Evaluation:
        x = self.unpack(z)
        return dynamics.evaluate(self, dynamics.Intervals(x["p"], x["v"], x["a"], x["dt"]))

    # --- algorithm hints -------------------------------------------------------------------
    def feasibility_tolerances(self) -> tuple:
        """Per-row tolerances in scaled units: half of the SI tolerances of the spec, divided
        by each row's scale (dynamics: L and As*T_ref; rods, keep-outs, separation: L)."""
        spec, half = self.spec, 0.5
        eq = []
        if self.layout.free_time:
            eq.append(
                dynamics.row_tolerances(
                    self, spec.defect_tolerance_m, spec.defect_tolerance_mps, self.K * (self.N - 1)
                )
            )
        eq += [np.full(t.n_rows, spec.rod_tolerance_rel * t.rod.length / self.L) for t in self.rod_terms]
        eq_tol = half * (np.concatenate(eq) if eq else np.zeros(0))
        # a rod's mid-interval band is itself half what the verifier allows: its edge is met
        # to a tenth of the band, not to the clearance's micrometres
        in_tol = [
            np.full(
                t.n_rows,
                (
                    RodMidLength.EDGE_TOLERANCE * t.band * t.rod.length
                    if isinstance(t, RodMidLength)
                    else half * spec.clearance_tolerance_m
                )
                / self.L,
            )
            for t in self.inequality_terms
        ]
        return eq_tol, (np.concatenate(in_tol) if in_tol else np.zeros(0))

    def trust_groups(self) -> list[TrustGroup]:
        lay = self.layout
        thrust = np.concatenate([lay.block(k, "a") for k in range(self.K)])
        groups = [TrustGroup("thrust", thrust, 1.0)]
        if lay.free_time:
            groups.append(TrustGroup("time", np.array([[lay.dt_index]]), self.spec.time_trust_factor))
        if self.spec.state_trust_factor > 0:
            state = np.concatenate([lay.block(k, w) for k in range(self.K) for w in ("p", "v")])
            groups.append(TrustGroup("state", state, self.spec.state_trust_factor))
        return groups

    def initial_guess(self) -> np.ndarray:
        """Straight lines at T_guess, bent to break the symmetries SCvx cannot break itself
        (see :mod:`companion.scvx.problems.guess`)."""
        return guess.initial_guess(self)

    def _rigid_clusters(self) -> list[list[int]]:
        return guess.rigid_clusters(self.spec)
