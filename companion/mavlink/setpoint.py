"""SET_POSITION_TARGET_LOCAL_NED: type_mask bits, and the guard on what the daemon sends.

Conventions (both the daemon that sends and the simulator that receives rely on them):

* Frame MAV_FRAME_LOCAL_NED: metres / m/s / m/s^2 in the vehicle's own local NED frame,
  whose origin is the vehicle's GPS_GLOBAL_ORIGIN (not a shared mission origin).
* ``afx, afy, afz`` is the KINEMATIC acceleration the vehicle should have (at hover it is
  0). The autopilot turns it into specific thrust ``a - g`` with g = [0, 0, +GRAVITY] (NED,
  :data:`companion.constants.GRAVITY`).
* A set bit in ``type_mask`` means "ignore this field". :class:`LocalSetpoint` marks an
  ignored field with NaN, which is also how PX4's trajectory_setpoint marks an uncontrolled
  axis; :func:`type_mask_for` gives its mask. (The simulator decodes what it receives with
  :func:`companion.sim.targets.raw_position_target`, which keeps what the autopilots see.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag, auto
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAV_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
MAV_FRAME_LOCAL_OFFSET_NED = mavlink2.MAV_FRAME_LOCAL_OFFSET_NED
MAV_FRAME_BODY_NED = mavlink2.MAV_FRAME_BODY_NED
MAV_FRAME_BODY_OFFSET_NED = mavlink2.MAV_FRAME_BODY_OFFSET_NED

NAN = float("nan")
Vec3 = tuple[float, float, float]

_PREFIX = "POSITION_TARGET_TYPEMASK_"
#: POSITION_TARGET_TYPEMASK (a set bit means the field is ignored), from pymavlink's generated
#: constants: X_IGNORE .. AZ_IGNORE, FORCE_SET (afx..afz are a force: PX4 and ArduPilot
#: multicopters ignore such setpoints), YAW_IGNORE, YAW_RATE_IGNORE.
if TYPE_CHECKING:
    # What the type checker sees: the members' names. The flag itself (values, order, any
    # further member) is built from pymavlink's constants below, which mypy cannot read.
    class PositionTargetTypeMask(IntFlag):
        AX_IGNORE = auto()
        AY_IGNORE = auto()
        AZ_IGNORE = auto()
        FORCE_SET = auto()
        VX_IGNORE = auto()
        VY_IGNORE = auto()
        VZ_IGNORE = auto()
        X_IGNORE = auto()
        YAW_IGNORE = auto()
        YAW_RATE_IGNORE = auto()
        Y_IGNORE = auto()
        Z_IGNORE = auto()

else:
    PositionTargetTypeMask = IntFlag(
        "PositionTargetTypeMask",
        {
            key[len(_PREFIX) :]: getattr(mavlink2, key)
            for key in dir(mavlink2)
            if key.startswith(_PREFIX) and key != _PREFIX + "ENUM_END"
        },
    )

M = PositionTargetTypeMask

#: Position, velocity and acceleration used, yaw used, yaw rate ignored.
MASK_POS_VEL_ACC = int(M.YAW_RATE_IGNORE)
#: What the daemon streams: position + velocity + acceleration used, yaw ignored and yaw
#: RATE used, sent as 0: both autopilots then hold their heading (PX4: yaw NaN -> current yaw,
#: PositionControl::update; ArduPilot: a yaw rate of 0, ModeGuided::set_yaw_state_rad). With
#: both ignored ArduPilot falls back to WP_YAW_BEHAVIOR and may turn to face the travel
#: direction. The planner does not plan heading.
MASK_TRAJECTORY = int(M.YAW_IGNORE)


@dataclass(frozen=True)
class LocalSetpoint:
    """A local-NED setpoint; NaN marks an axis / field that is not commanded."""

    position: Vec3 = (NAN, NAN, NAN)
    velocity: Vec3 = (NAN, NAN, NAN)
    acceleration: Vec3 = (NAN, NAN, NAN)  # kinematic, m/s^2 (0 at hover)
    yaw: float = NAN  # rad
    yaw_rate: float = NAN  # rad/s


def type_mask_for(sp: LocalSetpoint) -> int:
    """The type_mask that describes which fields of ``sp`` are finite (used)."""
    mask = 0
    bits = (
        (sp.position, (M.X_IGNORE, M.Y_IGNORE, M.Z_IGNORE)),
        (sp.velocity, (M.VX_IGNORE, M.VY_IGNORE, M.VZ_IGNORE)),
        (sp.acceleration, (M.AX_IGNORE, M.AY_IGNORE, M.AZ_IGNORE)),
    )
    for values, flags in bits:
        for value, flag in zip(values, flags):
            if not math.isfinite(value):
                mask |= flag
    if not math.isfinite(sp.yaw):
        mask |= M.YAW_IGNORE
    if not math.isfinite(sp.yaw_rate):
        mask |= M.YAW_RATE_IGNORE
    return int(mask)


# ---------------------------------------------------------------------------------------------
# The guard at the socket: what the daemon refuses to put on the wire.
# ---------------------------------------------------------------------------------------------

#: MAVLink carries float32; beyond this distance from the local origin, float32 positions are
#: coarser than a centimetre and nothing a quadcopter mission flies is that far out.
MAX_SETPOINT_DISTANCE_M = 1.0e5
#: Relative slack on the speed and thrust bounds: the plan meets them to ~1e-6 relative, and
#: the exact between-node sampling to the same; this absorbs float rounding, nothing more.
LIMIT_SLACK = 1.0e-3
#: The largest finite float32: SET_POSITION_TARGET_LOCAL_NED carries float32, and a larger
#: (finite) float64 would go on the wire as inf.
FLOAT32_MAX = 3.4028234663852886e38


@dataclass(frozen=True)
class SetpointLimits:
    """Bounds a setpoint must respect: those of the mission vehicle it is sent to.

    ``max_thrust_accel`` bounds the SPECIFIC thrust ``a = acceleration - g`` (NED, g along +z),
    which is what the planner bounds; ``gravity`` is g in m/s^2, passed in by the caller.
    """

    max_speed: float
    max_thrust_accel: float
    gravity: float
    max_distance: float = MAX_SETPOINT_DISTANCE_M


def setpoint_problem(position: Any, velocity: Any, acceleration: Any, limits: SetpointLimits) -> str | None:
    """Why this setpoint must not be sent (None if it may). ``acceleration`` is kinematic.

    Limits that are not finite, positive numbers refuse every setpoint: a NaN or infinite bound
    compares false with everything and would otherwise pass anything."""
    for name in ("max_speed", "max_thrust_accel", "gravity", "max_distance"):
        bound: Any = getattr(limits, name, None)  # whatever the caller passed: checked here
        try:
            number = float(bound)
        except (TypeError, ValueError):
            return f"limits.{name} {bound!r} is not a number"
        if not math.isfinite(number) or number < 0 or (number == 0 and name != "gravity"):
            return f"limits.{name} {bound!r} is not a finite positive number"
    values = []
    for label, vec in (("position", position), ("velocity", velocity), ("acceleration", acceleration)):
        try:
            comps = [float(c) for c in vec]
        except (TypeError, ValueError):
            return f"{label} is not a vector of numbers"
        if len(comps) != 3:
            return f"{label} has {len(comps)} components, not 3"
        if not all(math.isfinite(c) for c in comps):
            return f"{label} {comps} is not finite"
        if any(abs(c) > FLOAT32_MAX for c in comps):
            return f"{label} {comps} does not fit in float32"
        values.append(comps)
    p, v, acc = values
    if math.sqrt(sum(c * c for c in p)) > limits.max_distance:
        return f"position {p} is more than {limits.max_distance:g} m from the local origin"
    speed = math.sqrt(sum(c * c for c in v))
    if speed > limits.max_speed * (1 + LIMIT_SLACK):
        return f"speed {speed:.3f} m/s exceeds max_speed {limits.max_speed:g} m/s"
    thrust = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + (acc[2] - limits.gravity) ** 2)
    if thrust > limits.max_thrust_accel * (1 + LIMIT_SLACK):
        return (
            f"specific thrust |a - g| = {thrust:.3f} m/s^2 exceeds max_thrust_accel "
            f"{limits.max_thrust_accel:g} m/s^2"
        )
    return None
