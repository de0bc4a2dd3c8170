"""Telemetry message builders: vehicle state -> MAVLink message (or None if unavailable).

Builders read the vehicle's navigation *estimate* (truth plus the configured noise), like
an autopilot reports its EKF output, except where a message is defined as raw sensor data
(GPS_RAW_INT). Anything position-related is withheld until the vehicle has a GPS fix and
therefore a local origin, as PX4 and ArduPilot do.

Every integer goes through :func:`~companion.sim.wire.clamp_int` and every float that can
come from a client (setpoints, home) through :func:`~companion.sim.wire.sat_f32` before it
is packed: pymavlink raises on a value that does not fit its field, where the autopilots'
C casts would merely wrap. Commands and setpoints that could push a field out of range are
refused where they arrive; this is the second line.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.setpoint import MAV_FRAME_LOCAL_NED, LocalSetpoint, type_mask_for

from .battery import Battery
from .controller import Setpoint
from .geo import GeoPoint, LocalProjection
from .physics import AirframeParams, Quadrotor, quaternion_from_euler
from .vec3 import Vec, vec
from .wire import INT16, INT32, UINT16, clamp_int, sat_f32


class VehicleView(Protocol):
    """What the builders read of a vehicle (:class:`companion.sim.vehicle.SimVehicle` is one):
    a protocol, so that this module does not import the vehicle that imports it."""

    AUTOPILOT: int
    PREARM_BIT_PRESENT: bool
    LOCAL_POSITION_BEFORE_ORIGIN: bool
    GLOBAL_POSITION_BEFORE_FIX: bool
    t: float
    boot_time: float
    armed: bool
    gps_fix: bool
    battery: Battery
    body: Quadrotor
    airframe: AirframeParams
    projection: LocalProjection | None
    home: GeoPoint | None
    home_local: Vec | None
    home_yaw: float
    est_pos: Vec
    est_vel: Vec
    setpoint: Setpoint

    def heartbeat_fields(self) -> tuple[int, int, int]: ...
    def battery_critical(self) -> float: ...
    def arming_blockers(self) -> list[str]: ...
    def landed_state(self) -> int: ...
    def autopilot_version(self) -> mav.MAVLink_message: ...


Builder = Callable[[VehicleView], mav.MAVLink_message | None]

# MAV_SYS_STATUS_SENSOR bits the simulator reports.
S = mav
SENSOR_GYRO = S.MAV_SYS_STATUS_SENSOR_3D_GYRO
SENSOR_ACCEL = S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
SENSOR_MAG = S.MAV_SYS_STATUS_SENSOR_3D_MAG
SENSOR_BARO = S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
SENSOR_GPS = S.MAV_SYS_STATUS_SENSOR_GPS
SENSOR_RATE_CTRL = S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
SENSOR_ATT_CTRL = S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
SENSOR_YAW_CTRL = S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
SENSOR_Z_CTRL = S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
SENSOR_XY_CTRL = S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
SENSOR_MOTORS = S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
SENSOR_AHRS = S.MAV_SYS_STATUS_AHRS
SENSOR_BATTERY = S.MAV_SYS_STATUS_SENSOR_BATTERY
SENSOR_PREARM = S.MAV_SYS_STATUS_PREARM_CHECK

SENSORS_ALWAYS_OK = (
    SENSOR_GYRO
    | SENSOR_ACCEL
    | SENSOR_MAG
    | SENSOR_BARO
    | SENSOR_RATE_CTRL
    | SENSOR_ATT_CTRL
    | SENSOR_YAW_CTRL
    | SENSOR_Z_CTRL
    | SENSOR_XY_CTRL
    | SENSOR_MOTORS
    | SENSOR_AHRS
)
SENSORS_PRESENT = SENSORS_ALWAYS_OK | SENSOR_GPS | SENSOR_BATTERY | SENSOR_PREARM


def message_name(msg_id: int) -> str:
    """The MAVLink name of a message id (for logs and FleetStats), or the id as text."""
    cls = mav.mavlink_map.get(msg_id)
    return getattr(cls, "msgname", None) or str(msg_id)


def _ms(v: VehicleView) -> int:
    """time_boot_ms: since this boot (a power cycle restarts it)."""
    return int((v.t - v.boot_time) * 1000) & 0xFFFFFFFF


def _us(v: VehicleView) -> int:
    return int((v.t - v.boot_time) * 1e6)


def _e7(deg: float) -> int:
    """Degrees as the int32 degE7 of MAVLink's lat / lon fields."""
    return clamp_int(deg * 1e7, INT32)


def _mm(m: float) -> int:
    return clamp_int(m * 1000.0, INT32)


def _cms(v: float) -> int:
    """m/s as the int16 cm/s of GLOBAL_POSITION_INT's velocities."""
    return clamp_int(v * 100.0, INT16)


