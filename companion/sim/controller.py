"""PX4's multicopter position controller (mc_pos_control/PositionControl/PositionControl.cpp).

* position P loop:   v_sp = v_ff + K_p (p_sp - p)              (per axis; NaN = axis free)
* velocity limits:   |v_sp,xy| <= MPC_XY_VEL_MAX, giving the position part priority over the
  feed-forward (ControlMath::constrainXY); -MPC_Z_VEL_MAX_UP <= v_sp,z <= MPC_Z_VEL_MAX_DN
* velocity PID:      a_sp = a_ff + K_v (v_sp - v) + I - K_d a_f  (a_f = the velocity
  derivative low-passed at MPC_VELD_LP, 5 Hz, as mc_pos_control feeds PositionControl)
* acceleration -> thrust (_accelerationControl, MPC_ACC_DECOUPLE = 1): the thrust direction
  is that of (-a_x, -a_y, g) -- gravity assumed for the attitude -- limited to
  MPC_TILTMAX_AIR; the collective makes the vertical acceleration right and is at least
  MPC_THR_MIN. The acceleration setpoint is KINEMATIC (0 at hover).
* thrust limits: vertical thrust has priority but keeps MPC_THR_XY_MARG for horizontal
  control; total thrust <= MPC_THR_MAX.
* integrators: vertical anti-windup while saturated, horizontal tracking anti-reset-windup
  with gain 2 / K_v on the acceleration actually produced; |I_z| <= g.

Offboard setpoints reach this controller unshaped in PX4 v1.14+: mavlink_receiver publishes
SET_POSITION_TARGET_LOCAL_NED as trajectory_setpoint and mc_pos_control hands it to
PositionControl as it is (no flight task, no MPC_ACC_HOR / MPC_JERK_* smoothing: those limit
the trajectories PX4 generates itself in its auto and manual modes, see behaviours.py).
NaN fields are not controlled, exactly like PX4's trajectory_setpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .physics import GRAVITY
from .vec3 import NAN_VEC, ZERO, Vec, vec

_nan = math.nan


@dataclass(frozen=True)
class Setpoint:
    """Controller setpoint in local NED; NaN components are not controlled."""

    position: Vec = NAN_VEC
    velocity: Vec = NAN_VEC
    acceleration: Vec = NAN_VEC  # kinematic, m/s^2 (0 at hover)
    yaw: float = _nan
    yaw_rate: float = _nan

    @classmethod
    def hold(cls, position, yaw: float = _nan) -> Setpoint:
        return cls(position=vec(position), velocity=ZERO, yaw=yaw)


@dataclass
class ControlGains:
    """Gains and limits, named after the PX4 parameters they mirror."""

    # Defaults: PX4's (multicopter_position_control_gain_params.yaml, _limits_params.yaml,
    # multicopter_position_control_params.yaml).
    pos_p_xy: float = 0.95  # MPC_XY_P
    pos_p_z: float = 1.0  # MPC_Z_P
    vel_p_xy: float = 1.8  # MPC_XY_VEL_P_ACC
    vel_i_xy: float = 0.4  # MPC_XY_VEL_I_ACC
    vel_d_xy: float = 0.2  # MPC_XY_VEL_D_ACC
    vel_p_z: float = 4.0  # MPC_Z_VEL_P_ACC
    vel_i_z: float = 2.0  # MPC_Z_VEL_I_ACC
    vel_d_z: float = 0.0  # MPC_Z_VEL_D_ACC
    vel_max_xy: float = 12.0  # MPC_XY_VEL_MAX
    vel_max_up: float = 3.0  # MPC_Z_VEL_MAX_UP
    vel_max_down: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN, fraction of full thrust
    thr_max: float = 1.0  # MPC_THR_MAX
    hover_thrust: float = 0.5  # MPC_THR_HOVER: full thrust = g / hover_thrust
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG, normalized thrust kept for xy control
    vel_deriv_lp_hz: float = 5.0  # MPC_VELD_LP, velocity-derivative low pass (0 = off)


def _nan_add(a: float, b: float) -> float:
    """a + b where both are finite, whichever is finite otherwise (NaN if neither)."""
    if a != a:
        return b
    if b != b:
        return a
    return a + b


def _constrain_xy(v0x: float, v0y: float, v1x: float, v1y: float, limit: float):
    """ControlMath::constrainXY: v0 + v1 limited to ``limit``, v0 (position part) first."""
    sx, sy = v0x + v1x, v0y + v1y
    if math.hypot(sx, sy) <= limit:
        return sx, sy
    n0, n1 = math.hypot(v0x, v0y), math.hypot(v1x, v1y)
    if n0 >= limit or n1 < 1e-3:
        return (v0x * limit / n0, v0y * limit / n0) if n0 > 1e-9 else (0.0, 0.0)
    if n0 < 1e-3:
        return v1x * limit / n1, v1y * limit / n1
    ux, uy = v1x / n1, v1y / n1
    m = ux * v0x + uy * v0y
    c = n0 * n0 - limit * limit
    k = -m + math.sqrt(m * m - c)
    return v0x + ux * k, v0y + uy * k


def px4_setpoint_valid(sp: Setpoint) -> bool:
    """Would PX4's PositionControl accept ``sp``? (PositionControl.cpp, v1.14/1.15: update()
    returns ``_inputValid() && _acc_sp.isAllFinite() && _thr_sp.isAllFinite()``).

    _inputValid: every axis needs a position, velocity or acceleration setpoint, and x and y
    come in pairs (a position with only x, as a hostile probe sent, is invalid: it does not
    fly x and leave y alone). PX4 passes +-inf through from MAVLink; its float math turns an
    infinite horizontal position or velocity (ControlMath::constrainXY normalises inf / inf)
    or any infinite acceleration into a NaN acceleration / thrust, which update() reports as
    a failure too. Vertically an infinite position or velocity is clamped to
    MPC_Z_VEL_MAX_UP/DN like any other (unless both are infinite with opposite signs: NaN).
    The caller then flies MulticopterPositionControl's failsafe setpoint instead."""
    p, v, a = sp.position, sp.velocity, sp.acceleration
    for i in range(3):
        if not (math.isfinite(p[i]) or math.isfinite(v[i]) or math.isfinite(a[i])):
            return False
    for x in (p, v, a):
        if math.isfinite(x[0]) != math.isfinite(x[1]):
            return False
    if any(math.isinf(c) for c in (p[0], p[1], v[0], v[1], a[0], a[1], a[2])):
        return False
    if math.isinf(p[2]) and math.isinf(v[2]) and (p[2] > 0) != (v[2] > 0):
        return False
    return True


