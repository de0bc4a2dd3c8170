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
  COM_OBL_RC_ACT (default 0: POSCTL, which with centred sticks brakes and holds).
* After disarming, the mode returns to the last commanded mode that does not prevent
  arming (UserModeIntention::onDisarm): a vehicle that landed in AUTO.LAND after a
  takeoff is back in AUTO.LOITER.
* Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT when armed but never took off
  (each only when > 0; 0 or less disables it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import (
    PX4_ALTCTL,
    PX4_HOLD,
    PX4_LAND,
    PX4_MISSION,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_RTL,
    PX4_TAKEOFF,
    Px4AutoSubMode,
    Px4MainMode,
    Px4Mode,
    px4_custom_mode,
)
from companion.mavlink.setpoint import MAV_FRAME_BODY_NED, MAV_FRAME_LOCAL_NED

from .behaviours import (
    Behaviour,
    Brake,
    Estimate,
    ExternalSetpoint,
    GoTo,
    Hold,
    Idle,
    Land,
    Px4Takeoff,
    ReturnToLaunch,
    RtlConfig,
    Takeoff,
)
from .controller import PX4_FAILSAFE_SETPOINT, ControlGains, Setpoint, px4_setpoint_valid
from .geo import GeoPoint
from .params import ParamDef, ParamEncoding, ParamType
from .targets import RawTarget
from .vec3 import NAN_VEC, Vec, any_finite, body_to_ned, rotate_yaw
from .vehicle import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    SimVehicle,
    VehicleLink,
    param,
)
from .wire import f32, lat_lon_ok

M = mav

# PX4's telemetry rates (Hz) on an "onboard" MAVLink instance (the API / offboard link,
# UDP 14540 in SITL) and on a "normal" one (the GCS link, UDP 14550), mavlink_main.cpp.
ONBOARD_RATES: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,  # PX4 sends on every GPS update; SITL GPS is 5-10 Hz
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 1.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,  # on request only
}
NORMAL_RATES: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.5,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
}

R32, I32 = ParamType.REAL32, ParamType.INT32

