"""The mission, as typed data. Produced by :mod:`companion.mission.load`; consumed by the planner.

All quantities SI, positions in the mission frame: NED metres from ``origin``.
These dataclasses carry already-validated values: the loader is the only place that checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.constants import GRAVITY, GeoPoint  # noqa: F401 - re-exported: their one home
from companion.scvx.settings import ScvxSettings  # re-exported: the mission's `planner.scvx` block

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Limits:
    max_speed: float  # m/s, bound on |v|
    max_thrust_accel: float  # m/s^2, bound on |a| (specific thrust); always > GRAVITY
    #: deg, bound on the thrust's angle from vertical (the autopilot's own tilt limit: PX4
    #: MPC_TILTMAX_AIR, ArduPilot ANGLE_MAX); None = no bound (the seed's model).
    max_tilt_deg: float | None = None


@dataclass(frozen=True)
class BoundaryState:
    position: Vec3  # NED m
    velocity: Vec3 = (0.0, 0.0, 0.0)  # NED m/s


@dataclass(frozen=True)
class PlannerSettings:
    final_time: float | None = None  # None = free final time (minimum time); else seconds
    nodes: int = 40
    time_guess: float | None = None  # s; None = computed from the mission
    scvx: ScvxSettings = field(default_factory=ScvxSettings)


@dataclass(frozen=True)
class Vehicle:
    name: str
    start: BoundaryState
    goal: BoundaryState
    limits: Limits


@dataclass(frozen=True)
class Link:
    """A rigid rod: |p_a - p_b| = length at every node; |z_a - z_b| <= length*sin(max_slope)."""

    between: tuple[str, str]
    length: float  # m
    max_slope_deg: float | None = None  # None = no slope bound

    @property
    def max_height_difference(self) -> float | None:
        """The largest |z_a - z_b| the slope bound allows, m (None: no bound)."""
        if self.max_slope_deg is None:
            return None
        return self.length * math.sin(math.radians(self.max_slope_deg))


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder obstacle: horizontal centre (north, east), radius, safety margin.

    ``z_range`` (down-positive, metres, (z_min, z_max)) limits its vertical extent; None means
    it is infinitely tall. Vehicles and rods must keep a horizontal distance of at least
    radius + margin from the axis wherever they are inside the vertical extent.
    """

    center: tuple[float, float]
    radius: float
    margin: float = 0.0
    z_range: tuple[float, float] | None = None

    @property
    def keep_out(self) -> float:
        return self.radius + self.margin


@dataclass(frozen=True)
class Mission:
    name: str
    origin: GeoPoint
    planner: PlannerSettings
    vehicles: tuple[Vehicle, ...]
    links: tuple[Link, ...] = ()
    obstacles: tuple[Cylinder, ...] = ()
    separation: float | None = None  # m; None = no separation constraint
    source: str | None = None  # the file it was read from, for messages

    def separated_pairs(self) -> list[tuple[str, str]]:
        """The pairs the separation applies to: every two vehicles not joined by a rod (none
        without a separation)."""
        if self.separation is None:
            return []
        linked = {frozenset(link.between) for link in self.links}
        names = [v.name for v in self.vehicles]
        return [
            (a, b) for i, a in enumerate(names) for b in names[i + 1 :] if frozenset((a, b)) not in linked
        ]

    def vehicle(self, name: str) -> Vehicle:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(name)
