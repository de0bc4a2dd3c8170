"""ArduPilot Copter flavor: Copter's modes, commands, refusals and GUIDED behaviour.

What a client sees (as with ArduCopter 4.6 / 4.7 SITL):

* On a new link only HEARTBEAT, STATUSTEXT (on events) and a TIMESYNC request every 10 s
  (GCS_Common.cpp update_receive) until the client asks for telemetry: Copter's SRn_*
  stream-rate defaults are 0 for every group on every port, SITL included
  (GCS_MAVLink_Parameters.cpp, APM_BUILD_COPTER_OR_HELI). REQUEST_DATA_STREAM turns on a
  group (GCS_MAVLink_Parameters.cpp's STREAM_*_msgs), SET_MESSAGE_INTERVAL one message;
  EXTENDED_SYS_STATE and POSITION_TARGET_LOCAL_NED are in no group (interval only).
  GLOBAL_POSITION_INT is sent even before the EKF has a position (zeros: send_global_
  position_int ignores get_location()'s result); LOCAL_POSITION_NED only once it has one.
* SET_MODE (11) is obeyed but not acknowledged (4.6+); DO_SET_MODE is.
* Mode changes are not checked while disarmed (mode.cpp set_mode: ignore_checks =
  !motors->armed()): GUIDED is accepted before the position estimate is ready, and arming
  then fails "Need Position Estimate".

* HEARTBEAT from component 1: autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, type QUADROTOR,
  custom_mode = the Copter mode number (STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9 ...).
  It boots in STABILIZE.
* Refusals are MAV_RESULT_FAILED (ArduPilot's answer when an arming check, a mode change or
  a takeoff is refused), with a "PreArm: ..." / "Mode change failed" STATUSTEXT.
* Takeoff: in GUIDED, armed and landed, MAV_CMD_NAV_TAKEOFF with param7 = height above home.
* GUIDED targets: SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
  BODY_OFFSET_NED: body frames are rotated by the current yaw, offset frames and BODY_NED
  positions are relative to the current position, as in Copter's GCS_Mavlink.cpp) with
  position, velocity, acceleration. A position-only target goes through the position
  controller's kinematic shaper (input_pos_xyz: WPNAV_SPEED / WPNAV_ACCEL / PSC_JERK_XY),
  which keeps its state when the target is re-sent; with velocity / acceleration the
  target is tracked directly
  (feed-forward). Between targets the position target is advanced by velocity * dt and the
  velocity target by acceleration * dt every loop (mode_guided.cpp). The type_mask is read
  per group (one ignored axis ignores the whole position / velocity / acceleration); a
  combination Copter cannot fly, an unsupported frame, FORCE_SET with the acceleration
  used, a NaN or over-1000 m/s velocity (and, here, any non-finite position or
  acceleration) make GUIDED stop and hold (``mode_guided.init(true)``).
* GUID_TIMEOUT (default 3 s): when no new target arrives for that long, the velocity and
  acceleration parts of the last target are zeroed: the vehicle stops at the (advanced)
  position target, or where it is if the target had no position; the mode stays GUIDED.
* Requesting the mode the vehicle is already in is accepted and changes nothing.
* Takeoff as takeoff.cpp auto_takeoff_run: spool-up, throttle slew, shaped climb; the
  climb is reported as MAV_LANDED_STATE_TAKEOFF, LAND's descent as LANDING.
* LAND disarms 3-3.5 s after touchdown (land detector, then spool-down); otherwise the
  vehicle disarms after DISARM_DELAY on the ground.

Layout, each class layer a subclass of the one before: :mod:`.config` (stream groups,
parameters, mode sets), :mod:`.guided` (GUIDED's target rules and behaviour), :mod:`.modes`
(mode machine and per-step logic), :mod:`.setpoints` (GUIDED target acceptance),
:mod:`.commands` (commands, arming checks, takeoff, stream requests), :mod:`.vehicle`
(:class:`ArduPilotVehicle`: identity, parameters, gains, streams).
"""

from .commands import ArduPilotCommands
from .config import (
    _GPS_MODES,
    _NOT_ARMABLE,
    _SIMULATED_MODES,
    AP_PARAMS,
    GROUP_RATES,
    I8,
    I16,
    I32,
    R32,
    STREAM_GROUPS,
    TIMESYNC_INTERVAL,
)
from .guided import _BODY_FRAMES, _TARGET_FRAMES, SANE_VELOCITY, _advance, _f32_vec, _Guided, _sane
from .modes import ArduPilotModes
from .setpoints import ArduPilotSetpoints
from .vehicle import ArduPilotVehicle

__all__ = [
    "AP_PARAMS",
    "GROUP_RATES",
    "I8",
    "I16",
    "I32",
    "R32",
    "SANE_VELOCITY",
    "STREAM_GROUPS",
    "TIMESYNC_INTERVAL",
    "ArduPilotCommands",
    "ArduPilotModes",
    "ArduPilotSetpoints",
    "ArduPilotVehicle",
    "_BODY_FRAMES",
    "_GPS_MODES",
    "_Guided",
    "_NOT_ARMABLE",
    "_SIMULATED_MODES",
    "_TARGET_FRAMES",
    "_advance",
    "_f32_vec",
    "_sane",
]
