"""PX4's offboard setpoint acceptance: which SET_POSITION_TARGET_LOCAL_NED fields are taken, in
which frames, and the failsafe setpoint flown in place of one PositionControl would reject."""

from companion.mavlink.setpoint import MAV_FRAME_BODY_NED, MAV_FRAME_LOCAL_NED

from ..controller import PX4_FAILSAFE_SETPOINT, Setpoint, px4_setpoint_valid
from ..targets import RawTarget
from ..vec3 import NAN_VEC, Vec, any_finite, body_to_ned, rotate_yaw
from ..wire import f32
from .modes import Px4Modes


def _f32_vec(v: Vec) -> Vec:
    return (f32(v[0]), f32(v[1]), f32(v[2]))


class Px4Setpoints(Px4Modes):
    """PX4's mode machine plus its offboard setpoint handling."""

    def handle_position_target(self, target: RawTarget, frame: int) -> None:
        """mavlink_receiver.cpp handle_message_set_position_target_local_ned: the fields the
        type_mask uses are copied verbatim (NaN = not controlled; +-inf is left to
        PositionControl, see :meth:`control_setpoint`)."""
        position, velocity, acceleration = target.position, target.velocity, target.acceleration
        if frame == MAV_FRAME_BODY_NED:
            # Velocity rotated by yaw, acceleration by the attitude, position not supported
            # in this frame. PX4 tests "type_mask & (VX|VY|VZ _IGNORE)", so a vector with
            # any ignored axis is dropped as a whole. PX4 rotates in float32: a component
            # beyond its range becomes +-inf there (f32), not a larger finite number.
            s = self.body.state
            position = NAN_VEC
            velocity = NAN_VEC if target.vel_ignored else _f32_vec(rotate_yaw(velocity, s.yaw))
            acceleration = (
                NAN_VEC if target.acc_ignored else _f32_vec(body_to_ned(acceleration, s.roll, s.pitch, s.yaw))
            )
        elif frame != MAV_FRAME_LOCAL_NED:
            return  # PX4: "coordinate frame unsupported"
        has_pos, has_vel = any_finite(position), any_finite(velocity)
        has_acc = any_finite(acceleration)
        if target.force and has_acc:
            return  # PX4: "force not supported" (only when the acceleration is used)
        if not (has_pos or has_vel or has_acc):
            return  # PX4: "invalid, missing position, velocity or acceleration"
        self.stream.received(self.t, has_pos, has_vel)
        ext = self.external
        ext.setpoint = Setpoint(
            position=position,
            velocity=velocity,
            acceleration=acceleration,
            yaw=target.yaw,
            yaw_rate=target.yaw_rate,
        )
        ext.received_at = self.t
        ext.has_position = has_pos

    def control_setpoint(self, sp: Setpoint) -> Setpoint:
        """mc_pos_control: ``if (!_control.update(dt))`` fly generateFailsafeSetpoint (stop
        and wait, MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP/DN) -- MulticopterPositionControl.cpp.
        PX4 prints "invalid setpoints" on its console (no MAVLink message), only when armed;
        the simulator logs the start of each such episode."""
        if px4_setpoint_valid(sp):
            self._invalid_setpoint = False
            return sp
        if self.armed and not self._invalid_setpoint:
            self._invalid_setpoint = True
            self._log("invalid setpoints -- Failsafe: stop and wait")
        return PX4_FAILSAFE_SETPOINT
