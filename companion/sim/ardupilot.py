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
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode, copter_mode_name
from companion.mavlink.setpoint import (
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
)

from . import telemetry
from .behaviours import (
    ArduPilotTakeoff,
    Behaviour,
    Estimate,
    ExternalSetpoint,
    GoTo,
    Hold,
    Idle,
    Land,
    ReturnToLaunch,
    RtlConfig,
    ShapedPosition,
    ShapeLimits,
)
from .controller import ControlGains, Setpoint
from .params import ParamDef, ParamEncoding, ParamType
from .targets import RawTarget
from .vec3 import NAN_VEC, ZERO, Vec, add, finite, nan_to, rotate_yaw
from .vehicle import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    SimVehicle,
    VehicleLink,
    param,
)
from .wire import f32, sat_f32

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


def _advance(x: Vec, rate: Vec, dt: float) -> Vec:
    """x + rate * dt on the axes where both are finite (the others are left as they are),
    saturated to the float32 range: a huge acceleration target integrated every loop must
    not grow the target past what POSITION_TARGET_LOCAL_NED (float32) can carry."""
    return tuple(
        sat_f32(a + r * dt) if a == a and r == r else a  # type: ignore[return-value]  # tuple() over 3 components: mypy sees tuple[float, ...]
        for a, r in zip(x, rate)
    )


#: GCS_MAVLINK_Copter::sane_vel_or_acc_vector: a velocity component above this (m/s) or NaN
#: makes the target invalid.
SANE_VELOCITY = 1000.0
_TARGET_FRAMES = (
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
)
_BODY_FRAMES = (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)


def _sane(v: Vec) -> bool:
    return all(c == c and abs(c) <= SANE_VELOCITY for c in v)


def _f32_vec(v: Vec) -> Vec:
    return (f32(v[0]), f32(v[1]), f32(v[2]))


class _Guided(Behaviour):
    """GUIDED with a pos / vel / acc target, with ArduPilot's GUID_TIMEOUT handling.

    As mode_guided.cpp, every loop between targets the position target is advanced by the
    velocity target and the velocity target by the acceleration target; after GUID_TIMEOUT
    velocity and acceleration are zeroed, so the vehicle holds the advanced position.
    """

    name = "guided"

    def __init__(self, vehicle: ArduPilotVehicle, external: ExternalSetpoint) -> None:
        self._v = vehicle
        self._ext = external
        self._stopped: Setpoint | None = None
        self._target_at = math.nan  # received_at of the target being advanced
        self._current: Setpoint = external.setpoint

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        ext = self._ext
        if ext.received_at != self._target_at:  # a new target: start from it
            self._target_at = ext.received_at
            self._current = ext.setpoint
        timeout = self._v.params["GUID_TIMEOUT"]
        sp = self._current
        if self._v.t - ext.received_at <= timeout:
            self._stopped = None
            out = sp
            self._current = Setpoint(
                position=_advance(sp.position, sp.velocity, dt),
                velocity=_advance(sp.velocity, sp.acceleration, dt),
                acceleration=sp.acceleration,
                yaw=sp.yaw,
                yaw_rate=sp.yaw_rate,
            )
            return out
        if ext.has_position:
            # Velocity / acceleration zeroed: hold the (advanced) position target.
            if self._stopped is None:
                self._stopped = Setpoint(
                    position=nan_to(sp.position, est.position), velocity=ZERO, yaw=sp.yaw
                )
            return self._stopped
        # No position in the target: brake to zero velocity, then hold where we stopped.
        if self._stopped is None:
            vx, vy, vz = est.velocity
            if vx * vx + vy * vy + vz * vz > 0.01:
                return Setpoint(velocity=ZERO, yaw=sp.yaw)
            self._stopped = Setpoint.hold(est.position, sp.yaw)
        return self._stopped


