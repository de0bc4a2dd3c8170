"""One simulated vehicle: physics, navigation estimate, controller and the flavor-neutral
part of its flight stack (links, streams, parameters, commands common to PX4 and ArduPilot,
land detector, battery, GPS / home / origin).

Flavor subclasses (:mod:`.px4`, :mod:`.ardupilot`) supply the mode machine, the flavor's
commands, refusals and failsafes, and the HEARTBEAT / AUTOPILOT_VERSION contents.

Frames: the vehicle's local NED origin is the point where its GPS got its first fix (it
stands on it at start), so every vehicle has its own origin; ``ground_z`` is 0 there.
All times are simulated seconds since the fleet started.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.link import UdpLink

from . import telemetry
from .behaviours import Behaviour, Estimate, Idle
from .controller import ControlGains, PositionController, Setpoint
from .environment import NavNoise, NoiseSpec, Wind, WindSpec
from .geo import GeoPoint, LocalProjection
from .params import ParamDef, ParamEncoding, ParamStore
from .physics import GRAVITY, UP, AirframeParams, Quadrotor, wrap_pi
from .streams import StreamSchedule
from .targets import RawTarget, raw_position_target
from .vec3 import Vec, add, finite, scale, vec
from .wire import INT32, UINT16, clamp_int, message_id

log = logging.getLogger("companion.sim")

MAV_RESULT_ACCEPTED = mav.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED = mav.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
MAV_RESULT_FAILED = mav.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks / allow in flight

_GLOBAL_FRAMES = (
    mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)


def param(value: float, default: float) -> float:
    """A COMMAND_LONG parameter, with NaN meaning "use the default"."""
    return default if value is None or not math.isfinite(value) else float(value)


@dataclass
class VehicleConfig:
    """Everything a vehicle needs to exist; built by the fleet from a VehicleSpec."""

    index: int
    name: str
    system_id: int
    home: GeoPoint
    gps_delay: float = 0.0  # s of simulated time until the GPS has a fix
    yaw: float = 0.0  # rad, initial heading
    airframe: AirframeParams = field(default_factory=AirframeParams)
    wind: WindSpec = field(default_factory=WindSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    params: Mapping[str, float] = field(default_factory=dict)  # parameter overrides
    seed: int = 0


@dataclass
class Battery:
    """A 4S LiPo whose charge drains with thrust. It only feeds telemetry and arming
    checks: it does not reduce the thrust available."""

    cells: int = 4
    capacity_mah: float = 5000.0
    hover_current: float = 18.0  # A at hover thrust
    consumed_mah: float = 0.0
    current: float = 0.0
    voltage: float = 16.8

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    def step(self, thrust_fraction_of_hover: float, armed: bool, dt: float) -> None:
        self.current = (0.5 + self.hover_current * thrust_fraction_of_hover) if armed else 0.3
        self.consumed_mah += self.current * dt / 3.6
        # Linear 4.2 V .. 3.5 V per cell with a small sag under load.
        self.voltage = self.cells * (3.5 + 0.7 * self.remaining) - 0.01 * self.current


@dataclass(frozen=True)
class TruthState:
    """A consistent snapshot of one vehicle, for tests and tools (not sent on the wire)."""

    time: float
    position: np.ndarray  # true local NED (this vehicle's own origin), m
    velocity: np.ndarray
    acceleration: np.ndarray
    roll: float
    pitch: float
    yaw: float
    thrust: float  # collective specific thrust, m/s^2
    on_ground: bool
    geo: GeoPoint  # true WGS-84 position (before a GPS fix: from the configured home)
    estimate_position: np.ndarray
    armed: bool
    mode: str
    landed: bool
    failsafe: str | None
    setpoint_position: np.ndarray
    setpoint_velocity: np.ndarray
    setpoint_acceleration: np.ndarray


class VehicleLink:
    """A UDP link of a vehicle with its own telemetry stream table."""

    def __init__(self, link: UdpLink, kind: str, streams: StreamSchedule) -> None:
        self.link = link
        self.kind = kind  # "api" (offboard / onboard link) or "gcs"
        self.streams = streams


class SimVehicle:
    """Base class of a simulated autopilot; see module docstring."""

    FLAVOR = "generic"
    AUTOPILOT = mav.MAV_AUTOPILOT_GENERIC
    PREARM_BIT_PRESENT = True  # SYS_STATUS: PREARM_CHECK also in present/enabled (flavors say)
    COMPONENT_ID = mav.MAV_COMP_ID_AUTOPILOT1
    PARAM_ENCODING = ParamEncoding.C_CAST
    UNKNOWN_MESSAGE_RESULT = MAV_RESULT_DENIED  # REQUEST_MESSAGE for a message we lack
    #: Streams SET_MESSAGE_INTERVAL may not change (PX4: HEARTBEAT).
    FIXED_STREAMS: frozenset = frozenset()
    LAND_DETECT_TIME = 0.5  # s on the ground before "landed"
    #: Accept target_system 0 (broadcast) in COMMAND_LONG / COMMAND_INT / PARAM_* (ArduPilot
    #: does; PX4 wants its own system id, see BROADCAST_COMMANDS).
    ACCEPT_BROADCAST = True
    #: Commands accepted with target_system 0, and any target_component, even when
    #: ACCEPT_BROADCAST is False (PX4's evaluate_target_ok).
    BROADCAST_COMMANDS: frozenset = frozenset()
    #: The ``command`` field of the COMMAND_ACK answering a SET_MODE message (None: no ACK).
    SET_MODE_ACK_COMMAND: int | None = mav.MAVLINK_MSG_ID_SET_MODE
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

    def handle_command(self, command: int, p: Sequence[float], msg, link: VehicleLink) -> int:
        """Flavor commands; return a MAV_RESULT."""
        return MAV_RESULT_UNSUPPORTED

    def handle_position_target(self, target: RawTarget, frame: int) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED addressed to us arrived (fields as received:
        each flavor applies its autopilot's rules to NaN, inf and partial type masks)."""

    def control_setpoint(self, sp: Setpoint) -> Setpoint:
        """The setpoint the position controller actually flies for ``sp`` (flavor hook: PX4
        replaces one its PositionControl would reject by its failsafe setpoint)."""
        return sp

    def handle_set_mode_message(self, base_mode: int, custom_mode: int) -> int:
        return MAV_RESULT_UNSUPPORTED

    def handle_other(self, msg, link: VehicleLink) -> None:
        """Flavor-specific messages (e.g. REQUEST_DATA_STREAM)."""

    def update_logic(self, dt: float) -> None:
        """Mode machine, failsafes, auto-disarm: runs every physics step before control."""

    # How this autopilot refuses MAV_CMD_COMPONENT_ARM_DISARM and says so (flavors override).
    ARM_REFUSED_RESULT = MAV_RESULT_FAILED
    BAD_ARM_ACTION_RESULT = MAV_RESULT_FAILED
    ARM_REFUSED_PREFIX = "PreArm: "
    DISARM_REFUSED_TEXT, DISARM_REFUSED_LOG = "Disarm: vehicle is flying", "flying"
    FORCED_DISARM_REASON = "forced"

    def _cmd_arm_disarm(self, p: Sequence[float]) -> int:
        """Arm (checks unless forced with FORCE_MAGIC) or disarm (on the ground unless forced)."""
        action = int(round(param(p[0], -1)))
        forced = int(round(param(p[1], 0))) == FORCE_MAGIC
        if action == 1:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            blockers = [] if forced else self.arming_blockers()
            if blockers:
                self.statustext(mav.MAV_SEVERITY_CRITICAL, f"{self.ARM_REFUSED_PREFIX}{blockers[0]}"[:50])
                self._log(f"arming refused: {'; '.join(blockers)}")
                return self.ARM_REFUSED_RESULT
            self.set_home_here()
            self.set_armed(True, "command")
            self._after_arm()
            return MAV_RESULT_ACCEPTED
        if action == 0:
            if not self.armed:
                return MAV_RESULT_ACCEPTED
            if not self.landed and not forced:
                self.statustext(mav.MAV_SEVERITY_CRITICAL, self.DISARM_REFUSED_TEXT)
                self._log(f"disarm refused: {self.DISARM_REFUSED_LOG}")
                return self.ARM_REFUSED_RESULT
            self.set_armed(False, self.FORCED_DISARM_REASON if forced else "command")
            return MAV_RESULT_ACCEPTED
        return self.BAD_ARM_ACTION_RESULT

    def _after_arm(self) -> None:
        """What the flight stack starts doing once armed (flavors decide)."""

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

    # ================================================================== inbound messages
    def handle(self, msg, vl: VehicleLink) -> None:
        if self.down_until is not None:
            return  # powered off: nothing is read
        mtype = msg.get_type()
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if self._addressed(msg):
                self.handle_position_target(raw_position_target(msg), msg.coordinate_frame)
        elif mtype == "COMMAND_LONG":
            if self._command_addressed(msg):
                p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
                self._dispatch_command(msg.command, p, msg, vl)
        elif mtype == "COMMAND_INT":
            if self._command_addressed(msg):
                # Global frames carry degrees * 1e7 in x / y; hand them on as degrees, in
                # the param5 / param6 slots COMMAND_LONG would use.
                scale = 1e-7 if msg.frame in _GLOBAL_FRAMES else 1.0
                p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * scale, msg.y * scale, msg.z)
                self._dispatch_command(msg.command, p, msg, vl)
        elif mtype == "SET_MODE":
            if msg.target_system == self.system_id:
                result = self.handle_set_mode_message(msg.base_mode, msg.custom_mode)
                if self.SET_MODE_ACK_COMMAND is not None:
                    self._ack(vl, self.SET_MODE_ACK_COMMAND, result, msg)
        elif mtype in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"):
            if self._addressed(msg, broadcast=self.ACCEPT_BROADCAST):
                self._handle_param(mtype, msg, vl)
        elif mtype == "PING":
            if msg.target_system == 0:  # a ping request: answer it to the sender
                self.send(
                    vl,
                    mav.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    ),
                )
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                self.send(vl, mav.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1))
        else:
            self.handle_other(msg, vl)

    def _addressed(self, msg, broadcast: bool = True) -> bool:
        """Is ``msg`` for us? target_system 0 counts only with ``broadcast``."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return (ts == self.system_id or (broadcast and ts == 0)) and tc in (0, self.COMPONENT_ID)

    def _command_addressed(self, msg) -> bool:
        if msg.command in self.BROADCAST_COMMANDS:
            return msg.target_system in (0, self.system_id)
        return self._addressed(msg, broadcast=self.ACCEPT_BROADCAST)

    def _ack(self, vl: VehicleLink, command: int, result: int, msg, progress: int = 0) -> None:
        self.send(
            vl,
            mav.MAVLink_command_ack_message(
                command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    def _dispatch_command(self, command: int, p: Sequence[float], msg, vl: VehicleLink) -> None:
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._cmd_set_message_interval(p, vl)
        elif command == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._cmd_get_message_interval(p, vl)
        elif command == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = message_id(p[0])
            builder = telemetry.BUILDERS.get(msg_id) if msg_id is not None else None
            reply = builder(self) if builder else None
            result = MAV_RESULT_ACCEPTED if reply is not None else self.UNKNOWN_MESSAGE_RESULT
            self._ack(vl, command, result, msg)
            if reply is not None:
                self.send(vl, reply)
            return
        elif command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(vl, command, MAV_RESULT_ACCEPTED, msg)
            self.send(vl, self.autopilot_version())
            return
        else:
            result = self.handle_command(command, p, msg, vl)
        self._ack(vl, command, result, msg)

    def _cmd_get_message_interval(self, p: Sequence[float], vl: VehicleLink) -> int:
        """MESSAGE_INTERVAL echoes the id in a uint16: an id that is NaN, infinite, negative
        or above 65535 cannot be answered and is refused (ArduPilot's
        handle_command_get_message_interval: ``mavlink_id >= 2 << 15`` -> FAILED; PX4 casts
        ``(int)roundf(param1)``, undefined for such values, so the simulator refuses with
        PX4's DENIED instead of echoing a wrapped id)."""
        msg_id = message_id(p[0], limit=UINT16[1])
        if msg_id is None:
            return self.UNKNOWN_MESSAGE_RESULT
        interval = vl.streams.interval(msg_id)
        self.send(
            vl,
            mav.MAVLink_message_interval_message(msg_id, -1 if interval is None else _interval_us(interval)),
        )
        return MAV_RESULT_ACCEPTED

    def _cmd_set_message_interval(self, p: Sequence[float], vl: VehicleLink) -> int:
        """As PX4's set_message_interval (mavlink_receiver.cpp): < 0 stops the stream, 0 (or
        NaN, which fails both of PX4's comparisons) restores the default, > 0 is the
        interval in us -- capped at the int32 microseconds MESSAGE_INTERVAL can report
        (about 36 min). A message id that names no stream (NaN, inf, out of MAVLink 2's 24
        bits, or one we do not send) or a fixed stream is FAILED, as both autopilots answer
        (PX4: set_message_interval's error -> VEHICLE_RESULT_FAILED; ArduPilot:
        set_mavlink_message_id_interval false -> MAV_RESULT_FAILED)."""
        msg_id = message_id(p[0])
        interval_us = p[1] if p[1] == p[1] else 0.0
        if msg_id not in telemetry.BUILDERS or msg_id in self.FIXED_STREAMS:
            return MAV_RESULT_FAILED
        if interval_us < 0:
            vl.streams.set_interval(msg_id, None, self.t)
        elif interval_us == 0:
            vl.streams.reset_default(msg_id, self.t)
        else:
            vl.streams.set_interval(msg_id, min(interval_us, INT32[1]) * 1e-6, self.t)
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ parameters
    def _param_value_msg(self, name: str) -> mav.MAVLink_message:
        value, ptype = self.params.encode(name)
        return mav.MAVLink_param_value_message(
            name.encode(), value, ptype, len(self.params), self.params.index(name)
        )

    def _handle_param(self, mtype: str, msg, vl: VehicleLink) -> None:
        if mtype == "PARAM_REQUEST_LIST":
            for name in self.params.names():
                self.send(vl, self._param_value_msg(name))
            return
        name = _param_id(msg.param_id)
        if mtype == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                names = self.params.names()
                if msg.param_index < len(names):
                    self.send(vl, self._param_value_msg(names[msg.param_index]))
            elif name in self.params:
                self.send(vl, self._param_value_msg(name))
            return
        # PARAM_SET: unknown names get no answer (both autopilots behave so).
        value = self.params.decode(name, msg.param_value, msg.param_type)
        if value is None or not self.params.set(name, value):
            return
        self._log(f"param {name} = {self.params[name]}")
        self.broadcast(self._param_value_msg(name))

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


def _interval_us(interval_s: float) -> int:
    """A stream interval (s) as MESSAGE_INTERVAL.interval_us (int32)."""
    return clamp_int(interval_s * 1e6, INT32)


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