def _cdeg(yaw: float) -> int:
    """A heading (rad) in centidegrees 0..35999 (uint16)."""
    return clamp_int(math.degrees(yaw) % 360.0 * 100, UINT16) % 36000 if yaw == yaw else 0


def heartbeat(v: VehicleView) -> mav.MAVLink_message:
    base_mode, custom_mode, system_status = v.heartbeat_fields()
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR, v.AUTOPILOT, base_mode, custom_mode, system_status, 3
    )


def sys_status(v: VehicleView) -> mav.MAVLink_message:
    health = SENSORS_ALWAYS_OK
    if v.gps_fix:
        health |= SENSOR_GPS
    if v.battery.remaining > v.battery_critical():
        health |= SENSOR_BATTERY
    if not v.arming_blockers():
        health |= SENSOR_PREARM
    b = v.battery
    present = SENSORS_PRESENT if v.PREARM_BIT_PRESENT else SENSORS_PRESENT & ~SENSOR_PREARM
    return mav.MAVLink_sys_status_message(
        present,
        present,
        health,
        150,
        clamp_int(b.voltage * 1000, UINT16),
        clamp_int(b.current * 100, INT16),
        clamp_int(b.remaining * 100, (0, 100)),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def extended_sys_state(v: VehicleView) -> mav.MAVLink_message:
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, v.landed_state())


def attitude(v: VehicleView) -> mav.MAVLink_message:
    s = v.body.state
    return mav.MAVLink_attitude_message(_ms(v), s.roll, s.pitch, s.yaw, s.roll_rate, s.pitch_rate, s.yaw_rate)


def attitude_quaternion(v: VehicleView) -> mav.MAVLink_message:
    s = v.body.state
    q = quaternion_from_euler(s.roll, s.pitch, s.yaw)
    return mav.MAVLink_attitude_quaternion_message(
        _ms(v), q[0], q[1], q[2], q[3], s.roll_rate, s.pitch_rate, s.yaw_rate, (0, 0, 0, 0)
    )