class ArduPilotVehicle(SimVehicle):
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

    def __init__(self, cfg) -> None:
        self.mode: int = C.STABILIZE
        self.external = ExternalSetpoint()
        self._guided_stop_logged = False  # log the first refused target only
        super().__init__(cfg)
        if "MAV_SYSID" not in cfg.params:
            self.params.set("MAV_SYSID", cfg.system_id)
        if "MOT_THST_HOVER" not in cfg.params:
            self.params.set("MOT_THST_HOVER", cfg.airframe.hover_thrust)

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
    @property
    def mode_name(self) -> str:
        return copter_mode_name(self.mode)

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

    # ------------------------------------------------------------------ mode machine
    def _behaviour_for(self, mode: int) -> Behaviour:
        est = self.estimate()
        p = self.params
        if mode == C.LAND:
            high = p["LAND_SPEED_HIGH"] or p["WPNAV_SPEED_DN"]
            return Land(
                est.position, est.yaw, p["LAND_SPEED"] / 100.0, high / 100.0, p["LAND_ALT_LOW"] / 100.0
            )
        if mode == C.RTL:
            home = self.home_local if self.home_local is not None else est.position
            high = p["LAND_SPEED_HIGH"] or p["WPNAV_SPEED_DN"]
            return ReturnToLaunch(
                est,
                home,
                RtlConfig(
                    return_height=p["RTL_ALT"] / 100.0,
                    cruise_speed=(p["RTL_SPEED"] or p["WPNAV_SPEED"]) / 100.0,
                    climb_speed=p["WPNAV_SPEED_UP"] / 100.0,
                    land_speed=p["LAND_SPEED"] / 100.0,
                    fast_descent_speed=high / 100.0,
                    slow_below=p["LAND_ALT_LOW"] / 100.0,
                ),
            )
        # Every other simulated mode holds position (no RC: pilot sticks are centred).
        if self.landed:
            return Idle(est.position, est.yaw)
        return Hold(est.position, est.yaw)

    def _mode_refusal(self, mode: int) -> str | None:
        try:
            mode = C(mode)
        except ValueError:
            return "unknown mode"
        if mode not in _SIMULATED_MODES:
            return "mode not available in the simulator"
        # mode.cpp set_mode(): ignore_checks = !motors->armed() -- disarmed, any mode is
        # accepted and the arming checks catch a missing position estimate.
        if self.armed and mode in _GPS_MODES and not self.gps_fix:
            return "requires position"
        return None

    def request_mode(self, mode: int, reason: str = "command") -> int:
        refusal = self._mode_refusal(mode)
        if refusal:
            self.statustext(
                M.MAV_SEVERITY_WARNING, f"Mode change to {copter_mode_name(mode)} failed: {refusal}"[:50]
            )
            self._log(f"mode change to {copter_mode_name(mode)} refused: {refusal}")
            return MAV_RESULT_FAILED
        if int(mode) == self.mode:
            # Copter's set_mode(): the mode is unchanged, nothing to do (the behaviour, the
            # takeoff in progress and the last GUIDED target are kept).
            return MAV_RESULT_ACCEPTED
        self._set_mode(int(mode), reason)
        return MAV_RESULT_ACCEPTED

    def _set_mode(self, mode: int, reason: str, behaviour: Behaviour | None = None) -> None:
        old = self.mode
        self.mode = mode
        self.behaviour = behaviour or self._behaviour_for(mode)
        self.external.received_at = -math.inf  # a new GUIDED session starts without a target
        if mode != old:
            self.log_mode_change(copter_mode_name(old), copter_mode_name(mode), reason)

    # ------------------------------------------------------------------ commands
    def handle_command(self, command: int, p: Sequence[float], msg, link: VehicleLink) -> int:
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm_disarm(p)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            return self._cmd_takeoff(p)
        if command == M.MAV_CMD_NAV_LAND:
            return self.request_mode(C.LAND)
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.request_mode(C.RTL)
        if command == M.MAV_CMD_DO_SET_MODE:
            return self.request_mode(int(param(p[1], -1)))
        if command == M.MAV_CMD_DO_CHANGE_SPEED:
            speed = param(p[1], -1.0)
            if speed > 0:
                self.params.set("WPNAV_SPEED", speed * 100.0)
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    def handle_set_mode_message(self, base_mode: int, custom_mode: int) -> int:
        return self.request_mode(int(custom_mode))

    def arming_blockers(self) -> list[str]:
        blockers = []
        if self.params["ARMING_CHECK"] != 0:
            blockers = super().arming_blockers()
            if self.mode in _GPS_MODES and not self.gps_fix:
                blockers.insert(0, "Need Position Estimate")
        if self.mode in _NOT_ARMABLE:
            blockers.append("Mode not armable")
        return blockers

    def _after_arm(self) -> None:
        self.behaviour = self._behaviour_for(self.mode)
        self._announce_home()

    def _cmd_takeoff(self, p: Sequence[float]) -> int:
        height = param(p[6], 0.0)
        reason = None
        if self.mode != C.GUIDED:
            reason = "not in GUIDED"
        elif not self.armed:
            reason = "not armed"
        elif not self.landed:
            reason = "already flying"
        elif height <= 0:
            reason = "bad altitude"
        if reason:
            self._log(f"takeoff refused: {reason}")
            return MAV_RESULT_FAILED
        est = self.estimate()
        params = self.params
        base_z = self.home_local[2] if self.home_local is not None else float(est.position[2])
        target_z = min(base_z - height, float(est.position[2]))
        # Spool-up still to go, then the throttle slew from 0 to hover (takeoff.cpp).
        spool_left = max(0.0, params["MOT_SPOOL_TIME"] - (self.t - self.armed_at))
        lift_delay = params["MOT_THST_HOVER"] * params["TKOFF_SLEW_TIME"]
        self.behaviour = ArduPilotTakeoff(
            est.position, target_z, est.yaw, spool_left, lift_delay, self._z_limits()
        )
        self._log(f"takeoff to {height:.1f} m")
        return MAV_RESULT_ACCEPTED

    def _z_limits(self) -> ShapeLimits:
        p = self.params
        return ShapeLimits(
            speed=p["WPNAV_SPEED_UP"] / 100.0,
            accel=p["WPNAV_ACCEL_Z"] / 100.0,
            jerk=p["PSC_JERK_Z"],
            speed_down=p["WPNAV_SPEED_DN"] / 100.0,
        )

    def _xy_limits(self) -> ShapeLimits:
        p = self.params
        return ShapeLimits(
            speed=p["WPNAV_SPEED"] / 100.0, accel=p["WPNAV_ACCEL"] / 100.0, jerk=p["PSC_JERK_XY"]
        )

    def landed_state(self) -> int:
        """GCS_MAVLINK_Copter::landed_state(): land_complete, then is_landing(), then
        is_taking_off() (GUIDED: the takeoff sub-mode until the climb is complete)."""
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self._landing():
            return M.MAV_LANDED_STATE_LANDING
        if isinstance(self.behaviour, ArduPilotTakeoff) and not self.behaviour.done:
            return M.MAV_LANDED_STATE_TAKEOFF
        return M.MAV_LANDED_STATE_IN_AIR

    def _landing(self) -> bool:
        return self.mode == C.LAND or (
            self.mode == C.RTL and isinstance(self.behaviour, ReturnToLaunch) and self.behaviour.landing
        )

    # ------------------------------------------------------------------ guided targets
    def handle_position_target(self, target: RawTarget, frame: int) -> None:
        """GCS_Mavlink.cpp handle_message_set_position_target_local_ned (Copter 4.6 / 4.7).

        The type_mask is read per group -- one ignore bit among X/Y/Z ignores the position,
        likewise velocity and acceleration (MAVLINK_SET_POS_TYPE_MASK_*_IGNORE) -- and the
        groups used must be one of position, velocity (+ acceleration), position + velocity
        (+ acceleration) or acceleration. Anything else, an unsupported frame, FORCE_SET
        with the acceleration used, or a velocity with a NaN or a component above 1000 m/s
        (sane_vel_or_acc_vector) calls ``mode_guided.init(true)``: the vehicle stops (zero
        velocity and acceleration target) and holds. ArduPilot takes a NaN / infinite
        position or acceleration as it comes; the simulator stops on those too rather than
        fly them. Body frames are rotated by the yaw in float32, offsets added to the
        current position.
        """
        if self.mode != C.GUIDED or not self.armed or self.landed:
            return  # ArduPilot ignores targets until airborne in GUIDED
        # A target during the takeoff climb supersedes the takeoff (ArduPilot switches the
        # GUIDED sub-mode at once; DroneKit's docs warn about exactly this).
        if frame not in _TARGET_FRAMES:
            return self._guided_stop("coordinate frame unsupported")
        if target.force and not target.acc_ignored:
            return self._guided_stop("force inputs are not supported")
        est = self.estimate()
        body = frame in _BODY_FRAMES
        pos = vel = acc = NAN_VEC
        if not target.pos_ignored:
            pos = target.position
            if body:
                pos = _f32_vec(rotate_yaw(pos, est.yaw))
            if frame != MAV_FRAME_LOCAL_NED:
                pos = _f32_vec(add(pos, est.position))
            if not finite(pos):
                return self._guided_stop("position not finite")
        if not target.vel_ignored:
            vel = target.velocity
            if not _sane(vel):
                return self._guided_stop("velocity NaN or above 1000 m/s")
            if body:
                vel = rotate_yaw(vel, est.yaw)
        if not target.acc_ignored:
            acc = target.acceleration
            if body:
                acc = _f32_vec(rotate_yaw(acc, est.yaw))
            if not finite(acc):
                return self._guided_stop("acceleration not finite")
        yaw = target.yaw if math.isfinite(target.yaw) else math.nan
        yaw_rate = target.yaw_rate if math.isfinite(target.yaw_rate) else math.nan
        has_pos, has_vel, has_acc = (not target.pos_ignored, not target.vel_ignored, not target.acc_ignored)
        if has_pos and not has_vel and not has_acc:
            # Position-only target: AC_PosControl::input_pos_xyz shapes the move at WPNAV
            # speeds from the controller's current kinematic state; a re-sent target only
            # moves the goal (mode_guided.cpp set_destination -> pos_control_run).
            self._set_external(pos, NAN_VEC, NAN_VEC, yaw, yaw_rate)
            self.external.received_at = math.inf  # position targets do not time out
            yaw = yaw if math.isfinite(yaw) else est.yaw
            if isinstance(self.behaviour, ShapedPosition):
                self.behaviour.retarget(pos, yaw)
            else:
                start = self.setpoint.position if finite(self.setpoint.position) else est.position
                start_vel = self.setpoint.velocity if finite(self.setpoint.velocity) else est.velocity
                self.behaviour = ShapedPosition(
                    start, start_vel, pos, yaw, self._xy_limits(), self._z_limits()
                )
            return
        if not (has_vel or (has_acc and not has_pos)):
            # position + acceleration without velocity, or nothing at all
            return self._guided_stop("no valid combination of position, velocity, acceleration")
        self._set_external(pos, vel, acc, yaw, yaw_rate)
        if not isinstance(self.behaviour, _Guided):
            self.behaviour = _Guided(self, self.external)

    def _set_external(self, pos: Vec, vel: Vec, acc: Vec, yaw: float, yaw_rate: float) -> None:
        ext = self.external
        ext.setpoint = Setpoint(position=pos, velocity=vel, acceleration=acc, yaw=yaw, yaw_rate=yaw_rate)
        ext.received_at = self.t
        ext.has_position = finite(pos)

    def _guided_stop(self, why: str) -> None:
        """``copter.mode_guided.init(true)``: velaccel control with zero velocity and
        acceleration targets -- brake and hold (mode_guided.cpp init / hold_position)."""
        if not self._guided_stop_logged:
            self._guided_stop_logged = True
            self._log(f"guided target refused ({why}): stopping")
        self._set_external(NAN_VEC, ZERO, ZERO, math.nan, math.nan)
        if not isinstance(self.behaviour, _Guided):
            self.behaviour = _Guided(self, self.external)

    # ------------------------------------------------------------------ stream requests
    def handle_other(self, msg, link: VehicleLink) -> None:
        if msg.get_type() == "REQUEST_DATA_STREAM" and msg.target_system == self.system_id:
            groups = (
                list(STREAM_GROUPS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
            )
            for group in groups:
                for msg_id in STREAM_GROUPS.get(group, []):
                    if msg.start_stop and msg.req_message_rate > 0:
                        link.streams.set_interval(msg_id, 1.0 / msg.req_message_rate, self.t)
                    else:
                        link.streams.set_interval(msg_id, None, self.t)

    # ------------------------------------------------------------------ per-step logic
    def on_gps_fix(self) -> None:
        self._announce_home()

    def _announce_home(self) -> None:
        # ArduPilot sends HOME_POSITION and GPS_GLOBAL_ORIGIN when they are set or change.
        for builder in (telemetry.home_position, telemetry.gps_global_origin):
            msg = builder(self)
            if msg is not None:
                self.broadcast(msg)

    def update_logic(self, dt: float) -> None:
        if isinstance(self.behaviour, ArduPilotTakeoff) and self.behaviour.done:
            self.behaviour = Hold(self.behaviour.target, self.body.state.yaw)
            self._log("takeoff complete")
        elif isinstance(self.behaviour, GoTo) and self.behaviour.done:
            self.behaviour = Hold(self.behaviour.target, self.behaviour.yaw)
        if isinstance(self.behaviour, Idle) and self.armed and not self.landed:
            self.behaviour = self._behaviour_for(self.mode)
        if self.armed and self.landed:
            if self._landing() and self.airborne_since_arm:
                # mode_land.cpp: disarm once land_complete and the motors have spooled
                # down to ground idle (MOT_SPOOL_TIME).
                if self.t - self.landed_at >= self.params["MOT_SPOOL_TIME"]:
                    self.set_armed(False, "landed")
            elif self.t - max(self.armed_at, self.landed_at) >= self.params["DISARM_DELAY"] > 0:
                self.set_armed(False, "auto disarm (DISARM_DELAY)")
