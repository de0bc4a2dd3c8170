"""Setpoint generators for the autonomous flight modes (takeoff, hold, land, go-to, RTL).

These stand in for PX4's flight tasks and ArduPilot's mode controllers: each turns the
vehicle's estimate into a :class:`~companion.sim.controller.Setpoint` every physics step.
They are deliberately simple (constant-speed "carrot" along straight lines) but keep the
properties clients observe: the climb / descent / cruise speeds set by parameters, where
the vehicle ends up, and when the manoeuvre is done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.constants import GRAVITY

from .controller import Setpoint
from .vec3 import NAN_VEC, ZERO, Vec, add, norm, scale, sub, vec


@dataclass
class Estimate:
    """What a behaviour may look at: the navigation estimate and the ground level."""

    position: Vec
    velocity: Vec
    yaw: float
    ground_z: float  # z of the ground below the vehicle (local NED)
    landed: bool


class Behaviour:
    name = "behaviour"
    done = False

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:  # pragma: no cover - abstract
        raise NotImplementedError


class Idle(Behaviour):
    """On the ground, motors at idle (or off): hold where we are."""

    name = "idle"

    def __init__(self, position: Vec, yaw: float) -> None:
        self._sp = Setpoint.hold(position, yaw)

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        return self._sp


class Hold(Behaviour):
    """Hold a fixed position (PX4 Hold / POSCTL with centred sticks, ArduPilot LOITER)."""

    name = "hold"

    def __init__(self, position: Vec, yaw: float) -> None:
        self.position = vec(position)
        self._sp = Setpoint.hold(self.position, yaw)

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        return self._sp


class GoTo(Behaviour):
    """Fly a straight line to ``target``: a moving position setpoint with matching velocity
    feed-forward, whose speed ramps up and down with ``accel`` (a trapezoidal profile, so
    the vehicle does not overshoot the end point), then hold there."""

    name = "goto"

    def __init__(
        self,
        start: Vec,
        target: Vec,
        speed: float,
        yaw: float,
        vertical_speed: float | None = None,
        accel: float = 2.0,
    ) -> None:
        self.target = vec(target)
        self._point = vec(start)
        self._speed = max(0.1, speed)
        self._vspeed = vertical_speed
        self._accel = accel
        self._v = 0.0  # current speed of the moving setpoint
        self._yaw = yaw

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        delta = sub(self.target, self._point)
        dist = norm(delta)
        speed = self._speed
        if self._vspeed is not None and dist > 1e-9 and abs(delta[2]) > 1e-9:
            # Keep the path straight but slow down to respect a vertical speed limit.
            speed = min(speed, self._vspeed * dist / abs(delta[2]))
        v = min(speed, self._v + self._accel * dt, math.sqrt(2.0 * self._accel * dist))
        step = v * dt
        if dist <= step or dist < 1e-6:
            self._point, self._v, vel, acc = self.target, 0.0, ZERO, ZERO
        else:
            direction = scale(delta, 1.0 / dist)
            # Feed-forward of the profile's own acceleration (speeding up / braking).
            acc = scale(direction, (v - self._v) / dt)
            self._point, self._v = add(self._point, scale(direction, step)), v
            vel = scale(direction, v)
        if vel == ZERO and norm(sub(est.position, self.target)) < 0.3:
            self.done = True
        return Setpoint(position=self._point, velocity=vel, acceleration=acc, yaw=self._yaw)

    @property
    def yaw(self) -> float:
        """The commanded heading (the hold that follows keeps it)."""
        return self._yaw


class Takeoff(GoTo):
    """Climb vertically from the current position to ``target_z`` at ``climb_speed``."""

    name = "takeoff"

    def __init__(self, position: Vec, target_z: float, climb_speed: float, yaw: float) -> None:
        start = vec(position)
        super().__init__(start, (start[0], start[1], float(target_z)), climb_speed, yaw)


class Land(Behaviour):
    """Hold x/y, descend at the land speed (faster while high up), until landed."""

    name = "land"

    def __init__(
        self, position: Vec, yaw: float, land_speed: float, fast_speed: float, slow_below: float
    ) -> None:
        self._xy = (float(position[0]), float(position[1]))
        self._yaw = yaw
        self._land_speed = land_speed
        self._fast_speed = max(fast_speed, land_speed)
        self._slow_below = slow_below  # height above ground where the final descent starts

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        height = est.ground_z - float(est.position[2])
        speed = self._land_speed if height <= self._slow_below else self._fast_speed
        if est.landed:
            self.done = True
        return Setpoint(
            position=(self._xy[0], self._xy[1], math.nan),
            velocity=(0.0, 0.0, speed),
            acceleration=NAN_VEC,
            yaw=self._yaw,
        )


@dataclass
class RtlConfig:
    return_height: float  # m above home
    cruise_speed: float
    climb_speed: float
    land_speed: float
    fast_descent_speed: float
    slow_below: float


class ReturnToLaunch(Behaviour):
    """Climb to the return height (never descend), fly home, land."""

    name = "rtl"

    def __init__(self, est: Estimate, home: Vec, cfg: RtlConfig) -> None:
        self._home = vec(home)
        self._cfg = cfg
        z_return = min(float(est.position[2]), self._home[2] - cfg.return_height)
        above = (est.position[0], est.position[1], z_return)
        self._phase: Behaviour = GoTo(est.position, above, cfg.climb_speed, est.yaw)
        self._phase_name = "climb"
        self._z_return = z_return
        self._yaw = est.yaw

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        if self._phase.done:
            if self._phase_name == "climb":
                target = (self._home[0], self._home[1], self._z_return)
                self._phase = GoTo(est.position, target, self._cfg.cruise_speed, self._yaw)
                self._phase_name = "return"
            elif self._phase_name == "return":
                c = self._cfg
                self._phase = Land(est.position, self._yaw, c.land_speed, c.fast_descent_speed, c.slow_below)
                self._phase_name = "land"
            else:
                self.done = True
        return self._phase.setpoint(est, dt)

    @property
    def landing(self) -> bool:
        return self._phase_name == "land"


@dataclass
class ExternalSetpoint:
    """The last setpoint received over MAVLink (offboard / guided), and when."""

    setpoint: Setpoint = field(default_factory=Setpoint)
    received_at: float = -math.inf
    has_position: bool = False


# ---------------------------------------------------------------------- kinematic shaping
def _sqrt_controller(error: float, p: float, second_ord_lim: float) -> float:
    """ArduPilot's sqrt_controller (AP_Math/control.cpp): linear near zero, then the
    speed from which ``second_ord_lim`` stops the error exactly (magnitude, error >= 0)."""
    if second_ord_lim <= 0.0 or p <= 0.0:
        return error * p if p > 0.0 else math.sqrt(2.0 * max(second_ord_lim, 0.0) * error)
    linear = second_ord_lim / (p * p)
    if error > linear:
        return math.sqrt(2.0 * second_ord_lim * (error - linear / 2.0))
    return error * p


@dataclass
class ShapeLimits:
    """Speed / acceleration / jerk limits of one axis group (m, s)."""

    speed: float  # horizontal: any direction; vertical: climbing
    accel: float
    jerk: float
    speed_down: float | None = None  # vertical only: descending (default = speed)


class _Shaper:
    """ArduPilot's shape_pos_vel_accel on a group of axes (xy or z), keeping its own
    kinematic state: the target may move every loop without restarting the motion."""

    def __init__(self, pos, vel, acc, limits: ShapeLimits) -> None:
        self.p, self.v, self.a = list(pos), list(vel), list(acc)
        self.limits = limits

    def step(self, target, dt: float) -> None:
        lim = self.limits
        n = len(self.p)
        err = [target[i] - self.p[i] for i in range(n)]
        dist = math.sqrt(sum(e * e for e in err))
        kpa = lim.jerk / lim.accel
        kpv = kpa / 4.0  # AC_PosControl: position shaping at a quarter of the accel loop
        speed = _sqrt_controller(dist, kpv, lim.accel)
        if n == 1 and err[0] > 0.0 and lim.speed_down is not None:
            speed = min(speed, lim.speed_down)  # NED: +z is down
        else:
            speed = min(speed, lim.speed)
        v_target = [e / dist * speed if dist > 1e-9 else 0.0 for e in err]
        v_err = [v_target[i] - self.v[i] for i in range(n)]
        v_err_n = math.sqrt(sum(e * e for e in v_err))
        acc = min(_sqrt_controller(v_err_n, kpa, lim.jerk), lim.accel)
        a_target = [e / v_err_n * acc if v_err_n > 1e-9 else 0.0 for e in v_err]
        step = lim.jerk * dt
        for i in range(n):
            da = max(-step, min(step, a_target[i] - self.a[i]))
            self.a[i] += da
            self.v[i] += self.a[i] * dt
            self.p[i] += self.v[i] * dt

    def stopped_at(self, target, tol: float = 0.02) -> bool:
        return (
            math.sqrt(sum((target[i] - self.p[i]) ** 2 for i in range(len(self.p)))) < tol
            and math.sqrt(sum(v * v for v in self.v)) < 0.05
        )


class ShapedPosition(Behaviour):
    """Position target flown through a kinematic shaper, as ArduPilot Copter's GUIDED
    position control does (mode_guided.cpp -> AC_PosControl::input_pos_xyz): horizontal
    WPNAV_SPEED / WPNAV_ACCEL / PSC_JERK_XY, vertical WPNAV_SPEED_UP / _DN / WPNAV_ACCEL_Z /
    PSC_JERK_Z. The shaper keeps its position, velocity and acceleration, so a target
    re-sent (or moved) at 20 Hz is flown smoothly instead of restarting from rest."""

    name = "shaped_position"

    def __init__(
        self, start: Vec, start_vel: Vec, target: Vec, yaw: float, xy: ShapeLimits, z: ShapeLimits
    ) -> None:
        self.target = vec(target)
        self.yaw = yaw
        self._xy = _Shaper(start[:2], start_vel[:2], (0.0, 0.0), xy)
        self._z = _Shaper(start[2:], start_vel[2:], (0.0,), z)

    def retarget(self, target: Vec, yaw: float) -> None:
        self.target, self.yaw = vec(target), yaw

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        t = self.target
        self._xy.step(t[:2], dt)
        self._z.step(t[2:], dt)
        xy, z = self._xy, self._z
        self.done = xy.stopped_at(t[:2]) and z.stopped_at(t[2:])
        return Setpoint(
            position=(xy.p[0], xy.p[1], z.p[0]),
            velocity=(xy.v[0], xy.v[1], z.v[0]),
            acceleration=(xy.a[0], xy.a[1], z.a[0]),
            yaw=self.yaw,
        )


class ArduPilotTakeoff(Behaviour):
    """Copter's GUIDED takeoff (mode.cpp / takeoff.cpp auto_takeoff_run): the motors spool up
    for MOT_SPOOL_TIME, then the throttle is slewed up over TKOFF_SLEW_TIME (0 -> full)
    until the vehicle lifts (hover throttle); then the altitude target is shaped up to the
    takeoff altitude at WPNAV_SPEED_UP / WPNAV_ACCEL_Z / PSC_JERK_Z."""

    name = "takeoff"

    def __init__(
        self, position: Vec, target_z: float, yaw: float, spool_time: float, lift_delay: float, z: ShapeLimits
    ) -> None:
        self.target = (float(position[0]), float(position[1]), float(target_z))
        self._yaw = yaw
        self._wait = spool_time + lift_delay
        self._z = _Shaper((float(position[2]),), (0.0,), (0.0,), z)
        self._ground = Setpoint.hold(position, yaw)

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        if self._wait > 0.0:
            self._wait -= dt
            return self._ground  # on the ground: spooling up / throttle slew
        self._z.step(self.target[2:], dt)
        z = self._z
        # auto_takeoff_complete: 90 % of the climb and the climb rate below 10 % of max.
        start = self._ground.position[2]
        climbed = (start - z.p[0]) >= 0.9 * (start - self.target[2])
        if climbed and abs(z.v[0]) < 0.1 * z.limits.speed:
            self.done = True
        return Setpoint(
            position=(self.target[0], self.target[1], z.p[0]),
            velocity=(0.0, 0.0, z.v[0]),
            acceleration=(0.0, 0.0, z.a[0]),
            yaw=self._yaw,
        )


class Px4Takeoff(GoTo):
    """PX4's AUTO.TAKEOFF as mc_pos_control runs it (Takeoff/Takeoff.cpp): the motors spool
    up for COM_SPOOLUP_TIME after arming, then the upward velocity limit ramps linearly
    over MPC_TKO_RAMP_T from -g / MPC_Z_VEL_P_ACC (pressing down: thrust from zero) to
    MPC_TKO_SPEED. The vehicle lifts when the limit passes zero, accelerates with the
    ramp's slope and climbs at MPC_TKO_SPEED to the takeoff altitude, slowing down at the
    same rate near it."""

    name = "takeoff"

    def __init__(
        self,
        position: Vec,
        target_z: float,
        climb_speed: float,
        yaw: float,
        spoolup_left: float,
        ramp_time: float,
        vel_p_z: float,
    ) -> None:
        start = vec(position)
        v0 = GRAVITY / max(vel_p_z, 0.01)  # |_takeoff_ramp_vz_init|
        if ramp_time > 0:
            slope = (climb_speed + v0) / ramp_time
            delay = spoolup_left + v0 / slope  # until the upward limit passes zero
        else:
            slope, delay = 4.0, spoolup_left  # no ramp: MPC_ACC_UP_MAX-like
        super().__init__(start, (start[0], start[1], float(target_z)), climb_speed, yaw, accel=slope)
        self._delay = delay

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        if self._delay > 0.0:
            self._delay -= dt
            return Setpoint.hold(self._point, self._yaw)
        sp = super().setpoint(est, dt)
        # navigator: the takeoff is reached on altitude (NAV_MC_ALT_RAD), not on x/y.
        self.done = self._point == self.target and abs(float(est.position[2]) - self.target[2]) < 0.3
        return sp


class Brake(Behaviour):
    """PX4 position mode with centred sticks (FlightTaskManualAcceleration, MPC_POS_MODE 4):
    the velocity setpoint decays to zero at MPC_ACC_HOR (vertically at MPC_ACC_DOWN_MAX /
    MPC_ACC_UP_MAX), the vehicle coasts while it brakes, then holds the position where it
    stopped."""

    name = "brake"

    def __init__(self, est: Estimate, accel_xy: float, accel_z: float) -> None:
        self._v = list(est.velocity)
        self._yaw = est.yaw
        self._ax, self._az = accel_xy, accel_z
        self._hold: Setpoint | None = None

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        if self._hold is not None:
            return self._hold
        vx, vy, vz = self._v
        sxy = math.hypot(vx, vy)
        if sxy > 0.0:
            k = max(0.0, sxy - self._ax * dt) / sxy
            vx, vy = vx * k, vy * k
        vz = math.copysign(max(0.0, abs(vz) - self._az * dt), vz)
        self._v = [vx, vy, vz]
        if vx == vy == vz == 0.0 and norm(est.velocity) < 0.3:
            self._hold = Setpoint.hold(est.position, self._yaw)
            self.done = True
            return self._hold
        return Setpoint(velocity=(vx, vy, vz), yaw=self._yaw)
