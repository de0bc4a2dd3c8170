"""PX4's tables: telemetry rates per link kind, parameters with their stock defaults, and the
constants the mode logic names (COM_OBL_RC_ACT values, manual modes, MAVLink's altitude range)."""

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import Px4MainMode

from ..params import ParamDef, ParamType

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

# COM_OBL_RC_ACT values.
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)

# Modes that need a manual control input, which the simulator does not have.
_MANUAL_MAIN_MODES = {Px4MainMode.MANUAL, Px4MainMode.STABILIZED, Px4MainMode.ACRO, Px4MainMode.RATTITUDE}
