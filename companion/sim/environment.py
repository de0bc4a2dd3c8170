"""Wind and navigation-estimate noise.

Both are first-order Gauss-Markov processes: ``x' = -x / tau + sigma * sqrt(2 / tau) * n(t)``
with unit white noise ``n``, whose stationary standard deviation is ``sigma``. For wind
this gives gusts with a correlation time ``gust_tau``; for the estimate it gives the slowly
wandering error of a GPS/EKF solution rather than white jumps a real estimator never shows.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass

from .vec3 import ZERO, Vec


@dataclass(frozen=True)
class WindSpec:
    mean: Sequence[float] = (0.0, 0.0, 0.0)  # NED m/s (the velocity of the air, "blowing to")
    gust_std: float = 0.0  # m/s, per axis (vertical gusts get a third of it)
    gust_tau: float = 2.0  # s


@dataclass(frozen=True)
class NoiseSpec:
    position_std: float = 0.0  # m, per axis
    velocity_std: float = 0.0  # m/s, per axis
    position_tau: float = 1.0  # s
    velocity_tau: float = 0.2  # s


class GaussMarkov:
    """3-vector first-order Gauss-Markov process (exact discretisation)."""

    def __init__(self, std: Sequence[float], tau: float, rng: random.Random) -> None:
        self.std: list[float] = [float(s) for s in std]
        self.tau = float(tau)
        self._rng = rng
        self.active = any(s > 0.0 for s in self.std)
        # Start in the stationary distribution.
        self.value: Vec = tuple(s * rng.gauss(0.0, 1.0) for s in self.std) if self.active else ZERO  # type: ignore[assignment]  # tuple() over 3 components: mypy sees tuple[float, ...]
        self._dt = -1.0
        self._phi = self._q = 0.0

    def step(self, dt: float) -> Vec:
        if self.active:
            if dt != self._dt:
                self._dt = dt
                self._phi = math.exp(-dt / self.tau)
                self._q = math.sqrt(max(0.0, 1.0 - self._phi * self._phi))
            g = self._rng.gauss
            phi, q = self._phi, self._q
            self.value = tuple(
                phi * v + q * s * g(0.0, 1.0)  # type: ignore[assignment]  # tuple() over 3 components: mypy sees tuple[float, ...]
                for v, s in zip(self.value, self.std)
            )
        return self.value


class Wind:
    def __init__(self, spec: WindSpec, rng: random.Random | None = None) -> None:
        self.mean: Vec = tuple(float(c) for c in spec.mean)  # type: ignore[assignment]  # tuple() over 3 components: mypy sees tuple[float, ...]
        g = spec.gust_std
        self._gust = GaussMarkov((g, g, g / 3.0), spec.gust_tau, rng or random.Random())
        self.value: Vec = self.mean

    def step(self, dt: float) -> Vec:
        if self._gust.active:
            gx, gy, gz = self._gust.step(dt)
            m = self.mean
            self.value = (m[0] + gx, m[1] + gy, m[2] + gz)
        return self.value


class NavNoise:
    """Error of the navigation solution the autopilot flies on and reports."""

    def __init__(self, spec: NoiseSpec, rng: random.Random | None = None) -> None:
        rng = rng or random.Random()
        p, v = spec.position_std, spec.velocity_std
        self._pos = GaussMarkov((p, p, p), spec.position_tau, rng)
        self._vel = GaussMarkov((v, v, v), spec.velocity_tau, rng)

    @property
    def active(self) -> bool:
        return self._pos.active or self._vel.active

    def step(self, dt: float) -> tuple[Vec, Vec]:
        return self._pos.step(dt), self._vel.step(dt)
