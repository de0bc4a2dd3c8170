"""SET_POSITION_TARGET_LOCAL_NED as the autopilots receive it, before they judge it.

Reading every non-finite field as "ignored" would be the right reading for a sender but
hides what the autopilots react to: PX4 copies the fields the type_mask uses verbatim --
NaN, +-inf and all -- into its trajectory setpoint (mavlink_receiver.cpp
handle_message_set_position_target_local_ned) and lets PositionControl judge them, and
ArduPilot Copter tests the type_mask per *group* (``MAVLINK_SET_POS_TYPE_MASK_POS_IGNORE``
is the X|Y|Z bits: one ignored axis ignores the whole position) and refuses a NaN or
over-1000 velocity (GCS_Mavlink.cpp handle_message_set_position_target_local_ned,
sane_vel_or_acc_vector). :class:`RawTarget` keeps what those rules need.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.mavlink.setpoint import PositionTargetTypeMask as M

from .vec3 import NAN, Vec

_POS = M.X_IGNORE | M.Y_IGNORE | M.Z_IGNORE
_VEL = M.VX_IGNORE | M.VY_IGNORE | M.VZ_IGNORE
_ACC = M.AX_IGNORE | M.AY_IGNORE | M.AZ_IGNORE


@dataclass(frozen=True)
class RawTarget:
    """The fields of a SET_POSITION_TARGET_LOCAL_NED: NaN where the type_mask ignores a
    field, the received value (possibly NaN or +-inf) where it uses it."""

    position: Vec
    velocity: Vec
    acceleration: Vec
    yaw: float
    yaw_rate: float
    mask: int

    # ArduPilot's group tests: any ignore bit of a group ignores the group.
    @property
    def pos_ignored(self) -> bool:
        return bool(self.mask & _POS)

    @property
    def vel_ignored(self) -> bool:
        return bool(self.mask & _VEL)

    @property
    def acc_ignored(self) -> bool:
        return bool(self.mask & _ACC)

    @property
    def force(self) -> bool:
        return bool(self.mask & M.FORCE_SET)


def _field(value: float, mask: int, bit: int) -> float:
    return NAN if mask & bit else float(value)


def raw_position_target(msg) -> RawTarget:
    """Decode SET_POSITION_TARGET_LOCAL_NED keeping non-finite values of used fields."""
    m = int(msg.type_mask)
    return RawTarget(
        position=(_field(msg.x, m, M.X_IGNORE), _field(msg.y, m, M.Y_IGNORE), _field(msg.z, m, M.Z_IGNORE)),
        velocity=(
            _field(msg.vx, m, M.VX_IGNORE),
            _field(msg.vy, m, M.VY_IGNORE),
            _field(msg.vz, m, M.VZ_IGNORE),
        ),
        acceleration=(
            _field(msg.afx, m, M.AX_IGNORE),
            _field(msg.afy, m, M.AY_IGNORE),
            _field(msg.afz, m, M.AZ_IGNORE),
        ),
        yaw=_field(msg.yaw, m, M.YAW_IGNORE),
        yaw_rate=_field(msg.yaw_rate, m, M.YAW_RATE_IGNORE),
        mask=m,
    )