def local_position_ned(v: VehicleView) -> mav.MAVLink_message | None:
    # PX4 sends vehicle_local_position from boot (EKF2 has a local frame before the GPS
    # origin); ArduPilot only once the EKF origin is set (send_local_position).
    if v.projection is None and not v.LOCAL_POSITION_BEFORE_ORIGIN:
        return None
    p, vel = v.est_pos, v.est_vel
    return mav.MAVLink_local_position_ned_message(_ms(v), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def global_position_int(v: VehicleView) -> mav.MAVLink_message | None:
    if v.projection is None:
        if not v.GLOBAL_POSITION_BEFORE_FIX:
            return None
        # ArduPilot's send_global_position_int ignores get_location()'s result and sends
        # its (zero-initialised) location anyway.
        vel = v.est_vel
        return mav.MAVLink_global_position_int_message(
            _ms(v), 0, 0, 0, 0, _cms(vel[0]), _cms(vel[1]), _cms(vel[2]), _cdeg(v.body.state.yaw)
        )
    p, vel = v.est_pos, v.est_vel
    geo = v.projection.to_geo(p[0], p[1], p[2])
    home_alt = v.home.alt if v.home is not None else v.projection.origin.alt
    return mav.MAVLink_global_position_int_message(
        _ms(v),
        _e7(geo.lat),
        _e7(geo.lon),
        _mm(geo.alt),
        _mm(geo.alt - home_alt),
        _cms(vel[0]),
        _cms(vel[1]),
        _cms(vel[2]),
        _cdeg(v.body.state.yaw),
    )


def gps_raw_int(v: VehicleView) -> mav.MAVLink_message:
    if not v.gps_fix or v.projection is None:
        return mav.MAVLink_gps_raw_int_message(_us(v), mav.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 9999, 9999, 0, 0, 3)
    p, vel = v.est_pos, v.est_vel
    geo = v.projection.to_geo(p[0], p[1], p[2])
    ground = math.hypot(vel[0], vel[1])
    cog = _cdeg(math.atan2(vel[1], vel[0]))
    return mav.MAVLink_gps_raw_int_message(
        _us(v),
        mav.GPS_FIX_TYPE_3D_FIX,
        _e7(geo.lat),
        _e7(geo.lon),
        _mm(geo.alt),
        70,
        110,
        clamp_int(ground * 100, UINT16),
        cog,
        14,
        _mm(geo.alt),
        500,
        800,
        200,
        0,
        0,
    )


def home_position(v: VehicleView) -> mav.MAVLink_message | None:
    if v.home is None or v.home_local is None:
        return None
    h, hl = v.home, v.home_local
    q = quaternion_from_euler(0.0, 0.0, v.home_yaw)
    return mav.MAVLink_home_position_message(
        _e7(h.lat),
        _e7(h.lon),
        _mm(h.alt),
        sat_f32(hl[0]),
        sat_f32(hl[1]),
        sat_f32(hl[2]),
        q,
        0.0,
        0.0,
        0.0,
        _us(v),
    )


def gps_global_origin(v: VehicleView) -> mav.MAVLink_message | None:
    if v.projection is None:
        return None
    o = v.projection.origin
    return mav.MAVLink_gps_global_origin_message(_e7(o.lat), _e7(o.lon), _mm(o.alt), _us(v))


def position_target_local_ned(v: VehicleView) -> mav.MAVLink_message | None:
    if v.projection is None or not v.armed:
        return None
    sp = v.setpoint
    reported = LocalSetpoint(
        position=vec(sp.position),
        velocity=vec(sp.velocity),
        acceleration=vec(sp.acceleration),
        yaw=sp.yaw,
        yaw_rate=sp.yaw_rate,
    )
    mask = type_mask_for(reported)
    p = [sat_f32(c) if math.isfinite(c) else 0.0 for c in sp.position]
    vel = [sat_f32(c) if math.isfinite(c) else 0.0 for c in sp.velocity]
    acc = [sat_f32(c) if math.isfinite(c) else 0.0 for c in sp.acceleration]
    yaw = sat_f32(sp.yaw) if math.isfinite(sp.yaw) else 0.0
    yaw_rate = sat_f32(sp.yaw_rate) if math.isfinite(sp.yaw_rate) else 0.0
    return mav.MAVLink_position_target_local_ned_message(
        _ms(v),
        MAV_FRAME_LOCAL_NED,
        mask,
        p[0],
        p[1],
        p[2],
        vel[0],
        vel[1],
        vel[2],
        acc[0],
        acc[1],
        acc[2],
        yaw,
        yaw_rate,
    )


def battery_status(v: VehicleView) -> mav.MAVLink_message:
    b = v.battery
    cells = [clamp_int(b.voltage * 1000 / b.cells, UINT16)] * b.cells + [65535] * (10 - b.cells)
    return mav.MAVLink_battery_status_message(
        0,
        mav.MAV_BATTERY_FUNCTION_ALL,
        mav.MAV_BATTERY_TYPE_LIPO,
        2500,
        cells,
        clamp_int(b.current * 100, INT16),
        clamp_int(b.consumed_mah, INT32),
        -1,
        clamp_int(b.remaining * 100, (0, 100)),
    )


def altitude(v: VehicleView) -> mav.MAVLink_message | None:
    if v.projection is None:
        return None
    z = float(v.est_pos[2])
    amsl = v.projection.origin.alt - z
    home_alt = v.home.alt if v.home is not None else v.projection.origin.alt
    clearance = v.body.ground_z - z
    return mav.MAVLink_altitude_message(_us(v), amsl, amsl, -z, amsl - home_alt, clearance, clearance)


def vfr_hud(v: VehicleView) -> mav.MAVLink_message:
    vel = v.est_vel
    alt = v.projection.origin.alt - float(v.est_pos[2]) if v.projection else 0.0
    s = v.body.state
    throttle = clamp_int(100 * s.thrust / v.airframe.max_thrust_accel, UINT16)
    hdg = _cdeg(s.yaw) // 100
    return mav.MAVLink_vfr_hud_message(
        math.hypot(vel[0], vel[1]), math.hypot(vel[0], vel[1]), hdg, throttle, alt, -float(vel[2])
    )


def system_time(v: VehicleView) -> mav.MAVLink_message:
    return mav.MAVLink_system_time_message(int(time.time() * 1e6), _ms(v))


def timesync_request(v: VehicleView) -> mav.MAVLink_message:
    """A TIMESYNC request (tc1 = 0, ts1 = our clock in ns), as ArduPilot sends every 10 s."""
    return mav.MAVLink_timesync_message(0, int(v.t * 1e9))


def ekf_status_report(v: VehicleView) -> mav.MAVLink_message:
    # ArduPilot's EKF flags: attitude, velocities, positions valid once GPS has a fix.
    flags = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_VERT | mav.EKF_POS_VERT_ABS
    if v.gps_fix:
        flags |= (
            mav.EKF_VELOCITY_HORIZ
            | mav.EKF_POS_HORIZ_REL
            | mav.EKF_POS_HORIZ_ABS
            | mav.EKF_PRED_POS_HORIZ_REL
            | mav.EKF_PRED_POS_HORIZ_ABS
        )
    return mav.MAVLink_ekf_status_report_message(flags, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)


def autopilot_version(v: VehicleView) -> mav.MAVLink_message:
    return v.autopilot_version()


BUILDERS: dict[int, Builder] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mav.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mav.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mav.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mav.MAVLINK_MSG_ID_ALTITUDE: altitude,
    mav.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    mav.MAVLINK_MSG_ID_TIMESYNC: timesync_request,
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}