# Defaults are PX4's (src/modules/mc_pos_control/*_params.yaml, commander_params.c,
# navigator's mission_params.c): the simulator must predict a stock PX4 vehicle.
PX4_PARAMS: list[ParamDef] = [
    ParamDef("MIS_TAKEOFF_ALT", 2.5, R32, 0.0, 80.0, "takeoff height above home, m"),
    ParamDef("COM_OF_LOSS_T", 1.0, R32, 0.0, 60.0, "offboard setpoint loss timeout, s"),
    ParamDef("COM_OBL_RC_ACT", 0, I32, 0, 7, "offboard loss action"),
    ParamDef("COM_DISARM_LAND", 2.0, R32, -1.0, 20.0, "auto-disarm after landing, s"),
    ParamDef("COM_DISARM_PRFLT", 10.0, R32, -1.0, 20.0, "auto-disarm if no takeoff, s"),
    ParamDef("COM_RC_IN_MODE", 4, I32, 0, 4, "manual control input (4 = none)"),
    ParamDef("NAV_DLL_ACT", 0, I32, 0, 6, "datalink loss action (not simulated)"),
    ParamDef("MPC_TKO_SPEED", 1.5, R32, 0.5, 5.0, "takeoff climb speed, m/s"),
    ParamDef("MPC_TKO_RAMP_T", 3.0, R32, 0.0, 5.0, "smooth takeoff ramp time, s"),
    ParamDef("COM_SPOOLUP_TIME", 1.0, R32, 0.0, 30.0, "motor spool-up after arming, s"),
    ParamDef("MPC_ACC_HOR", 3.0, R32, 2.0, 15.0, "auto / position-mode accel, m/s^2"),
    ParamDef("MPC_ACC_HOR_MAX", 5.0, R32, 2.0, 15.0, "manual max accel, m/s^2"),
    ParamDef("MPC_ACC_UP_MAX", 4.0, R32, 1.0, 15.0, "m/s^2"),
    ParamDef("MPC_ACC_DOWN_MAX", 3.0, R32, 1.0, 15.0, "m/s^2"),
    ParamDef("MPC_JERK_AUTO", 4.0, R32, 1.0, 80.0, "m/s^3"),
    ParamDef("MPC_JERK_MAX", 8.0, R32, 0.5, 500.0, "m/s^3"),
    ParamDef("MPC_LAND_SPEED", 0.7, R32, 0.2, 3.0, "final landing descent speed, m/s"),
    ParamDef("MPC_LAND_ALT2", 5.0, R32, 0.0, 122.0, "height below which MPC_LAND_SPEED, m"),
    ParamDef("MPC_Z_V_AUTO_DN", 1.5, R32, 0.5, 4.0, "auto descent speed, m/s"),
    ParamDef("MPC_Z_V_AUTO_UP", 3.0, R32, 0.5, 8.0, "auto climb speed, m/s"),
    ParamDef("MPC_XY_CRUISE", 5.0, R32, 3.0, 20.0, "auto cruise speed, m/s"),
    ParamDef("MPC_XY_VEL_MAX", 12.0, R32, 0.0, 20.0),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, R32, 0.5, 8.0),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, R32, 0.5, 4.0),
    ParamDef("MPC_TILTMAX_AIR", 45.0, R32, 20.0, 89.0, "deg"),
    ParamDef("MPC_XY_P", 0.95, R32, 0.0, 2.0),
    ParamDef("MPC_Z_P", 1.0, R32, 0.0, 1.5),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, R32, 1.2, 5.0),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, R32, 0.0, 60.0),
    ParamDef("MPC_XY_VEL_D_ACC", 0.2, R32, 0.1, 2.0),
    ParamDef("MPC_Z_VEL_P_ACC", 4.0, R32, 2.0, 15.0),
    ParamDef("MPC_Z_VEL_I_ACC", 2.0, R32, 0.2, 3.0),
    ParamDef("MPC_Z_VEL_D_ACC", 0.0, R32, 0.0, 2.0),
    ParamDef("MPC_THR_HOVER", 0.5, R32, 0.1, 0.8),
    ParamDef("MPC_THR_MIN", 0.12, R32, 0.05, 1.0),
    ParamDef("MPC_THR_MAX", 1.0, R32, 0.0, 1.0),
    ParamDef("MPC_THR_XY_MARG", 0.3, R32, 0.0, 0.5),
    ParamDef("MPC_VELD_LP", 5.0, R32, 0.0, 50.0, "Hz"),
    ParamDef("RTL_RETURN_ALT", 30.0, R32, 0.0, 150.0, "RTL height above home, m"),
    ParamDef("BAT_CRIT_THR", 0.07, R32, 0.05, 0.5),
    ParamDef("BAT_LOW_THR", 0.15, R32, 0.12, 0.5),
    ParamDef("MAV_SYS_ID", 1, I32, 1, 250),
    ParamDef("MAV_COMP_ID", 1, I32, 1, 250),
    ParamDef("MAV_TYPE", 2, I32, 0, 22),
    ParamDef("SYS_AUTOSTART", 4001, I32, 0, 9999999),
]

#: Largest |altitude| (m) MAVLink's int32 millimetre altitude fields can carry.
MAX_ALT = 0x7FFFFFFF / 1000.0


def _f32_vec(v: Vec) -> Vec:
    return (f32(v[0]), f32(v[1]), f32(v[2]))


# COM_OBL_RC_ACT values.
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)

# Modes that need a manual control input, which the simulator does not have.
_MANUAL_MAIN_MODES = {Px4MainMode.MANUAL, Px4MainMode.STABILIZED, Px4MainMode.ACRO, Px4MainMode.RATTITUDE}


