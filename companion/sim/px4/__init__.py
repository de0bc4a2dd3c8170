"""PX4 flavor: PX4's modes, commands, refusals, failsafes and telemetry, on the wire.

What a client sees (as with PX4 v1.14/1.15 SITL, no RC connected):

* HEARTBEAT from component 1: autopilot MAV_AUTOPILOT_PX4, type QUADROTOR, base_mode with
  CUSTOM_MODE_ENABLED (+ SAFETY_ARMED when armed), custom_mode = main << 16 | sub << 24.
  It boots in AUTO.LOITER ("Hold").
* COMMAND_LONG / COMMAND_INT, answered with COMMAND_ACK: arm/disarm (400), takeoff (22),
  land (21), RTL (20), DO_SET_MODE (176), DO_REPOSITION (192), DO_SET_HOME (179),
  REQUEST_MESSAGE (512), SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510),
  REQUEST_AUTOPILOT_CAPABILITIES (520). Anything else is MAV_RESULT_UNSUPPORTED.
* Mode changes while disarmed are always accepted (UserModeIntention::change: "Always
  allow mode change while disarmed"); the mode's requirements are checked when arming.
  Armed, a mode that cannot run is refused.
* Refusals use MAV_RESULT_TEMPORARILY_REJECTED, as PX4's commander does (MAVSDK reports
  both DENIED and TEMPORARILY_REJECTED as COMMAND_DENIED), with a STATUSTEXT saying why:
  arming without a home position, arming or (armed) switching to OFFBOARD without a
  setpoint received within COM_OF_LOSS_T and a valid estimate (offboardCheck.cpp),
  disarming in the air without force, manual modes (no RC) when armed.
* Offboard: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with per-axis type_mask;
  position, velocity and (kinematic) acceleration are fed to the controller as PX4's
  trajectory setpoint (ignored fields are NaN = not controlled). MAV_FRAME_BODY_NED: velocity
  rotated by the current yaw, acceleration by the attitude, position ignored (as PX4's
  mavlink_receiver). FORCE_SET is refused only when the acceleration fields are used.
  Used fields are copied as received, NaN and inf included, as mavlink_receiver does; a
  setpoint PositionControl cannot fly (an axis without any setpoint, x without y, an
  infinite horizontal value: ``controller.px4_setpoint_valid``) makes mc_pos_control fly
  its failsafe setpoint instead -- stop and hold, velocity 0 within the MPC_* limits --
  for as long as it is the current setpoint. MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP/DN bound
  every velocity setpoint, whatever fields the setpoint carries; an acceleration
  setpoint is bounded only by MPC_TILTMAX_AIR and the thrust limits, as in PX4 (which
  does not apply MPC_ACC_* to offboard accelerations, PX4-Autopilot issues #18033, #18855).
* COMMAND_LONG / COMMAND_INT / PARAM_* must carry PX4's own system id (target_system 0 is
  ignored) except REQUEST_AUTOPILOT_CAPABILITIES / REQUEST_PROTOCOL_VERSION; SET_MODE is
  acknowledged with command 176 (PX4 turns it into DO_SET_MODE).
* Failsafe (armed only): in OFFBOARD, no setpoint for COM_OF_LOSS_T (default 1 s) ->
  COM_OBL_RC_ACT (default 0: POSCTL, which with centred sticks brakes and holds). POSCTL and
  ALTCTL need manual control (mode_requirements.cpp): without a pilot's RC
  (``VehicleSpec.manual_control``, off by default as in SITL without a joystick) they are
  refused when commanded, and actions 0-2 fall back to RTL (failsafe.cpp checkModeFallback),
  or to Land without a home.
* After disarming, the mode returns to the last commanded mode that does not prevent
  arming (UserModeIntention::onDisarm): a vehicle that landed in AUTO.LAND after a
  takeoff is back in AUTO.LOITER.
* Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT when armed but never took off
  (each only when > 0; 0 or less disables it).

Layout: :mod:`.config` (rates, parameters, constants), :mod:`.offboard` (the offboard signal and
behaviour), :mod:`.modes` (mode machine and per-step logic), :mod:`.setpoints` (offboard
setpoint acceptance), :mod:`.commands` (commands and arming checks), :mod:`.vehicle`
(:class:`Px4Vehicle`: identity, parameters, gains, streams), each layer a subclass of the one
before.
"""

from .commands import Px4Commands
from .config import (
    _MANUAL_MAIN_MODES,
    I32,
    MAX_ALT,
    NORMAL_RATES,
    OBL_ALTITUDE,
    OBL_DISARM,
    OBL_HOLD,
    OBL_LAND,
    OBL_MANUAL,
    OBL_POSITION,
    OBL_RETURN,
    OBL_TERMINATE,
    ONBOARD_RATES,
    PX4_PARAMS,
    R32,
)
from .modes import Px4Modes
from .offboard import OffboardSignal, _Offboard
from .setpoints import Px4Setpoints, _f32_vec
from .vehicle import Px4Vehicle

__all__ = [
    "I32",
    "MAX_ALT",
    "NORMAL_RATES",
    "OBL_ALTITUDE",
    "OBL_DISARM",
    "OBL_HOLD",
    "OBL_LAND",
    "OBL_MANUAL",
    "OBL_POSITION",
    "OBL_RETURN",
    "OBL_TERMINATE",
    "ONBOARD_RATES",
    "PX4_PARAMS",
    "R32",
    "OffboardSignal",
    "Px4Commands",
    "Px4Modes",
    "Px4Setpoints",
    "Px4Vehicle",
    "_MANUAL_MAIN_MODES",
    "_Offboard",
    "_f32_vec",
]
