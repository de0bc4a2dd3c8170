"""Simple setpoint sources besides the plan: holding a point, and a smooth straight move.

Each gives (position, velocity, kinematic acceleration) at a time, in one vehicle's local NED
frame, SI units. The straight move is the minimum-jerk quintic (Flash & Hogan): zero velocity
and acceleration at both ends, peak speed 1.875 * distance / duration at mid-way, peak
acceleration 5.774 * distance / duration^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

State = tuple[np.ndarray, np.ndarray, np.ndarray]  # position, velocity, kinematic acceleration

#: Peak speed of the min-jerk profile, in units of distance / duration.
MIN_JERK_PEAK_SPEED = 1.875
#: Peak |acceleration| of the min-jerk profile, in units of distance / duration^2.
MIN_JERK_PEAK_ACCEL = 5.7735
#: A move never takes less than this (a zero-length move is a hold, not a division by zero).
MIN_DURATION_S = 0.1


@dataclass(frozen=True)
class Hold:
    position: np.ndarray

    def at(self, t: float) -> State:
        return self.position.copy(), np.zeros(3), np.zeros(3)


@dataclass(frozen=True)
class StraightMove:
    """Minimum-jerk move from ``start`` to ``end`` over ``duration`` seconds; holds after."""

    start: np.ndarray
    end: np.ndarray
    duration: float

    @classmethod
    def with_peak_speed(cls, start, end, peak_speed: float, min_duration: float = 1.0) -> StraightMove:
        start, end = np.asarray(start, float), np.asarray(end, float)
        distance = float(np.linalg.norm(end - start))
        return cls(start, end, max(MIN_JERK_PEAK_SPEED * distance / peak_speed, min_duration, MIN_DURATION_S))

    def at(self, t: float) -> State:
        if t >= self.duration:  # arrived: exactly the end, at rest
            return self.end.copy(), np.zeros(3), np.zeros(3)
        tau = max(t / self.duration, 0.0)
        delta = self.end - self.start
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2 / self.duration
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / self.duration**2
        return self.start + s * delta, ds * delta, dds * delta
