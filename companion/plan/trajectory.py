"""A planned trajectory of one vehicle and its exact evaluation at any time t.

Node convention (the planner's discretisation, exact for it): nodes i = 0..N-1 at times t[i];
``thrust_accel[i]`` (i >= 1) is the specific thrust *held constant over [t[i-1], t[i]]*
(zero-order hold), and ``thrust_accel[0] == thrust_accel[1]``. Between nodes the motion is the
exact solution of p'' = a + g:

    p(t) = p[i-1] + v[i-1]*s + (a[i] + g)*s^2/2,   v(t) = v[i-1] + (a[i] + g)*s,   s = t - t[i-1]

Sampling is the one interpolation used everywhere (dense verification, plots, the setpoint
stream), so what is checked is what is flown. Frame NED, SI units, g = [0, 0, +9.80665].
The kinematic acceleration (the MAVLink acceleration setpoint) is ``thrust_accel + g``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from companion.mission.frames import mission_to_vehicle_ned, mission_to_vehicle_rotation
from companion.scvx.problems.trajectory import G_NED


@dataclass(frozen=True)
class Sample:
    t: np.ndarray  # (M,)
    position: np.ndarray  # (M, 3)
    velocity: np.ndarray  # (M, 3)
    thrust_accel: np.ndarray  # (M, 3), specific thrust a
    accel_setpoint: np.ndarray  # (M, 3), kinematic acceleration a + g


@dataclass(frozen=True)
class VehicleTrajectory:
    name: str
    t: np.ndarray  # (N,)
    position: np.ndarray  # (N, 3)
    velocity: np.ndarray  # (N, 3)
    thrust_accel: np.ndarray  # (N, 3)

    @property
    def final_time(self) -> float:
        return float(self.t[-1])

    @property
    def accel_setpoint(self) -> np.ndarray:
        return self.thrust_accel + G_NED

    @cached_property
    def _intervals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """position_at's tables, computed once: the interior node times (where an interval
        ends), each interval's start time, and per interval (start position, start velocity,
        kinematic acceleration ``thrust_accel + g``) stacked, shape (N - 1, 3, 3)."""
        coefficients = np.stack(
            (self.position[:-1], self.velocity[:-1], self.thrust_accel[1:] + G_NED), axis=1
        )
        return self.t[1:-1], self.t[:-1], coefficients

    def position_at(self, times) -> np.ndarray:
        """Positions (M, 3) at the given times: exactly ``sample(times).position`` (the same
        arithmetic), without the rest of the state. The dense checks call this seven times per
        constraint (the sampled grid, then each of continuous_minimum's ZOOM_STEPS), on small
        arrays, so it is written for few numpy calls: one search over the interior node times
        gives the interval, one gather its coefficients (the rod pair's plan makes 80 calls)."""
        t = np.asarray(times, dtype=float).reshape(-1)
        first, last = self.t[0], self.t[-1]
        t = np.minimum(np.maximum(t, first), last)
        if last <= first:
            return np.tile(self.position[0], (t.size, 1))
        interior, starts, coefficients = self._intervals
        j = np.searchsorted(interior, t, side="right")  # interval j spans t[j]..t[j+1]
        s = (t - starts[j])[:, None]
        c = coefficients[j]
        return c[:, 0] + c[:, 1] * s + c[:, 2] * s * s / 2

    def sample(self, times) -> Sample:
        """Exact state at the given times; outside [0, final_time] the vehicle HOLDS the end
        it is nearer: its boundary position and velocity, hover thrust (a = -g, kinematic
        acceleration 0). A hold must not carry the first or last interval's acceleration: a
        setpoint stream before the start or after the end would feed it forward for ever."""
        asked = np.atleast_1d(np.asarray(times, dtype=float))
        outside = (asked < self.t[0]) | (asked > self.t[-1])
        t = np.clip(asked, self.t[0], self.t[-1])
        if self.t[-1] <= self.t[0]:  # zero-duration plan: the vehicle holds its start
            n = t.size
            return Sample(
                t,
                np.tile(self.position[0], (n, 1)),
                np.tile(self.velocity[0], (n, 1)),
                np.tile(-G_NED, (n, 1)),
                np.zeros((n, 3)),
            )
        # interval index i in 1..N-1 with t[i-1] <= t <= t[i]
        i = np.clip(np.searchsorted(self.t, t, side="right"), 1, self.t.size - 1)
        s = (t - self.t[i - 1])[:, None]
        a = self.thrust_accel[i]
        acc = a + G_NED
        p = self.position[i - 1] + self.velocity[i - 1] * s + acc * s * s / 2
        v = self.velocity[i - 1] + acc * s
        if outside.any():
            a, acc = a.copy(), acc.copy()
            a[outside], acc[outside] = -G_NED, 0.0
        return Sample(t, p, v, a, acc)


def dense_times(
    trajectories: Iterable[VehicleTrajectory], rate_hz: float, per_interval: int = 0
) -> np.ndarray:
    """A grid at rate_hz over the longest plan, plus every node time and the end (never empty);
    with ``per_interval`` > 0 also that many points inside every interval of every plan (a
    grid that resolves short intervals however short the plan)."""
    tracks = list(trajectories)
    horizon = max(tr.final_time for tr in tracks)
    grid = np.arange(0.0, horizon, 1.0 / rate_hz)
    parts: list[npt.ArrayLike] = [grid, [horizon], *[tr.t for tr in tracks]]
    if per_interval > 0:
        frac = np.arange(1, per_interval + 1) / (per_interval + 1)
        parts += [(tr.t[:-1, None] + np.diff(tr.t)[:, None] * frac).ravel() for tr in tracks]
    return np.unique(np.concatenate(parts))


def in_vehicle_frame(trajectory: VehicleTrajectory, mission_origin, vehicle_origin) -> VehicleTrajectory:
    """The same flight in a vehicle's local NED frame (origin: its GPS_GLOBAL_ORIGIN).

    Positions map exactly through ECEF (:func:`companion.mission.frames.mission_to_vehicle_ned`);
    velocities and the KINEMATIC acceleration ``a + g`` rotate with the tangent planes. The
    specific thrust is stored as ``R (a + g) - g`` so that :meth:`VehicleTrajectory.sample` of
    the result is exactly the rotated, shifted sample of the original (the motion between
    nodes is affine in the kinematic acceleration).
    """
    rotation = mission_to_vehicle_rotation(mission_origin, vehicle_origin)
    return VehicleTrajectory(
        trajectory.name,
        trajectory.t.copy(),
        mission_to_vehicle_ned(trajectory.position, mission_origin, vehicle_origin),
        trajectory.velocity @ rotation.T,
        (trajectory.thrust_accel + G_NED) @ rotation.T - G_NED,
    )
