"""Facts every layer shares, in one place: standard gravity and the WGS-84 point type.

This module imports nothing but the standard library, so every part of the package can use it
without depending on another: the planner (``companion.scvx``), the mission model, the daemon,
and the simulator (``companion.sim``, which may import nothing from scvx, plan or daemon, and
not ``companion.mission`` either, whose package pulls in ``companion.scvx``).
"""

from __future__ import annotations

from dataclasses import dataclass

#: Standard gravity, m/s^2 (CGPM 1901). In NED gravity points along +z (down): g = [0, 0, +GRAVITY].
GRAVITY = 9.80665


@dataclass(frozen=True)
class GeoPoint:
    """WGS-84 latitude/longitude in degrees, altitude AMSL in metres."""

    lat: float
    lon: float
    alt: float
