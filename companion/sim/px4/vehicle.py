"""The simulated PX4 vehicle: its identity on the wire (class constants, HEARTBEAT,
AUTOPILOT_VERSION), its parameters and controller gains, and its stream rates."""

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import Px4MainMode

from ..controller import ControlGains
from ..params import ParamDef, ParamEncoding
from ..vehicle import MAV_RESULT_DENIED, MAV_RESULT_TEMPORARILY_REJECTED
from .commands import Px4Commands
from .config import NORMAL_RATES, ONBOARD_RATES, PX4_PARAMS

M = mav


class Px4Vehicle(Px4Commands):
    """A stock PX4 v1.14 / v1.15 multicopter, as a client sees it (see :mod:`companion.sim.px4`)."""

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