#: MulticopterPositionControl::generateFailsafeSetpoint with a valid velocity estimate
#: (always, here): "stop and wait" -- zero velocity on all axes, nothing else controlled.
PX4_FAILSAFE_SETPOINT = Setpoint(velocity=ZERO)


class PositionController:
    """One vehicle's position controller; call :meth:`update` every physics step."""

    def __init__(self, gains: ControlGains) -> None:
        self.configure(gains)
        self.vel_int = [0.0, 0.0, 0.0]
        self._acc_f = [0.0, 0.0, 0.0]  # low-passed velocity derivative (D term input)
        # Last internal setpoints (for telemetry / inspection).
        self.vel_sp: Vec = ZERO
        self.acc_sp: Vec = ZERO
        self.thrust_sp: Vec = (0.0, 0.0, -GRAVITY)

    def configure(self, gains: ControlGains) -> None:
        """Take new gains (e.g. after a parameter change); keeps the integrator."""
        self.gains = gains
        self._full = GRAVITY / gains.hover_thrust  # specific thrust at normalized thrust 1
        self._tilt_max = gains.tilt_max

    def reset(self) -> None:
        self.vel_int[0] = self.vel_int[1] = self.vel_int[2] = 0.0
        self._acc_f[0] = self._acc_f[1] = self._acc_f[2] = 0.0

    def update(self, sp: Setpoint, pos: Vec, vel: Vec, acc: Vec, dt: float) -> Vec:
        """Specific-thrust vector (NED, m/s^2) that tracks ``sp`` from the estimate: PX4's
        PositionControl::update, its three stages in turn."""
        g = self.gains
        af = self._acc_f
        k_lp = 1.0 - math.exp(-2.0 * math.pi * g.vel_deriv_lp_hz * dt) if g.vel_deriv_lp_hz > 0 else 1.0
        for i in range(3):
            af[i] += k_lp * (acc[i] - af[i])
        vel_sp = self._position_control(sp, pos)
        vel_err, acc_sp = self._velocity_control(sp, vel, vel_sp)
        tx, ty, tz = self._acceleration_control(acc_sp, vel_err)
        self._integrate(vel_err, acc_sp, tx, ty, dt)
        self.vel_sp = tuple(v if v == v else vel[i] for i, v in enumerate(vel_sp))  # type: ignore[assignment]  # tuple() over 3 components: mypy sees tuple[float, ...]
        self.acc_sp = (acc_sp[0], acc_sp[1], acc_sp[2])
        full = self._full
        self.thrust_sp = (tx * full, ty * full, tz * full)
        return self.thrust_sp

    def _position_control(self, sp: Setpoint, pos: Vec) -> list[float]:
        """_positionControl: P on position added to the velocity feed-forward, limited."""
        g = self.gains
        kp = (g.pos_p_xy, g.pos_p_xy, g.pos_p_z)
        vel_pos = [kp[i] * (sp.position[i] - pos[i]) for i in range(3)]
        vel_sp = [_nan_add(sp.velocity[i], vel_pos[i]) for i in range(3)]
        if vel_sp[0] == vel_sp[0] and vel_sp[1] == vel_sp[1]:
            p0x = vel_pos[0] if vel_pos[0] == vel_pos[0] else 0.0
            p0y = vel_pos[1] if vel_pos[1] == vel_pos[1] else 0.0
            vel_sp[0], vel_sp[1] = _constrain_xy(p0x, p0y, vel_sp[0] - p0x, vel_sp[1] - p0y, g.vel_max_xy)
        if vel_sp[2] == vel_sp[2]:
            vel_sp[2] = min(max(vel_sp[2], -g.vel_max_up), g.vel_max_down)
        return vel_sp

    def _velocity_control(
        self, sp: Setpoint, vel: Vec, vel_sp: list[float]
    ) -> tuple[list[float], list[float]]:
        """_velocityControl: PID added to the acceleration feed-forward. (velocity error,
        acceleration setpoint)."""
        g = self.gains
        kv = (g.vel_p_xy, g.vel_p_xy, g.vel_p_z)
        kd = (g.vel_d_xy, g.vel_d_xy, g.vel_d_z)
        vi, af = self.vel_int, self._acc_f
        vel_err = [vel_sp[i] - vel[i] for i in range(3)]
        acc_sp = []
        for i in range(3):
            a = _nan_add(sp.acceleration[i], kv[i] * vel_err[i] + vi[i] - kd[i] * af[i])
            acc_sp.append(a if a == a else 0.0)
        return vel_err, acc_sp

    def _acceleration_control(self, acc_sp: list[float], vel_err: list[float]) -> tuple[float, float, float]:
        """_accelerationControl, in normalized thrust (1 = full thrust): the tilt limit, the
        vertical anti-windup (on ``vel_err``, in place) and vertical priority."""
        g = self.gains
        hover = g.hover_thrust
        bx, by, bz = -acc_sp[0], -acc_sp[1], GRAVITY
        n = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / n, by / n, bz / n
        if bz < math.cos(self._tilt_max):  # ControlMath::limitTilt
            sxy = math.hypot(bx, by)
            bz = math.cos(self._tilt_max)
            k = math.sin(self._tilt_max) / sxy
            bx, by = bx * k, by * k
        collective = (acc_sp[2] * (hover / GRAVITY) - hover) / bz
        collective = min(collective, -g.thr_min)
        tx, ty, tz = bx * collective, by * collective, bz * collective  # NED, tz < 0 = up

        if (tz >= -g.thr_min and vel_err[2] == vel_err[2] and vel_err[2] >= 0.0) or (
            tz <= -g.thr_max and vel_err[2] == vel_err[2] and vel_err[2] <= 0.0
        ):
            vel_err[2] = 0.0  # vertical anti-windup
        # Vertical priority, keeping a horizontal margin.
        txy = math.hypot(tx, ty)
        t_max2 = g.thr_max * g.thr_max
        allocated_xy = min(txy, g.thr_xy_margin)
        tz = max(tz, -math.sqrt(max(t_max2 - allocated_xy * allocated_xy, 0.0)))
        txy_max = math.sqrt(max(t_max2 - tz * tz, 0.0))
        if txy > txy_max:
            tx, ty = tx * txy_max / txy, ty * txy_max / txy
        return tx, ty, tz

    def _integrate(self, vel_err: list[float], acc_sp: list[float], tx: float, ty: float, dt: float) -> None:
        """The velocity integral, with horizontal anti-reset-windup on the acceleration
        actually produced."""
        g = self.gains
        hover = g.hover_thrust
        kv0 = g.vel_p_xy
        ki = (g.vel_i_xy, g.vel_i_xy, g.vel_i_z)
        vi = self.vel_int
        prod_x, prod_y = tx * (GRAVITY / hover), ty * (GRAVITY / hover)
        if acc_sp[0] * acc_sp[0] + acc_sp[1] * acc_sp[1] > prod_x * prod_x + prod_y * prod_y:
            lim_x, lim_y = prod_x, prod_y
        else:
            lim_x, lim_y = acc_sp[0], acc_sp[1]
        ex, ey, ez = ((e if e == e else 0.0) for e in vel_err)
        arw = 2.0 / kv0
        if vel_err[0] == vel_err[0]:
            ex -= arw * (acc_sp[0] - lim_x)
        if vel_err[1] == vel_err[1]:
            ey -= arw * (acc_sp[1] - lim_y)
        vi[0] += ki[0] * ex * dt
        vi[1] += ki[1] * ey * dt
        vi[2] = max(-GRAVITY, min(GRAVITY, vi[2] + ki[2] * ez * dt))