class OffboardSignal:
    """PX4's offboard availability (HealthAndArmingChecks/checks/offboardCheck.cpp): the last
    setpoint arrived less than COM_OF_LOSS_T ago, and the estimate its fields need is valid
    (position -> local position, velocity -> local velocity; acceleration -> attitude,
    always valid here). One setpoint is enough: there is no minimum rate or duration."""

    def __init__(self) -> None:
        self.last = -math.inf
        self.uses_position = self.uses_velocity = False

    def received(self, t: float, uses_position: bool, uses_velocity: bool) -> None:
        self.last = t
        self.uses_position, self.uses_velocity = uses_position, uses_velocity

    def available(self, t: float, loss_timeout: float, position_valid: bool) -> bool:
        if t >= self.last + loss_timeout:
            return False
        return position_valid or not (self.uses_position or self.uses_velocity)


class _Offboard(Behaviour):
    """Feeds the last received offboard setpoint to the controller."""

    name = "offboard"

    def __init__(self, external: ExternalSetpoint) -> None:
        self._external = external

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        return self._external.setpoint


class Px4Vehicle(SimVehicle):
    FLAVOR = "px4"
    AUTOPILOT = mav.MAV_AUTOPILOT_PX4
    # PX4 v1.14+ sets MAV_SYS_STATUS_PREARM_CHECK in onboard_control_sensors_health only, never
    # in present/enabled (src/modules/mavlink/streams/SYS_STATUS.hpp).
    PREARM_BIT_PRESENT = False
    PARAM_ENCODING = ParamEncoding.BYTEWISE
    UNKNOWN_MESSAGE_RESULT = MAV_RESULT_DENIED
    # mavlink_receiver.cpp set_message_interval: "if (msgId == MAVLINK_MSG_ID_HEARTBEAT)
    # return PX4_ERROR" -- a client cannot silence the heartbeat.
    FIXED_STREAMS = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT})
    LAND_DETECT_TIME = 0.5
    ACCEPT_BROADCAST = False
    BROADCAST_COMMANDS = frozenset(
        {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION}
    )
    SET_MODE_ACK_COMMAND = M.MAV_CMD_DO_SET_MODE
    LOCAL_POSITION_BEFORE_ORIGIN = True
    ARM_REFUSED_RESULT = MAV_RESULT_TEMPORARILY_REJECTED  # as PX4's commander
    BAD_ARM_ACTION_RESULT = MAV_RESULT_DENIED
    ARM_REFUSED_PREFIX = "Arming denied: "
    DISARM_REFUSED_TEXT, DISARM_REFUSED_LOG = "Disarming denied: not landed", "not landed"
    FORCED_DISARM_REASON = "forced (kill)"

    def __init__(self, cfg) -> None:
        self.mode: Px4Mode = PX4_HOLD
        self.external = ExternalSetpoint()
        self.stream = OffboardSignal()
        self._mode_after_disarm: Px4Mode = PX4_HOLD  # UserModeIntention's
        self._takeoff_alt_amsl = math.nan
        self._invalid_setpoint = False
        super().__init__(cfg)
        if "MAV_SYS_ID" not in cfg.params:
            self.params.set("MAV_SYS_ID", cfg.system_id)
        if "MPC_THR_HOVER" not in cfg.params:
            self.params.set("MPC_THR_HOVER", cfg.airframe.hover_thrust)

    # ------------------------------------------------------------------ configuration
    def param_defs(self) -> Sequence[ParamDef]:
        return PX4_PARAMS

    def control_gains(self) -> ControlGains:
        p = self.params
        return ControlGains(
            pos_p_xy=p["MPC_XY_P"],
            pos_p_z=p["MPC_Z_P"],
            vel_p_xy=p["MPC_XY_VEL_P_ACC"],
            vel_i_xy=p["MPC_XY_VEL_I_ACC"],
            vel_d_xy=p["MPC_XY_VEL_D_ACC"],
            vel_p_z=p["MPC_Z_VEL_P_ACC"],
            vel_i_z=p["MPC_Z_VEL_I_ACC"],
            vel_d_z=p["MPC_Z_VEL_D_ACC"],
            vel_max_xy=p["MPC_XY_VEL_MAX"],
            vel_max_up=p["MPC_Z_VEL_MAX_UP"],
            vel_max_down=p["MPC_Z_VEL_MAX_DN"],
            tilt_max=math.radians(p["MPC_TILTMAX_AIR"]),
            thr_min=p["MPC_THR_MIN"],
            thr_max=p["MPC_THR_MAX"],
            hover_thrust=p["MPC_THR_HOVER"],
            thr_xy_margin=p["MPC_THR_XY_MARG"],
            vel_deriv_lp_hz=p["MPC_VELD_LP"],
        )

    def stream_rates(self, kind: str) -> dict[int, float]:
        return dict(ONBOARD_RATES if kind == "api" else NORMAL_RATES)

    def battery_critical(self) -> float:
        return float(self.params["BAT_CRIT_THR"])

    # ------------------------------------------------------------------ heartbeat / version
    @property
    def mode_name(self) -> str:
        return self.mode.name

    def heartbeat_fields(self) -> tuple[int, int, int]:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        auto_flags = (
            M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        main = self.mode.main
        if main in (Px4MainMode.AUTO, Px4MainMode.OFFBOARD):
            base |= auto_flags
        elif main == Px4MainMode.POSCTL:
            base |= (
                M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                | M.MAV_MODE_FLAG_GUIDED_ENABLED
            )
        elif main == Px4MainMode.ALTCTL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.failsafe:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return base, self.mode.custom_mode, status

    def autopilot_version(self) -> mav.MAVLink_message:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        version = (1 << 24) | (15 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        return mav.MAVLink_autopilot_version_message(
            caps,
            version,
            version,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5349_4D00_0000_0000 | self.system_id,
            [0] * 18,
        )

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode == PX4_TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode == PX4_LAND or (
            self.mode == PX4_RTL and isinstance(self.behaviour, ReturnToLaunch) and self.behaviour.landing
        ):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    # ------------------------------------------------------------------ mode machine
    def _set_mode(self, mode: Px4Mode, reason: str, behaviour: Behaviour | None = None) -> None:
        old = self.mode
        self.mode = mode
        self.behaviour = behaviour or self._behaviour_for(mode)
        if mode != old:
            self.log_mode_change(old.name, mode.name, reason)

    def _hold_here(self) -> Behaviour:
        est = self.estimate()
        if self.landed:
            return Idle(est.position, est.yaw)
        return Hold(est.position, est.yaw)

    def _behaviour_for(self, mode: Px4Mode, takeoff_alt_amsl: float = math.nan) -> Behaviour:
        est = self.estimate()
        p = self.params
        if mode == PX4_TAKEOFF:
            return self._takeoff_behaviour(takeoff_alt_amsl)
        if mode == PX4_LAND:
            return Land(est.position, est.yaw, p["MPC_LAND_SPEED"], p["MPC_Z_V_AUTO_DN"], p["MPC_LAND_ALT2"])
        if mode == PX4_RTL:
            home = self.home_local if self.home_local is not None else est.position
            return ReturnToLaunch(
                est,
                home,
                RtlConfig(
                    return_height=p["RTL_RETURN_ALT"],
                    cruise_speed=p["MPC_XY_CRUISE"],
                    climb_speed=p["MPC_Z_V_AUTO_UP"],
                    land_speed=p["MPC_LAND_SPEED"],
                    fast_descent_speed=p["MPC_Z_V_AUTO_DN"],
                    slow_below=p["MPC_LAND_ALT2"],
                ),
            )
        if mode == PX4_OFFBOARD:
            return _Offboard(self.external)
        if mode in (PX4_POSCTL, PX4_ALTCTL) and not self.landed:
            return self._brake()
        return self._hold_here()

    def _takeoff_behaviour(self, alt_amsl: float) -> Behaviour:
        """navigator/takeoff.cpp set_takeoff_position: param7 is AMSL; below home +
        MIS_TAKEOFF_ALT (or NaN) the minimum, home + MIS_TAKEOFF_ALT, is used."""
        est = self.estimate()
        p = self.params
        base_z = self.home_local[2] if self.home_local is not None else float(est.position[2])
        min_height = p["MIS_TAKEOFF_ALT"]
        height = min_height
        if math.isfinite(alt_amsl) and self.home is not None:
            height = alt_amsl - self.home.alt
            if height < min_height:
                if height < min_height - 0.1:
                    self.statustext(
                        M.MAV_SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {min_height:.2f} m"
                    )
                height = min_height
        target_z = min(base_z - height, float(est.position[2]))  # takeoff never descends
        if not self.landed:
            return Takeoff(est.position, target_z, p["MPC_TKO_SPEED"], est.yaw)
        spoolup_left = max(0.0, p["COM_SPOOLUP_TIME"] - (self.t - self.armed_at))
        return Px4Takeoff(
            est.position,
            target_z,
            p["MPC_TKO_SPEED"],
            est.yaw,
            spoolup_left,
            p["MPC_TKO_RAMP_T"],
            p["MPC_Z_VEL_P_ACC"],
        )

    def _brake(self) -> Behaviour:
        """Position / altitude mode with centred sticks: brake at MPC_ACC_HOR, then hold."""
        p = self.params
        return Brake(self.estimate(), p["MPC_ACC_HOR"], p["MPC_ACC_DOWN_MAX"])

    def _offboard_available(self) -> bool:
        return self.stream.available(self.t, self.params["COM_OF_LOSS_T"], self.gps_fix)

    def _mode_refusal(self, mode: Px4Mode) -> str | None:
        """Why PX4 would refuse to switch to ``mode`` now, or None."""
        if mode.main not in Px4MainMode.__members__.values():
            return "unknown mode"
        if mode.main == Px4MainMode.AUTO and mode.sub not in (
            Px4AutoSubMode.LOITER,
            Px4AutoSubMode.TAKEOFF,
            Px4AutoSubMode.LAND,
            Px4AutoSubMode.RTL,
            Px4AutoSubMode.MISSION,
        ):
            return "unsupported auto mode"
        if not self.armed:
            return None  # UserModeIntention::change: always allowed while disarmed
        if mode.main in _MANUAL_MAIN_MODES:
            return "no manual control input (no RC in the simulator)"
        if mode == PX4_MISSION:
            return "no valid mission"
        if mode != PX4_LAND and mode != PX4_ALTCTL and not self.gps_fix:
            return "no valid position estimate"
        if mode == PX4_RTL and self.home is None:
            return "no home position"
        if mode == PX4_OFFBOARD and not self._offboard_available():
            return "no offboard setpoint in the last COM_OF_LOSS_T s or no valid estimate"
        return None

    def request_mode(self, mode: Px4Mode, reason: str = "command", takeoff_alt_amsl: float = math.nan) -> int:
        refusal = self._mode_refusal(mode)
        if refusal:
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {mode.name} is currently not possible")
            self._log(f"mode change to {mode.name} refused: {refusal}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.set_failsafe(None)  # a commanded mode change ends a failsafe (PX4 does so too)
        self._note_intended(mode)
        if mode == PX4_TAKEOFF:
            self._takeoff_alt_amsl = takeoff_alt_amsl
        if mode == self.mode and mode != PX4_TAKEOFF:
            return MAV_RESULT_ACCEPTED
        behaviour = self._behaviour_for(mode, takeoff_alt_amsl)
        self._set_mode(mode, reason, behaviour)
        return MAV_RESULT_ACCEPTED

    def _note_intended(self, mode: Px4Mode) -> None:
        # UserModeIntention::change: modes that prevent arming (mode_requirements.cpp:
        # AUTO.LAND, AUTO.RTL, ...) are not returned to after disarming.
        if mode not in (PX4_LAND, PX4_RTL):
            self._mode_after_disarm = mode

    def set_armed(self, armed: bool, reason: str) -> None:
        was_armed = self.armed
        super().set_armed(armed, reason)
        if was_armed and not self.armed and self.mode != self._mode_after_disarm:
            # UserModeIntention::onDisarm.
            self._set_mode(self._mode_after_disarm, "disarmed")

    # ------------------------------------------------------------------ commands
    def handle_command(self, command: int, p: Sequence[float], msg, link: VehicleLink) -> int:
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm_disarm(p)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            return self.request_mode(PX4_TAKEOFF, takeoff_alt_amsl=param(p[6], math.nan))
        if command == M.MAV_CMD_NAV_LAND:
            return self.request_mode(PX4_LAND)
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.request_mode(PX4_RTL)
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self.request_mode(PX4_HOLD)
        if command == M.MAV_CMD_DO_SET_MODE:
            base = int(param(p[0], 0))
            if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return MAV_RESULT_UNSUPPORTED
            # main and sub mode are uint8 (PX4 Commander casts param2 / param3 to uint8_t)
            return self.request_mode(
                Px4Mode.from_custom_mode(px4_custom_mode(int(param(p[1], 0)), int(param(p[2], 0))))
            )
        if command == M.MAV_CMD_DO_REPOSITION:
            return self._cmd_reposition(p)
        if command == M.MAV_CMD_DO_SET_HOME:
            return self._cmd_set_home(p)
        if command == M.MAV_CMD_MISSION_START:
            return MAV_RESULT_DENIED
        return MAV_RESULT_UNSUPPORTED

    def handle_set_mode_message(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        return self.request_mode(Px4Mode.from_custom_mode(custom_mode))

    def arming_blockers(self) -> list[str]:
        blockers = super().arming_blockers()
        if self.mode.main in _MANUAL_MAIN_MODES:
            blockers.append("no manual control input")
        if self.mode == PX4_OFFBOARD and not self._offboard_available():
            blockers.append("no offboard setpoint")
        elif self.mode != PX4_LAND and self.mode != PX4_ALTCTL and not self.gps_fix:
            blockers.append("mode requires a position estimate")
        if self.mode in (PX4_LAND, PX4_RTL):
            blockers.append("mode not armable")
        return blockers

    def _after_arm(self) -> None:
        if self.mode == PX4_TAKEOFF:  # armed in takeoff mode: take off now
            self.behaviour = self._behaviour_for(PX4_TAKEOFF, self._takeoff_alt_amsl)
        elif not isinstance(self.behaviour, _Offboard):
            self.behaviour = self._behaviour_for(self.mode)

    def _cmd_reposition(self, p: Sequence[float]) -> int:
        """DO_REPOSITION (navigator): NaN lat / lon / alt keep the current ones; a
        latitude / longitude outside the globe or an altitude out of MAVLink's int32 mm is
        DENIED (check_latlng-style, as for DO_SET_HOME). The ground speed is capped at
        MPC_XY_VEL_MAX, as FlightTaskAuto caps the cruise speed it is given."""
        if not self.armed or self.landed or self.projection is None:
            return MAV_RESULT_TEMPORARILY_REJECTED
        est = self.estimate()
        here = self.projection.to_geo(*est.position)
        lat, lon = param(p[4], here.lat), param(p[5], here.lon)
        alt = param(p[6], here.alt)
        if not (lat_lon_ok(lat, lon) and abs(alt) <= MAX_ALT):
            return MAV_RESULT_DENIED
        target = self.projection.to_local(GeoPoint(lat, lon, alt))
        speed = param(p[0], -1.0)
        if speed <= 0:
            speed = self.params["MPC_XY_CRUISE"]
        speed = min(speed, self.params["MPC_XY_VEL_MAX"])
        yaw = float(p[3]) if math.isfinite(p[3]) else est.yaw  # PX4: param4 is radians
        self._set_mode(
            PX4_HOLD, "reposition", GoTo(est.position, target, speed, yaw, self.params["MPC_Z_V_AUTO_UP"])
        )
        return MAV_RESULT_ACCEPTED

    def _cmd_set_home(self, p: Sequence[float]) -> int:
        """commander's VEHICLE_CMD_DO_SET_HOME: param1 > 0.5 -> here; otherwise param5..7,
        DENIED unless finite (Commander.cpp), TEMPORARILY_REJECTED without a global local
        frame (HomePosition::setManually). PX4 checks nothing more and would then stream
        lat * 1e7 wrapped in HOME_POSITION's int32; the simulator also DENIES a latitude
        outside +-90, a longitude outside +-180 (ArduPilot's check_latlng, its DENIED for
        DO_SET_HOME) and an altitude HOME_POSITION's int32 millimetres cannot carry."""
        if self.projection is None:
            return MAV_RESULT_TEMPORARILY_REJECTED
        if param(p[0], 0) > 0.5:
            self.set_home_here()
            return MAV_RESULT_ACCEPTED
        lat, lon, alt = p[4], p[5], p[6]
        if not (lat_lon_ok(lat, lon) and math.isfinite(alt) and abs(alt) <= MAX_ALT):
            return MAV_RESULT_DENIED
        self.home = GeoPoint(lat, lon, alt)
        self.home_local = self.projection.to_local(self.home)
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ offboard setpoints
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

    # ------------------------------------------------------------------ per-step logic
    def update_logic(self, dt: float) -> None:
        t = self.t
        p = self.params
        if (
            self.mode == PX4_OFFBOARD
            and self.armed
            and not self.failsafe
            and t - self.external.received_at > p["COM_OF_LOSS_T"]
        ):
            self._offboard_lost()  # failsafes act on armed vehicles only
        if self.mode == PX4_TAKEOFF and self.armed and self.behaviour.done:
            target = self.behaviour.target  # type: ignore[attr-defined]  # PX4_TAKEOFF flies a Px4Takeoff (a GoTo)
            self._note_intended(PX4_HOLD)  # commander: takeoff done -> user intention Hold
            self._set_mode(PX4_HOLD, "takeoff complete", Hold(target, self.body.state.yaw))
        if isinstance(self.behaviour, GoTo) and self.mode == PX4_HOLD and self.behaviour.done:
            self.behaviour = Hold(self.behaviour.target, self.behaviour.yaw)
        if isinstance(self.behaviour, Idle) and self.armed and not self.landed:
            self.behaviour = self._hold_here()
        if (
            isinstance(self.behaviour, Hold)
            and self.landed
            and self.armed
            and self.mode in (PX4_HOLD, PX4_POSCTL, PX4_ALTCTL)
        ):
            if float(self.behaviour.position[2]) >= float(self.est_pos[2]) - 0.3:
                self.behaviour = self._hold_here()  # holding on the ground = idle
        self._auto_disarm()

    def _offboard_lost(self) -> None:
        """commander failsafe framework (failsafe.cpp fromOfflossActParam): 0 position mode,
        1 altitude mode, 2 manual (no RC here: Hold), 3 RTL, 4 land, 5 Hold, 6/7 disarm."""
        action = int(self.params["COM_OBL_RC_ACT"])
        reason = "failsafe: offboard setpoints lost"
        self.set_failsafe("offboard setpoint loss")
        if action in (OBL_TERMINATE, OBL_DISARM):
            self._set_mode(PX4_HOLD, reason)
            self.set_armed(False, "offboard loss failsafe")
        elif action == OBL_RETURN and self.home is not None:
            self._set_mode(PX4_RTL, reason)
        elif action == OBL_LAND:
            self._set_mode(PX4_LAND, reason)
        elif action == OBL_POSITION:
            # Position mode with centred sticks: brakes from the current velocity, holds.
            self._set_mode(PX4_POSCTL, reason, self._brake())
        elif action == OBL_ALTITUDE:
            self._set_mode(PX4_ALTCTL, reason, self._brake())
        else:
            self._set_mode(PX4_HOLD, reason)

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        p = self.params
        if self.airborne_since_arm:
            delay = p["COM_DISARM_LAND"]
            if delay > 0 and self.t - self.landed_at >= delay:  # PX4: <= 0 disables
                self.set_armed(False, "auto disarm after landing")
        else:
            delay = p["COM_DISARM_PRFLT"]
            if delay > 0 and self.t - self.armed_at >= delay and self.mode != PX4_TAKEOFF:
                self.set_armed(False, "auto disarm: no takeoff")
