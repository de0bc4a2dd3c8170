"""ArduCopter's GUIDED target acceptance (handle_message_set_position_target_local_ned): which
fields and frames are taken, and the stop-and-hold for a target Copter refuses."""

from __future__ import annotations

import math

from companion.mavlink.modes import CopterMode
from companion.mavlink.setpoint import MAV_FRAME_LOCAL_NED

from ..behaviours import Estimate, ShapedPosition
from ..controller import Setpoint
from ..targets import RawTarget
from ..vec3 import NAN_VEC, ZERO, Vec, add, finite, rotate_yaw
from .guided import _BODY_FRAMES, _TARGET_FRAMES, _f32_vec, _Guided, _sane
from .modes import ArduPilotModes

C = CopterMode


class ArduPilotSetpoints(ArduPilotModes):
    """ArduCopter's mode machine plus its GUIDED target handling."""

    # ------------------------------------------------------------------ guided targets
    def handle_position_target(self, target: RawTarget, frame: int) -> None:
        """GCS_Mavlink.cpp handle_message_set_position_target_local_ned (Copter 4.6 / 4.7).

        The type_mask is read per group -- one ignore bit among X/Y/Z ignores the position,
        likewise velocity and acceleration (MAVLINK_SET_POS_TYPE_MASK_*_IGNORE) -- and the
        groups used must be one of position, velocity (+ acceleration), position + velocity
        (+ acceleration) or acceleration. Anything else, an unsupported frame, FORCE_SET
        with the acceleration used, or a velocity with a NaN or a component above 1000 m/s
        (sane_vel_or_acc_vector) calls ``mode_guided.init(true)``: the vehicle stops (zero
        velocity and acceleration target) and holds. ArduPilot takes a NaN / infinite
        position or acceleration as it comes; the simulator stops on those too rather than
        fly them. Body frames are rotated by the yaw in float32, offsets added to the
        current position.
        """
        if self.mode != C.GUIDED or not self.armed or self.landed:
            return  # ArduPilot ignores targets until airborne in GUIDED
        # A target during the takeoff climb supersedes the takeoff (ArduPilot switches the
        # GUIDED sub-mode at once; DroneKit's docs warn about exactly this).
        fields = self._target_fields(target, frame)
        if isinstance(fields, str):
            return self._guided_stop(fields)
        pos, vel, acc, est = fields
        yaw = target.yaw if math.isfinite(target.yaw) else math.nan
        yaw_rate = target.yaw_rate if math.isfinite(target.yaw_rate) else math.nan
        has_pos, has_vel, has_acc = (not target.pos_ignored, not target.vel_ignored, not target.acc_ignored)
        if has_pos and not has_vel and not has_acc:
            return self._position_target(pos, yaw, yaw_rate, est)
        if not (has_vel or (has_acc and not has_pos)):
            # position + acceleration without velocity, or nothing at all
            return self._guided_stop("no valid combination of position, velocity, acceleration")
        self._set_external(pos, vel, acc, yaw, yaw_rate)
        if not isinstance(self.behaviour, _Guided):
            self.behaviour = _Guided(self, self.external)

    def _target_fields(self, target: RawTarget, frame: int) -> tuple[Vec, Vec, Vec, Estimate] | str:
        """The target's position, velocity and acceleration in local NED (NaN where ignored)
        with the estimate they were made relative to, or why GUIDED must stop instead."""
        if frame not in _TARGET_FRAMES:
            return "coordinate frame unsupported"
        if target.force and not target.acc_ignored:
            return "force inputs are not supported"
        est = self.estimate()
        body = frame in _BODY_FRAMES
        pos = vel = acc = NAN_VEC
        if not target.pos_ignored:
            pos = target.position
            if body:
                pos = _f32_vec(rotate_yaw(pos, est.yaw))
            if frame != MAV_FRAME_LOCAL_NED:
                pos = _f32_vec(add(pos, est.position))
            if not finite(pos):
                return "position not finite"
        if not target.vel_ignored:
            vel = target.velocity
            if not _sane(vel):
                return "velocity NaN or above 1000 m/s"
            if body:
                vel = rotate_yaw(vel, est.yaw)
        if not target.acc_ignored:
            acc = target.acceleration
            if body:
                acc = _f32_vec(rotate_yaw(acc, est.yaw))
            if not finite(acc):
                return "acceleration not finite"
        return pos, vel, acc, est

    def _position_target(self, pos: Vec, yaw: float, yaw_rate: float, est: Estimate) -> None:
        """Position-only target: AC_PosControl::input_pos_xyz shapes the move at WPNAV
        speeds from the controller's current kinematic state; a re-sent target only moves
        the goal (mode_guided.cpp set_destination -> pos_control_run)."""
        self._set_external(pos, NAN_VEC, NAN_VEC, yaw, yaw_rate)
        self.external.received_at = math.inf  # position targets do not time out
        yaw = yaw if math.isfinite(yaw) else est.yaw
        if isinstance(self.behaviour, ShapedPosition):
            self.behaviour.retarget(pos, yaw)
        else:
            start = self.setpoint.position if finite(self.setpoint.position) else est.position
            start_vel = self.setpoint.velocity if finite(self.setpoint.velocity) else est.velocity
            self.behaviour = ShapedPosition(start, start_vel, pos, yaw, self._xy_limits(), self._z_limits())

    def _set_external(self, pos: Vec, vel: Vec, acc: Vec, yaw: float, yaw_rate: float) -> None:
        ext = self.external
        ext.setpoint = Setpoint(position=pos, velocity=vel, acceleration=acc, yaw=yaw, yaw_rate=yaw_rate)
        ext.received_at = self.t
        ext.has_position = finite(pos)

    def _guided_stop(self, why: str) -> None:
        """``copter.mode_guided.init(true)``: velaccel control with zero velocity and
        acceleration targets -- brake and hold (mode_guided.cpp init / hold_position)."""
        if not self._guided_stop_logged:
            self._guided_stop_logged = True
            self._log(f"guided target refused ({why}): stopping")
        self._set_external(NAN_VEC, ZERO, ZERO, math.nan, math.nan)
        if not isinstance(self.behaviour, _Guided):
            self.behaviour = _Guided(self, self.external)
