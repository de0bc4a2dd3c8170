"""Tiny 3-vector helpers on tuples of floats.

The physics and control loops run 250 times a second for every vehicle; for 3-vectors,
plain Python floats are several times faster than NumPy arrays (whose per-call overhead
dominates at this size), which is what lets ten vehicles share one core.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float, float]
NAN = math.nan
NAN_VEC: Vec = (NAN, NAN, NAN)
ZERO: Vec = (0.0, 0.0, 0.0)


def vec(v: Sequence[float]) -> Vec:
    return (float(v[0]), float(v[1]), float(v[2]))


def add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Vec, k: float) -> Vec:
    return (a[0] * k, a[1] * k, a[2] * k)


def norm(a: Vec) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def dist(a: Vec, b: Vec) -> float:
    return norm(sub(a, b))


def finite(a: Vec) -> bool:
    return math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])


def any_finite(a: Vec) -> bool:
    return math.isfinite(a[0]) or math.isfinite(a[1]) or math.isfinite(a[2])


def nan_to(a: Vec, fallback: Vec) -> Vec:
    """Replace NaN components of ``a`` with those of ``fallback``."""
    return tuple(x if x == x else f for x, f in zip(a, fallback))  # type: ignore[return-value]  # tuple() over 3 components: mypy sees tuple[float, ...]


def rotate_yaw(a: Vec, yaw: float) -> Vec:
    """Rotate the horizontal part of ``a`` by ``yaw`` (body-aligned -> NED, z unchanged)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * a[0] - s * a[1], s * a[0] + c * a[1], a[2])


def body_to_ned(a: Vec, roll: float, pitch: float, yaw: float) -> Vec:
    """Rotate body FRD ``a`` into NED with the ZYX Euler angles (R = Rz Ry Rx)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    x, y, z = a
    return (
        cy * cp * x + (cy * sp * sr - sy * cr) * y + (cy * sp * cr + sy * sr) * z,
        sy * cp * x + (sy * sp * sr + cy * cr) * y + (sy * sp * cr - cy * sr) * z,
        -sp * x + cp * sr * y + cp * cr * z,
    )
