"""Quadrotor translational dynamics driven by collective thrust and attitude.

Model (NED, SI):

    p' = v
    v' = T * u + g - k_d * (v - w)

* ``T`` is the collective specific thrust (thrust force / mass, m/s^2), bounded by
  ``[idle, T_max]`` while the motors run; ``T_max = g / hover_thrust``.
* ``u`` is the unit thrust direction, i.e. minus the body z axis. The attitude loop is
  modelled as PX4's cascade sees it from outside: a P loop on the tilt error
  (``attitude_p``, MC_ROLL_P / MC_PITCH_P 6.5 in mc_att_control_params.c) gives a tilt-rate
  command limited to ``tilt_rate_max`` (MC_ROLLRATE_MAX / MC_PITCHRATE_MAX 220 deg/s); the
  achieved rate follows it with the rate loop's first-order lag ``rate_tau``. That is a
  second-order tilt response (about 9 rad/s, damping 0.7 with the defaults) instead of an
  instant or first-order attitude, which is what makes a real vehicle lag a fast
  trajectory. ``T`` follows its command with a first-order motor lag (``thrust_tau``). Yaw
  follows its command with a rate-limited first-order lag; it does not affect translation.
* ``g = [0, 0, +GRAVITY]`` (:data:`companion.constants.GRAVITY`) and linear drag ``k_d``
  acts on the air-relative velocity (``w`` is the wind velocity).
* Ground contact at ``z = ground_z`` (the vehicle's home altitude): the vehicle cannot sink
  below it; while pressed onto it, it stands still (no sliding, no bounce).

Integrated with semi-implicit Euler at the fleet's physics rate (>= 200 Hz). Vectors are
tuples of floats (see :mod:`.vec3` for why).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.constants import GRAVITY

from .vec3 import ZERO, Vec

UP: Vec = (0.0, 0.0, -1.0)


def wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class AirframeParams:
    """Physical parameters of the simulated quadrotor.

    The defaults are PX4's SIH quadcopter (src/modules/simulation/simulator_sih/
    sih_params.yaml): 1 kg (SIH_MASS), four 5 N rotors (SIH_T_MAX, ~2 g of thrust, so hover
    at about half thrust), motor time constant 0.05 s (SIH_T_TAU) and first-order drag
    1 N/(m/s) (SIH_KDV), i.e. 1 1/s per kg. The rate-loop lag follows from SIH's inertia
    (SIH_IXX 0.025 kg m^2, arm 0.2 m: ~2 N m of roll authority) and PX4's rate gain
    (MC_ROLLRATE_P 0.15): bandwidth ~ 0.15 * 2 / 0.025 = 12 rad/s, so ~0.08 s.
    """

    hover_thrust: float = 0.5  # fraction of full thrust that hovers -> T_max = g / 0.5
    idle_thrust: float = 0.05  # fraction of full thrust with motors armed at idle
    attitude_p: float = 6.5  # 1/s, tilt error -> tilt rate (MC_ROLL_P, MC_PITCH_P)
    tilt_rate_max: float = math.radians(220.0)  # rad/s (MC_ROLLRATE_MAX, MC_PITCHRATE_MAX)
    rate_tau: float = 0.08  # s, rate loop + rotor response to a rate command
    thrust_tau: float = 0.05  # s, collective (motor) response time constant (SIH_T_TAU)
    drag: float = 1.0  # 1/s, linear drag on air-relative velocity (SIH_KDV / SIH_MASS)
    yaw_tau: float = 0.2  # s
    yaw_rate_max: float = math.radians(120.0)  # rad/s

    @property
    def max_thrust_accel(self) -> float:
        return GRAVITY / self.hover_thrust

    @property
    def idle_thrust_accel(self) -> float:
        return self.idle_thrust * self.max_thrust_accel


@dataclass
class BodyState:
    """True state of one vehicle (what a motion-capture system would see)."""

    position: Vec = ZERO
    velocity: Vec = ZERO
    acceleration: Vec = ZERO  # kinematic
    thrust_dir: Vec = UP  # unit vector along the thrust = -body z
    thrust: float = 0.0  # collective specific thrust, m/s^2
    yaw: float = 0.0
    yaw_rate: float = 0.0
    on_ground: bool = True
    tilt_rate: Vec = ZERO  # angular velocity turning the thrust direction (rad/s, NED)
    roll: float = 0.0
    pitch: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0


def roll_pitch_from(thrust_dir: Vec, yaw: float) -> tuple[float, float]:
    """Roll and pitch (ZYX Euler) of a body whose -z axis is ``thrust_dir`` at ``yaw``.

    For R = Rz(yaw) Ry(pitch) Rx(roll) the body z axis is R[:, 2]; rotated back by -yaw it
    is [sin(pitch) cos(roll), -sin(roll), cos(pitch) cos(roll)].
    """
    zx, zy, zz = -thrust_dir[0], -thrust_dir[1], -thrust_dir[2]
    c, s = math.cos(yaw), math.sin(yaw)
    bx = c * zx + s * zy
    by = -s * zx + c * zy
    roll = math.atan2(-by, math.hypot(bx, zz))
    pitch = math.atan2(bx, zz)
    return roll, pitch


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) for ZYX Euler angles, the order MAVLink ATTITUDE_QUATERNION uses."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class Quadrotor:
    """Translational quadrotor model with attitude/thrust lag and ground contact."""

    def __init__(
        self, params: AirframeParams, position: Vec = ZERO, yaw: float = 0.0, ground_z: float = 0.0
    ) -> None:
        self.params = params
        self.ground_z = float(ground_z)
        x, y, z = (float(c) for c in position)
        on_ground = z >= self.ground_z - 1e-6
        if on_ground:
            z = self.ground_z
        self.state = BodyState(position=(x, y, z), yaw=float(yaw), on_ground=on_ground)
        self._dt = -1.0
        self._k_rate = self._k_thr = 0.0

    def step(self, thrust_cmd: Vec, yaw_cmd: float, motors_on: bool, wind: Vec, dt: float) -> None:
        """Advance by ``dt`` with a commanded specific-thrust vector (NED, m/s^2)."""
        p = self.params
        s = self.state
        if dt != self._dt:  # exact discretisation of the first-order lags
            self._dt = dt
            self._k_rate = 1.0 - math.exp(-dt / p.rate_tau)
            self._k_thr = 1.0 - math.exp(-dt / p.thrust_tau)

        ux, uy, uz = s.thrust_dir
        if motors_on:
            fx, fy, fz = thrust_cmd
            mag = math.sqrt(fx * fx + fy * fy + fz * fz)
            if mag > 1e-6:
                cx, cy, cz = fx / mag, fy / mag, fz / mag
            else:
                cx, cy, cz = UP
            mag = min(max(mag, p.idle_thrust_accel), p.max_thrust_accel)
        else:
            mag = 0.0
            cx, cy, cz = UP if s.on_ground else (ux, uy, uz)

        ux, uy, uz = self._turn_thrust_direction((ux, uy, uz), (cx, cy, cz), motors_on, dt)
        thrust = s.thrust + self._k_thr * (mag - s.thrust)

        if yaw_cmd == yaw_cmd:  # not NaN
            rate = wrap_pi(yaw_cmd - s.yaw) / p.yaw_tau
            yaw_rate = max(-p.yaw_rate_max, min(p.yaw_rate_max, rate))
        else:
            yaw_rate = 0.0
        yaw = wrap_pi(s.yaw + yaw_rate * dt)

        vx, vy, vz = s.velocity
        wx, wy, wz = wind
        kd = p.drag
        ax = thrust * ux - kd * (vx - wx)
        ay = thrust * uy - kd * (vy - wy)
        az = thrust * uz + GRAVITY - kd * (vz - wz)
        vx, vy, vz = vx + ax * dt, vy + ay * dt, vz + az * dt
        px, py, pz = s.position
        px, py, pz = px + vx * dt, py + vy * dt, pz + vz * dt

        if pz >= self.ground_z and (az >= 0.0 or vz >= 0.0):
            # Resting on / hitting the ground: the ground reaction cancels what pushes down,
            # and friction holds the skids (a quadrotor does not slide on its legs).
            pz = self.ground_z
            vx = vy = vz = 0.0
            ax = ay = az = 0.0
            s.on_ground = True
        else:
            s.on_ground = False

        s.position = (px, py, pz)
        s.velocity = (vx, vy, vz)
        s.acceleration = (ax, ay, az)
        s.thrust_dir = (ux, uy, uz)
        s.thrust = thrust
        s.yaw, s.yaw_rate = yaw, yaw_rate
        roll, pitch = roll_pitch_from(s.thrust_dir, yaw)
        s.roll_rate = (roll - s.roll) / dt
        s.pitch_rate = (pitch - s.pitch) / dt
        s.roll, s.pitch = roll, pitch

    def _turn_thrust_direction(self, u: Vec, cmd: Vec, motors_on: bool, dt: float) -> Vec:
        """Second-order tilt response: rate command from the tilt error (P, rate-limited),
        achieved rate lagging it by ``rate_tau``; ``u`` is turned by that rate."""
        p = self.params
        s = self.state
        if not motors_on and s.on_ground:
            s.tilt_rate = ZERO  # standing on its legs: level, not turning
            return UP
        ux, uy, uz = u
        cx, cy, cz = cmd
        # Rotation vector from u to the command: axis u x c, angle atan2(|u x c|, u . c).
        ax, ay, az = uy * cz - uz * cy, uz * cx - ux * cz, ux * cy - uy * cx
        sin_a = math.sqrt(ax * ax + ay * ay + az * az)
        angle = math.atan2(sin_a, ux * cx + uy * cy + uz * cz)
        if motors_on and sin_a > 1e-9:
            rate = min(p.attitude_p * angle, p.tilt_rate_max) / sin_a
            wx, wy, wz = ax * rate, ay * rate, az * rate
        else:
            wx = wy = wz = 0.0
        k = self._k_rate if motors_on else 1.0
        ox, oy, oz = s.tilt_rate
        ox, oy, oz = ox + k * (wx - ox), oy + k * (wy - oy), oz + k * (wz - oz)
        s.tilt_rate = (ox, oy, oz)
        # du/dt = omega x u
        ux += (oy * uz - oz * uy) * dt
        uy += (oz * ux - ox * uz) * dt
        uz += (ox * uy - oy * ux) * dt
        n = math.sqrt(ux * ux + uy * uy + uz * uz)
        return ux / n, uy / n, uz / n
