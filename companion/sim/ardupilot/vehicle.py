"""The simulated ArduCopter vehicle: its identity on the wire (class constants, HEARTBEAT,
AUTOPILOT_VERSION), its parameters and controller gains, and its stream rates."""

from __future__ import annotations

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode

from ..controller import ControlGains
from ..params import ParamDef, ParamEncoding
from ..vehicle import MAV_RESULT_FAILED
from .commands import ArduPilotCommands
from .config import AP_PARAMS, GROUP_RATES, STREAM_GROUPS, TIMESYNC_INTERVAL

M = mav
C = CopterMode


class ArduPilotVehicle(ArduPilotCommands):
    """A stock ArduCopter 4.6 / 4.7, as a client sees it (see :mod:`companion.sim.ardupilot`)."""

    FLAVOR = "ardupilot"
    AUTOPILOT = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    # ArduPilot: present always, enabled with ARMING_CHECK, health when the checks pass
    # (libraries/GCS_MAVLink/GCS.cpp update_sensor_status_flags).
    PREARM_BIT_PRESENT = True
    PARAM_ENCODING = ParamEncoding.C_CAST
    UNKNOWN_MESSAGE_RESULT = MAV_RESULT_FAILED
    # land_detector.cpp: after touchdown the vertical controller has to wind the throttle
    # down to its lower limit and the throttle mix must slew to its minimum (~1.5-2 s
    # together), then the conditions must hold for LAND_DETECTOR_TRIGGER_SEC (1 s).
    LAND_DETECT_TIME = 2.75
    SET_MODE_ACK_COMMAND = None  # 4.6+: SET_MODE is obeyed without a COMMAND_ACK
    GLOBAL_POSITION_BEFORE_FIX = True

    # ------------------------------------------------------------------ configuration
    def param_defs(self) -> Sequence[ParamDef]:
        return AP_PARAMS

    def control_gains(self) -> ControlGains:
        p = self.params
        return ControlGains(
            pos_p_xy=p["PSC_POSXY_P"],
            pos_p_z=p["PSC_POSZ_P"],
            vel_p_xy=p["PSC_VELXY_P"],
            vel_i_xy=p["PSC_VELXY_I"],
            vel_d_xy=p["PSC_VELXY_D"],
            vel_p_z=p["PSC_VELZ_P"],
            vel_i_z=p["PSC_VELZ_I"],
            vel_d_z=0.0,
            vel_max_xy=max(p["WPNAV_SPEED"] / 100, 12.0),
            vel_max_up=max(p["WPNAV_SPEED_UP"] / 100.0, 3.0),
            vel_max_down=max(p["WPNAV_SPEED_DN"] / 100.0, 1.5),
            tilt_max=math.radians(p["ANGLE_MAX"] / 100.0),
            thr_min=p["MOT_SPIN_MIN"],
            thr_max=1.0,
            hover_thrust=p["MOT_THST_HOVER"],
        )

    def stream_rates(self, kind: str) -> dict[int, float]:
        rates: dict[int, float] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            M.MAVLINK_MSG_ID_HOME_POSITION: 0.0,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.0,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
            M.MAVLINK_MSG_ID_ALTITUDE: 0.0,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.0,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0,
            M.MAVLINK_MSG_ID_TIMESYNC: 1.0 / TIMESYNC_INTERVAL,
        }
        for group, ids in STREAM_GROUPS.items():
            for msg_id in ids:
                rates[msg_id] = GROUP_RATES[group]
        return rates

    def battery_critical(self) -> float:
        return 0.05

    # ------------------------------------------------------------------ heartbeat / version
    def heartbeat_fields(self) -> tuple[int, int, int]:
        base = (
            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if self.mode in (C.GUIDED, C.AUTO, C.RTL, C.LAND, C.SMART_RTL):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode in (C.AUTO, C.RTL, C.LAND, C.SMART_RTL):
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        if self.failsafe:
            status = M.MAV_STATE_CRITICAL
        return base, int(self.mode), status

    def autopilot_version(self) -> mav.MAVLink_message:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        version = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        return mav.MAVLink_autopilot_version_message(
            caps,
            version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x1209,
            0x5740,
            0x5349_4D00_0000_0000 | self.system_id,
            [0] * 18,
        )
