"""Fault monitors: pure checks of one vehicle's telemetry against what the executor expects.

Each returns the reason for a fault as text, or None. The executor calls them every tick and
decides what to do (every vehicle of the mission holds, then lands).
"""

from __future__ import annotations

import numpy as np


def link_lost(now: float, last_message: float, timeout_s: float) -> str | None:
    """No message at all for longer than the timeout (telemetry streams at >= 30 Hz, so this
    reacts much faster than waiting for 1 Hz heartbeats)."""
    silence = now - last_message
    if silence > timeout_s:
        return f"link lost: no message for {silence:.2f} s (limit {timeout_s:g} s)"
    return None


def mode_changed(current_name: str, expected_name: str, current: int, expected: int) -> str | None:
    """The autopilot left the mode the daemon put it in: a pilot (or its own failsafe) took over."""
    if current != expected:
        return f"mode changed to {current_name} (expected {expected_name}): pilot or autopilot took over"
    return None


def tracking_distance(position: np.ndarray, setpoints: np.ndarray) -> float:
    """Distance from the reported position to the nearest of the recent setpoint positions
    (rows of ``setpoints``): a report that lags the stream by the link's round trip is judged
    against the setpoint it answers, so latency alone is not a tracking error."""
    return float(np.min(np.linalg.norm(np.atleast_2d(setpoints) - position, axis=1)))


def tracking_error(position: np.ndarray | None, setpoints: np.ndarray, limit_m: float) -> str | None:
    if position is None:
        return None
    error = tracking_distance(position, setpoints)
    if error > limit_m:
        return f"tracking error {error:.2f} m exceeds {limit_m:g} m"
    return None


#: GPS_GLOBAL_ORIGIN carries degE7 and mm: a change beyond those is a real move of the frame.
ORIGIN_TOLERANCE_DEG = 2e-7
ORIGIN_TOLERANCE_M = 0.01


def origin_moved(anchored, current) -> str | None:
    """The vehicle's local NED origin (GPS_GLOBAL_ORIGIN) moved since the plan was anchored on
    it (an estimator reset, or an origin set by someone else): the local frame changed under
    the plan. ``anchored`` is a GeoPoint or None, ``current`` a (lat, lon, alt) tuple or None."""
    if anchored is None or current is None:
        return None
    lat, lon, alt = current
    if (
        abs(lat - anchored.lat) > ORIGIN_TOLERANCE_DEG
        or abs(lon - anchored.lon) > ORIGIN_TOLERANCE_DEG
        or abs(alt - anchored.alt) > ORIGIN_TOLERANCE_M
    ):
        return (
            f"local origin moved from ({anchored.lat:.7f}, {anchored.lon:.7f}, {anchored.alt:.2f}) "
            f"to ({lat:.7f}, {lon:.7f}, {alt:.2f})"
        )
    return None
