"""Fitting simulator numbers into MAVLink wire types, and checking inbound numbers.

The simulator computes in Python floats (IEEE double) and ints (unbounded); MAVLink fields
are float32 and fixed-width integers, and pymavlink raises (``struct.error`` /
``OverflowError``) when a value does not fit, which used to take the whole fleet down. The
autopilots run their arithmetic in float32, so a finite float32 that overflows when it is
rotated or integrated becomes +-inf there (and then NaN in PX4's PositionControl, which
rejects the setpoint); their C casts to integer fields truncate silently. Here:

* :func:`f32` rounds like a float32 store: beyond the float32 range a value becomes +-inf,
  so callers then treat it as the non-finite value the autopilot would see;
* :func:`sat_f32` saturates what the simulator itself integrates (ArduPilot's advancing
  guided target) so that it always stays a representable float32;
* :func:`clamp_int` saturates telemetry integers into their field (the last line of
  defence: inputs that could push a field out of range are refused where they arrive);
* :func:`lat_lon_ok`, :func:`message_id` validate command parameters before they are used.
"""

from __future__ import annotations

import math

#: Largest finite IEEE-754 binary32 (FLT_MAX).
F32_MAX = 3.4028234663852886e38

INT8 = (-0x80, 0x7F)
UINT8 = (0, 0xFF)
INT16 = (-0x8000, 0x7FFF)
UINT16 = (0, 0xFFFF)
INT32 = (-0x80000000, 0x7FFFFFFF)
UINT32 = (0, 0xFFFFFFFF)
#: MAVLink 2 message ids are 24 bits (MAVLink 1: 8 bits).
MSG_ID_MAX = (1 << 24) - 1


def f32(x: float) -> float:
    """``x`` as a float32 store would leave its range: overflow -> +-inf, NaN stays NaN.
    (The rounding to 24 bits of mantissa is irrelevant here and not done.)"""
    if x > F32_MAX:
        return math.inf
    if x < -F32_MAX:
        return -math.inf
    return x


def sat_f32(x: float) -> float:
    """``x`` saturated to the finite float32 range (NaN stays NaN)."""
    if x > F32_MAX:
        return F32_MAX
    if x < -F32_MAX:
        return -F32_MAX
    return x


def clamp_int(x: float, bounds: tuple[int, int]) -> int:
    """Round ``x`` and saturate it into an integer field; NaN -> 0."""
    lo, hi = bounds
    if x != x:
        return 0
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return int(round(x))


def lat_lon_ok(lat: float, lon: float) -> bool:
    """A WGS-84 position: finite, |lat| <= 90, |lon| <= 180 (ArduPilot's check_latlng)."""
    return math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0


def message_id(value: float, limit: int = MSG_ID_MAX) -> int | None:
    """The message id a command parameter names (rounded, as PX4's ``roundf``), or None when
    it names none: NaN, +-inf, negative, or above ``limit`` (MAVLink 2's 24 bits by default;
    MESSAGE_INTERVAL's uint16 when the id has to be echoed back)."""
    if value is None or not math.isfinite(value):
        return None
    msg_id = int(round(value))
    if msg_id < 0 or msg_id > limit:
        return None
    return msg_id
