"""The flavor-neutral state and per-step update of a simulated vehicle: physics, navigation
estimate, controller, land detector, battery, GPS / home / origin, arming state, links,
telemetry streams, injected faults and the truth snapshot.

:class:`companion.sim.vehicle.SimVehicle` adds the inbound message handling on top; the
flavors (:mod:`companion.sim.px4`, :mod:`companion.sim.ardupilot`) override the hooks.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.link import UdpLink

from .. import telemetry
from ..battery import Battery
from ..behaviours import Behaviour, Estimate, Idle
from ..controller import ControlGains, PositionController, Setpoint
from ..environment import NavNoise, Wind
from ..geo import GeoPoint, LocalProjection
from ..params import ParamDef, ParamEncoding, ParamStore
from ..physics import GRAVITY, UP, Quadrotor, wrap_pi
from ..streams import StreamSchedule
from ..vec3 import Vec, add, finite, scale, vec
from .records import TruthState, VehicleConfig, VehicleLink

log = logging.getLogger("companion.sim")


class VehicleCore:
    """The state and physics step of a simulated autopilot; see module docstring."""

    FLAVOR = "generic"
    AUTOPILOT = mav.MAV_AUTOPILOT_GENERIC
    PREARM_BIT_PRESENT = True  # SYS_STATUS: PREARM_CHECK also in present/enabled (flavors say)
    COMPONENT_ID = mav.MAV_COMP_ID_AUTOPILOT1
    PARAM_ENCODING = ParamEncoding.C_CAST
    LAND_DETECT_TIME = 0.5  # s on the ground before "landed"
    #: LOCAL_POSITION_NED before the GPS origin exists (PX4 yes, ArduPilot no).
    LOCAL_POSITION_BEFORE_ORIGIN = False
    #: GLOBAL_POSITION_INT (zeros) before the GPS fix (ArduPilot yes, PX4 no).
    GLOBAL_POSITION_BEFORE_FIX = False

    def __init__(self, cfg: VehicleConfig) -> None:
        self.cfg = cfg
        self.name = cfg.name
        self.system_id = cfg.system_id
        self.airframe = cfg.airframe
        rng = random.Random(cfg.seed)
        self.rng = rng
        self.body = Quadrotor(cfg.airframe, position=(0.0, 0.0, 0.0), yaw=cfg.yaw)
        self.wind = Wind(cfg.wind, random.Random(rng.random()))
        self.noise = NavNoise(cfg.noise, random.Random(rng.random()))
        self.params = ParamStore(self.param_defs(), self.PARAM_ENCODING)
        for name, value in cfg.params.items():
            if not self.params.set(name, value):
                raise ValueError(f"{self.FLAVOR}: unknown parameter {name!r}")
        self.controller = PositionController(self.control_gains())
        self.params.on_change(self._on_param_change)
        self.links: list[VehicleLink] = []

        self.t = 0.0
        self.armed = False
        self.armed_at = 0.0
        self.airborne_since_arm = False
        self.landed = True
        self._contact_time = 0.0
        self._air_time = 0.0
        self.landed_at = 0.0
        self.failsafe: str | None = None

        self.gps_fix = False
        self.projection: LocalProjection | None = None
        self.home: GeoPoint | None = None
        self.home_local: Vec | None = None
        self.home_yaw = 0.0

        self.battery = Battery()
        self.est_pos: Vec = self.body.state.position
        self.est_vel: Vec = self.body.state.velocity
        self.behaviour: Behaviour = Idle(self.est_pos, cfg.yaw)
        self.setpoint = Setpoint.hold(self.est_pos, cfg.yaw)
        self._yaw_hold = cfg.yaw
        self._idle_thrust = scale(UP, cfg.airframe.idle_thrust_accel)
        self._logged_once: set = set()
        self.boot_time = 0.0  # simulated time of this boot (time_boot_ms counts from it)
        self.down_until: float | None = None  # power-cycling: silent, motors off, until then
        self.nav_offset: Vec = (0.0, 0.0, 0.0)  # a GPS jump the estimator accepted, m NED

    # ================================================================== flavor hooks
    def param_defs(self) -> Sequence[ParamDef]:
        return []

    def control_gains(self) -> ControlGains:
        return ControlGains(hover_thrust=self.airframe.hover_thrust)

    def stream_rates(self, kind: str) -> dict[int, float]:
        return {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0}

    def heartbeat_fields(self) -> tuple[int, int, int]:
        raise NotImplementedError

    @property
    def mode_name(self) -> str:
        raise NotImplementedError

    def autopilot_version(self) -> mav.MAVLink_message:
        raise NotImplementedError

    def control_setpoint(self, sp: Setpoint) -> Setpoint:
        """The setpoint the position controller actually flies for ``sp`` (flavor hook: PX4
        replaces one its PositionControl would reject by its failsafe setpoint)."""
        return sp

    def update_logic(self, dt: float) -> None:
        """Mode machine, failsafes, auto-disarm: runs every physics step before control."""

    def arming_blockers(self) -> list[str]:
        """Reasons arming would be refused now (empty list = armable)."""
        blockers = []
        if self.home is None:
            blockers.append("no home position (waiting for GPS fix)")
        if self.battery.remaining <= self.battery_critical():
            blockers.append("battery critically low")
        return blockers

    def battery_critical(self) -> float:
        return 0.07

    def on_gps_fix(self) -> None:
        """Called once when the GPS gets its first fix (origin and home are set)."""

    def on_param_change(self, name: str, value: float) -> None:
        """A parameter changed (flavor hook, after the controller gains were refreshed)."""

    # ================================================================== links
    def add_link(self, link: UdpLink, kind: str) -> VehicleLink:
        vl = VehicleLink(link, kind, StreamSchedule(self.stream_rates(kind), start=self.t))
        self.links.append(vl)
        return vl

    def send(self, vl: VehicleLink, msg: mav.MAVLink_message) -> None:
        vl.link.send(msg)

    def broadcast(self, msg: mav.MAVLink_message) -> None:
        for vl in self.links:
            vl.link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self.broadcast(mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    # ================================================================== state changes
    def _log(self, text: str) -> None:
        log.info("%s (%s sys %d) t=%.2f: %s", self.name, self.FLAVOR, self.system_id, self.t, text)

    def set_armed(self, armed: bool, reason: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        if armed:
            self.armed_at = self.t
            self.airborne_since_arm = False
            self.controller.reset()
        else:
            self.set_failsafe(None)
        self._log(f"{'ARMED' if armed else 'DISARMED'} ({reason})")
        self.statustext(
            mav.MAV_SEVERITY_INFO,
            "Armed by external command"
            if armed and reason == "command"
            else ("Armed" if armed else f"Disarmed: {reason}"),
        )

    def set_failsafe(self, failsafe: str | None) -> None:
        if failsafe != self.failsafe:
            self.failsafe = failsafe
            if failsafe:
                self._log(f"FAILSAFE: {failsafe}")
                self.statustext(mav.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {failsafe}")
            else:
                self._log("failsafe cleared")

    def log_mode_change(self, old: str, new: str, reason: str) -> None:
        self._log(f"mode {old} -> {new} ({reason})")

    def set_home_here(self) -> None:
        """Home = the current estimated position (PX4 and ArduPilot do this on arming)."""
        if self.projection is None:
            return
        p = (self.est_pos[0], self.est_pos[1], min(self.est_pos[2], self.body.ground_z))
        self.home_local = p
        self.home = self.projection.to_geo(p[0], p[1], p[2])
        self.home_yaw = self.body.state.yaw

    # ================================================================== per-step update
    def estimate(self) -> Estimate:
        return Estimate(self.est_pos, self.est_vel, self.body.state.yaw, self.body.ground_z, self.landed)

    # ================================================================== injected faults
    def power_cycle(self, downtime_s: float) -> None:
        """The autopilot reboots now (a brown-out, a watchdog reset, a reboot command obeyed in
        flight): for ``downtime_s`` it is silent, reads nothing and its motors are off (in the
        air, it falls); then it boots afresh: disarmed, its boot mode, default streams, a new
        GPS fix, time_boot_ms from zero. Parameters survive (they are in flash)."""
        self.down_until = self.t + max(0.0, float(downtime_s))
        self._log(f"power cycle: down for {downtime_s:g} s")

    @property
    def down(self) -> bool:
        return self.down_until is not None

    def _boot_again(self, t: float) -> None:
        body, wind, noise, params, links = self.body, self.wind, self.noise, self.params, self.links
        type(self).__init__(self, self.cfg)  # every piece of autopilot state as at power-on
        self.body, self.wind, self.noise, self.params, self.links = body, wind, noise, params, links
        self.t = self.boot_time = t
        self.est_pos, self.est_vel = body.state.position, body.state.velocity
        self.landed = body.state.on_ground
        self.behaviour = Idle(self.est_pos, body.state.yaw)
        for vl in links:  # the same sockets; the streams a fresh boot sends
            vl.streams = StreamSchedule(self.stream_rates(vl.kind), start=t)
        self._log("booted")

    def gps_jump(self, offset: Vec) -> None:
        """The position estimate jumps by ``offset`` (NED, m) and stays there: a GPS glitch (or
        a spoofer) the estimator accepted. The controller then flies the estimate to its
        setpoint, so the true position moves by -offset."""
        self.nav_offset = add(self.nav_offset, vec(offset))
        self._log(f"GPS jump by {offset}")

    def step(self, t: float, dt: float) -> None:
        if self.down_until is not None:
            if t < self.down_until:
                self.t = t
                self.body.step(self._idle_thrust, self.body.state.yaw, False, self.wind.step(dt), dt)
                return
            self._boot_again(t)
        self.t = t
        s = self.body.state
        wind = self.wind.step(dt)
        if self.noise.active:
            (ex, ey, ez), (evx, evy, evz) = self.noise.step(dt)
            px, py, pz = s.position
            vx, vy, vz = s.velocity
            self.est_pos = (px + ex, py + ey, pz + ez)
            self.est_vel = (vx + evx, vy + evy, vz + evz)
        else:
            self.est_pos, self.est_vel = s.position, s.velocity
        if self.nav_offset != (0.0, 0.0, 0.0):
            self.est_pos = add(self.est_pos, self.nav_offset)
        if not self.gps_fix and t - self.boot_time >= self.cfg.gps_delay:
            self._acquire_gps()
        self._update_land_detector(dt)
        self.update_logic(dt)

        est = self.estimate()
        sp = self.control_setpoint(self.behaviour.setpoint(est, dt))
        self.setpoint = sp
        if math.isfinite(sp.yaw):
            self._yaw_hold = wrap_pi(sp.yaw)
        elif math.isfinite(sp.yaw_rate):
            # Wrapped so that a huge (finite float32) yaw rate cannot grow it without bound.
            self._yaw_hold = wrap_pi(self._yaw_hold + sp.yaw_rate * dt)

        motors = self.armed
        if self.armed and (not self.landed or self._wants_climb(sp)):
            thrust = self.controller.update(sp, self.est_pos, self.est_vel, s.acceleration, dt)
            if not finite(thrust):
                # Last line of defence (the flavors refuse what could cause this): never let
                # a NaN reach the physics, hover-level thrust straight up instead.
                self._log_once("controller output not finite; integrators reset")
                self.controller.reset()
                thrust = scale(UP, GRAVITY)
        else:
            # Landed: motors idle (or stopped), nothing integrates (PX4 / ArduPilot keep
            # the position-control integrators in reset until takeoff).
            self.controller.reset()
            thrust = self._idle_thrust
        self.body.step(thrust, self._yaw_hold, motors, wind, dt)
        self.battery.step(s.thrust / GRAVITY, self.armed, dt)  # hover thrust is 1 g

    def _log_once(self, text: str) -> None:
        if text not in self._logged_once:
            self._logged_once.add(text)
            log.warning("%s (%s sys %d) t=%.2f: %s", self.name, self.FLAVOR, self.system_id, self.t, text)

    def _wants_climb(self, sp: Setpoint) -> bool:
        z = self.est_pos[2]
        return (
            (math.isfinite(sp.position[2]) and sp.position[2] < z - 0.2)
            or (math.isfinite(sp.velocity[2]) and sp.velocity[2] < -0.1)
            or (math.isfinite(sp.acceleration[2]) and sp.acceleration[2] < -0.3)
        )

    def _acquire_gps(self) -> None:
        self.gps_fix = True
        # The EKF origin is where the vehicle is when the GPS first gets a fix.
        self.projection = LocalProjection(self.cfg.home)
        self.set_home_here()
        assert self.home is not None  # set_home_here, with the projection just made
        self._log(
            f"GPS fix, home {self.home.lat:.7f} {self.home.lon:.7f} {self.home.alt:.1f} m"
            f" (origin of local NED)"
        )
        self.on_gps_fix()

    def _update_land_detector(self, dt: float) -> None:
        contact = self.body.state.on_ground
        if contact:
            self._contact_time += dt
            self._air_time = 0.0
        else:
            self._air_time += dt
            self._contact_time = 0.0
        if self.landed and self._air_time >= 0.1:
            self.landed = False
            if self.armed:
                self.airborne_since_arm = True
            self._log("in air (takeoff detected)")
        elif not self.landed and self._contact_time >= self.LAND_DETECT_TIME:
            self.landed = True
            self.landed_at = self.t
            self._log("landed")

    def landed_state(self) -> int:
        return mav.MAV_LANDED_STATE_ON_GROUND if self.landed else mav.MAV_LANDED_STATE_IN_AIR

    # ================================================================== telemetry
    def emit_telemetry(self, t: float, on_error: Callable[[str, Exception], None] | None = None) -> None:
        """Send the streams due at ``t``. A builder (or the packing of its message) that
        raises skips that one stream this tick and is reported to ``on_error(message name,
        exception)``; without ``on_error`` the exception propagates."""
        if self.down_until is not None:
            return  # powered off: silent
        for vl in self.links:
            for msg_id in vl.streams.due(t):
                builder = telemetry.BUILDERS.get(msg_id)
                if builder is None:
                    continue
                try:
                    msg = builder(self)
                    if msg is not None:
                        vl.link.send(msg)
                except Exception as exc:
                    if on_error is None:
                        raise
                    on_error(telemetry.message_name(msg_id), exc)

    def _on_param_change(self, name: str, value: float) -> None:
        self.controller.configure(self.control_gains())
        self.on_param_change(name, value)

    # ================================================================== snapshot
    def truth(self) -> TruthState:
        s = self.body.state
        proj = self.projection or LocalProjection(self.cfg.home)
        geo = proj.to_geo(*s.position)
        sp = self.setpoint
        a = np.array
        return TruthState(
            time=self.t,
            position=a(s.position),
            velocity=a(s.velocity),
            acceleration=a(s.acceleration),
            roll=s.roll,
            pitch=s.pitch,
            yaw=s.yaw,
            thrust=s.thrust,
            on_ground=s.on_ground,
            geo=geo,
            estimate_position=a(self.est_pos),
            armed=self.armed,
            mode=self.mode_name,
            landed=self.landed,
            failsafe=self.failsafe,
            setpoint_position=a(sp.position),
            setpoint_velocity=a(sp.velocity),
            setpoint_acceleration=a(sp.acceleration),
        )
