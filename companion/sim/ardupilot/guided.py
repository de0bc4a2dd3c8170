"""GUIDED's target rules: the frames and sanity limits of SET_POSITION_TARGET_LOCAL_NED, and the
behaviour that flies a velocity / acceleration target with GUID_TIMEOUT."""

from __future__ import annotations

import math

from companion.mavlink.setpoint import (
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
)

from ..behaviours import Behaviour, Estimate, ExternalSetpoint
from ..controller import Setpoint
from ..vec3 import ZERO, Vec, nan_to
from ..vehicle import SimVehicle
from ..wire import f32, sat_f32


def _advance(x: Vec, rate: Vec, dt: float) -> Vec:
    """x + rate * dt on the axes where both are finite (the others are left as they are),
    saturated to the float32 range: a huge acceleration target integrated every loop must
    not grow the target past what POSITION_TARGET_LOCAL_NED (float32) can carry."""
    return tuple(
        sat_f32(a + r * dt) if a == a and r == r else a  # type: ignore[return-value]  # tuple() over 3 components: mypy sees tuple[float, ...]
        for a, r in zip(x, rate)
    )


#: GCS_MAVLINK_Copter::sane_vel_or_acc_vector: a velocity component above this (m/s) or NaN
#: makes the target invalid.
SANE_VELOCITY = 1000.0
_TARGET_FRAMES = (
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
)
_BODY_FRAMES = (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)


def _sane(v: Vec) -> bool:
    return all(c == c and abs(c) <= SANE_VELOCITY for c in v)


def _f32_vec(v: Vec) -> Vec:
    return (f32(v[0]), f32(v[1]), f32(v[2]))


class _Guided(Behaviour):
    """GUIDED with a pos / vel / acc target, with ArduPilot's GUID_TIMEOUT handling.

    As mode_guided.cpp, every loop between targets the position target is advanced by the
    velocity target and the velocity target by the acceleration target; after GUID_TIMEOUT
    velocity and acceleration are zeroed, so the vehicle holds the advanced position.
    """

    name = "guided"

    def __init__(self, vehicle: SimVehicle, external: ExternalSetpoint) -> None:
        self._v = vehicle
        self._ext = external
        self._stopped: Setpoint | None = None
        self._target_at = math.nan  # received_at of the target being advanced
        self._current: Setpoint = external.setpoint

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        ext = self._ext
        if ext.received_at != self._target_at:  # a new target: start from it
            self._target_at = ext.received_at
            self._current = ext.setpoint
        timeout = self._v.params["GUID_TIMEOUT"]
        sp = self._current
        if self._v.t - ext.received_at <= timeout:
            self._stopped = None
            out = sp
            self._current = Setpoint(
                position=_advance(sp.position, sp.velocity, dt),
                velocity=_advance(sp.velocity, sp.acceleration, dt),
                acceleration=sp.acceleration,
                yaw=sp.yaw,
                yaw_rate=sp.yaw_rate,
            )
            return out
        if ext.has_position:
            # Velocity / acceleration zeroed: hold the (advanced) position target.
            if self._stopped is None:
                self._stopped = Setpoint(
                    position=nan_to(sp.position, est.position), velocity=ZERO, yaw=sp.yaw
                )
            return self._stopped
        # No position in the target: brake to zero velocity, then hold where we stopped.
        if self._stopped is None:
            vx, vy, vz = est.velocity
            if vx * vx + vy * vy + vz * vz > 0.01:
                return Setpoint(velocity=ZERO, yaw=sp.yaw)
            self._stopped = Setpoint.hold(est.position, sp.yaw)
        return self._stopped
