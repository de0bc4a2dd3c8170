"""ArduCopter's tables: stream groups and their default rates, parameters with their stock
defaults, and the mode sets the mode logic names."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode

from ..params import ParamDef, ParamType

M = mav
C = CopterMode

# ArduPilot's stream groups (GCS_MAVLink_Parameters.cpp STREAM_*_msgs) restricted to the
# messages we generate. EXTENDED_SYS_STATE is in none of them.
STREAM_GROUPS: dict[int, list[int]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: [M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT],
    M.MAV_DATA_STREAM_POSITION: [M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED],
    M.MAV_DATA_STREAM_EXTRA1: [M.MAVLINK_MSG_ID_ATTITUDE],
    M.MAV_DATA_STREAM_EXTRA2: [M.MAVLINK_MSG_ID_VFR_HUD],
    M.MAV_DATA_STREAM_EXTRA3: [
        M.MAVLINK_MSG_ID_BATTERY_STATUS,
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ],
}
#: Copter's SRn_* defaults (AP_MAV_DEFAULT_STREAM_RATE_*, APM_BUILD_COPTER_OR_HELI): all 0,
#: on every port and in SITL, so a fresh link streams nothing until the client asks.
GROUP_RATES = {group: 0.0 for group in STREAM_GROUPS}
TIMESYNC_INTERVAL = 10.0  # s, GCS_MAVLINK::_timesync_request.interval_ms

R32, I8, I16, I32 = ParamType.REAL32, ParamType.INT8, ParamType.INT16, ParamType.INT32

AP_PARAMS: list[ParamDef] = [
    ParamDef("GUID_TIMEOUT", 3.0, R32, 0.1, 5.0, "guided target timeout, s"),
    ParamDef("WPNAV_SPEED", 1000.0, R32, 20.0, 2000.0, "cm/s"),
    ParamDef("WPNAV_SPEED_UP", 250.0, R32, 10.0, 1000.0, "cm/s"),
    ParamDef("WPNAV_SPEED_DN", 150.0, R32, 10.0, 500.0, "cm/s"),
    ParamDef("WPNAV_ACCEL", 250.0, R32, 50.0, 500.0, "cm/s/s"),
    ParamDef("WPNAV_ACCEL_Z", 100.0, R32, 50.0, 500.0, "cm/s/s"),
    ParamDef("PSC_JERK_XY", 5.0, R32, 1.0, 20.0, "m/s/s/s"),
    ParamDef("PSC_JERK_Z", 5.0, R32, 5.0, 50.0, "m/s/s/s"),
    ParamDef("MOT_SPOOL_TIME", 0.5, R32, 0.05, 2.0, "s"),
    ParamDef("TKOFF_SLEW_TIME", 2.0, R32, 0.25, 5.0, "takeoff throttle slew, s"),
    ParamDef("LAND_SPEED", 50, I16, 30, 200, "final descent, cm/s"),
    ParamDef("LAND_SPEED_HIGH", 0, I16, 0, 500, "cm/s, 0 = WPNAV_SPEED_DN"),
    ParamDef("LAND_ALT_LOW", 1000, I16, 100, 10000, "cm"),
    ParamDef("RTL_ALT", 1500, I32, 200, 300000, "cm"),
    ParamDef("RTL_SPEED", 0, I16, 0, 2000, "cm/s, 0 = WPNAV_SPEED"),
    ParamDef("PILOT_TKOFF_ALT", 0.0, R32, 0.0, 1000.0, "cm"),
    ParamDef("DISARM_DELAY", 10, I8, 0, 127, "s"),
    ParamDef("ANGLE_MAX", 4500, I16, 1000, 8000, "cdeg"),
    ParamDef("ARMING_CHECK", 1, I32, 0, 0x7FFFFFFF),
    ParamDef("FS_GCS_ENABLE", 0, I8, 0, 7, "not simulated"),
    ParamDef("PSC_POSXY_P", 1.5, R32, 0.5, 2.0),
    ParamDef("PSC_VELXY_P", 3.0, R32, 0.1, 6.0),
    ParamDef("PSC_VELXY_I", 1.0, R32, 0.02, 2.0),
    ParamDef("PSC_VELXY_D", 0.2, R32, 0.0, 1.0),
    ParamDef("PSC_POSZ_P", 1.0, R32, 1.0, 3.0),
    ParamDef("PSC_VELZ_P", 4.0, R32, 1.0, 8.0),
    ParamDef("PSC_VELZ_I", 2.0, R32, 0.02, 3.0),
    ParamDef("MOT_THST_HOVER", 0.5, R32, 0.125, 0.6875),
    ParamDef("MOT_SPIN_MIN", 0.12, R32, 0.0, 0.3),
    ParamDef("BATT_CRT_VOLT", 14.0, R32, 0.0, 100.0),
    ParamDef("MAV_SYSID", 1, I16, 1, 255),  # 4.7 (GCS.cpp "_SYSID"; was SYSID_THISMAV)
    ParamDef("MAV_GCS_SYSID", 255, I16, 1, 255),
]

# Modes that navigate (need a position estimate); others are pilot modes.
_GPS_MODES = {
    C.GUIDED,
    C.LOITER,
    C.RTL,
    C.AUTO,
    C.POSHOLD,
    C.BRAKE,
    C.CIRCLE,
    C.SMART_RTL,
    C.FOLLOW,
    C.ZIGZAG,
    C.AUTO_RTL,
}
_SIMULATED_MODES = {C.STABILIZE, C.ALT_HOLD, C.GUIDED, C.LOITER, C.RTL, C.LAND, C.POSHOLD, C.BRAKE}
_NOT_ARMABLE = {C.RTL, C.LAND, C.AUTO, C.CIRCLE, C.SMART_RTL, C.AUTO_RTL}
