"""One autopilot as the daemon sees it: its telemetry, its commands and its setpoint stream.

:class:`VehicleLink` sits on a :class:`~companion.mavlink.connection.MavConnection` and keeps
a :class:`Telemetry` snapshot up to date from the reader thread. Everything it offers is
non-blocking, so one executor loop can drive many vehicles at the setpoint rate:

* :meth:`VehicleLink.command` sends a COMMAND_LONG and returns a :class:`PendingCommand`;
  :meth:`VehicleLink.service` re-sends it (confirmation + 1, as MAVLink's command protocol
  says) until a COMMAND_ACK arrives or the attempts run out;
* :meth:`VehicleLink.send_setpoint` sends SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED,
  position + velocity + acceleration, yaw ignored) after the guard in
  :mod:`companion.mavlink.setpoint` has passed it: nothing non-finite or out of limits is ever
  put on the wire.

Telemetry is believed only when it is plausible: a message from the autopilot whose values are
non-finite or out of range (a NaN position, a latitude of 300°, an unknown landed state, a
heartbeat that is not an autopilot's or not this autopilot's) is refused — treated as no data,
the last good value kept — counted per kind in :attr:`VehicleLink.refused` and logged once per
kind. So a GPS_GLOBAL_ORIGIN outside ±90°/±180° is never taken as a frame origin, and the
executor's staleness monitors see a vehicle that sends only garbage as one that sends nothing.

Nothing here knows about the flavor (PX4 or ArduPilot): that is :mod:`companion.mavlink.flavors`.
Units: SI; positions and velocities in the vehicle's local NED frame.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from .connection import MavConnection
from .setpoint import (
    MASK_TRAJECTORY,
    MAV_FRAME_LOCAL_NED,
    MAX_SETPOINT_DISTANCE_M,
    SetpointLimits,
    setpoint_problem,
)

log = logging.getLogger("companion.mavlink")

AUTOPILOT_COMPONENT = mav.MAV_COMP_ID_AUTOPILOT1  # 1

# Plausibility bounds on telemetry. MAVLink carries float32 and int32 fields, so a corrupted or
# forged message can say anything; these are far outside anything a quadcopter mission sees
# and only there to keep such values out of frames, takeoff altitudes and setpoints.
#: A local position farther than this from the origin is refused: the setpoint guard's own
#: bound, so a held "current position" is always one the guard would send.
MAX_LOCAL_POSITION_M = MAX_SETPOINT_DISTANCE_M
#: m/s; above the fastest multicopter ever flown (~135 m/s).
MAX_SPEED_M_S = 200.0
#: AMSL altitudes (origin, home, GLOBAL_POSITION_INT.alt), m: from well below the Dead Sea
#: shore (-430 m) to twice the height of Everest.
ALTITUDE_AMSL_RANGE_M = (-1000.0, 18000.0)
#: GLOBAL_POSITION_INT.relative_alt, m.
MAX_RELATIVE_ALTITUDE_M = 18000.0
#: s: on a ``udpin`` vehicle link, other senders silent this long are forgotten (see
#: MavConnection): an autopilot streams at tens of Hz, and it is lost long before this.
UDP_CLIENT_TIMEOUT_S = 5.0
#: Heartbeats of these types are never an autopilot's.
NOT_AUTOPILOT_TYPES = frozenset(
    {
        mav.MAV_TYPE_GCS,
        mav.MAV_TYPE_ONBOARD_CONTROLLER,
        mav.MAV_TYPE_GIMBAL,
        mav.MAV_TYPE_ADSB,
        mav.MAV_TYPE_CAMERA,
    }
)


def _enum_values(name: str) -> frozenset:
    return frozenset(k for k, e in mav.enums[name].items() if not e.name.endswith("_ENUM_END"))


LANDED_STATES = _enum_values("MAV_LANDED_STATE")
MAV_RESULTS = _enum_values("MAV_RESULT")


def _geo_problem(lat_e7: int, lon_e7: int, alt_mm: int) -> str | None:
    """Why a (degE7, degE7, mm AMSL) position is not a usable one, or None."""
    if not (-90e7 <= lat_e7 <= 90e7 and -180e7 <= lon_e7 <= 180e7):
        return "latitude/longitude out of range"  # INT32_MAX (0x7fffffff: "unknown") included
    if lat_e7 == 0 and lon_e7 == 0:
        return "latitude/longitude 0, 0 (no position)"  # ArduPilot sends it without a fix
    if not ALTITUDE_AMSL_RANGE_M[0] <= alt_mm / 1000.0 <= ALTITUDE_AMSL_RANGE_M[1]:
        return "altitude out of range"
    return None


#: Command retry: the MAVLink command protocol's usual 1 s timeout, a few attempts.
COMMAND_RETRY_S = 1.0
COMMAND_ATTEMPTS = 4


@dataclass
class Telemetry:
    """The latest of everything the daemon needs from one autopilot (vehicle local NED)."""

    system_id: int | None = None
    autopilot: int | None = None  # HEARTBEAT.autopilot and .type of the first heartbeat taken:
    vehicle_type: int | None = None  # an autopilot never changes them; a heartbeat that does is refused
    last_message: float = 0.0  # time.monotonic()
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    heartbeats: int = 0
    position: np.ndarray | None = None  # LOCAL_POSITION_NED, m
    velocity: np.ndarray | None = None  # m/s
    position_time: float = 0.0  # monotonic receive time
    position_boot_ms: int = 0
    altitude_amsl: float | None = None  # GLOBAL_POSITION_INT.alt, m
    altitude_above_home: float | None = None  # GLOBAL_POSITION_INT.relative_alt, m
    origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN (lat, lon deg, alt m AMSL)
    home: tuple[float, float, float] | None = None  # HOME_POSITION (lat, lon deg, alt m AMSL)
    landed_state: int = mav.MAV_LANDED_STATE_UNDEFINED
    sensors_health: int = 0
    statustexts: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=50))

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def prearm_ok(self) -> bool:
        """SYS_STATUS says the pre-arm checks pass: the PREARM_CHECK bit in *health*. PX4 sets it
        there only, never in present (streams/SYS_STATUS.hpp); ArduPilot in all three."""
        return bool(self.sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK)


@dataclass
class PendingCommand:
    command: int
    params: tuple[float, ...]
    sent_at: float
    attempts: int = 1
    result: int | None = None  # MAV_RESULT once acknowledged
    progress: int = 0

    @property
    def done(self) -> bool:
        return self.result is not None and self.result != mav.MAV_RESULT_IN_PROGRESS

    @property
    def accepted(self) -> bool:
        return self.result == mav.MAV_RESULT_ACCEPTED

    @property
    def timed_out(self) -> bool:
        return (
            self.result is None
            and self.attempts >= COMMAND_ATTEMPTS
            and time.monotonic() - self.sent_at > COMMAND_RETRY_S
        )

    def describe(self) -> str:
        name = (
            mav.enums["MAV_CMD"][self.command].name
            if self.command in mav.enums["MAV_CMD"]
            else str(self.command)
        )
        if self.result is None:
            return f"{name}: no answer after {self.attempts} attempts"
        result = (
            mav.enums["MAV_RESULT"][self.result].name
            if self.result in mav.enums["MAV_RESULT"]
            else str(self.result)
        )
        return f"{name}: {result}"


class SetpointRefused(ValueError):
    """The setpoint guard refused a setpoint; nothing was sent."""


class VehicleLink:
    """Telemetry, commands and setpoints of one autopilot over one connection."""

    def __init__(
        self,
        name: str,
        url: str,
        *,
        source_system: int,
        source_component: int,
        system_id: int | None = None,
        tlog=None,
    ) -> None:
        self.name = name
        self.telemetry = Telemetry(system_id=system_id)
        self.lock = threading.Lock()
        self._commands: dict[int, PendingCommand] = {}
        self.setpoints_sent = 0
        self.setpoints_refused = 0
        #: Telemetry refused as implausible, by kind ("LOCAL_POSITION_NED: not finite", ...).
        self.refused: Counter = Counter()
        self.connection = MavConnection(
            url,
            source_system=source_system,
            source_component=source_component,
            on_message=self._handle,
            tlog=tlog,
            name=name,
            udp_client_timeout_s=UDP_CLIENT_TIMEOUT_S,
        )

    def start(self) -> VehicleLink:
        self.connection.start()
        return self

    def close(self) -> None:
        self.connection.close()

    @property
    def system_id(self) -> int | None:
        return self.telemetry.system_id

    def snapshot(self) -> Telemetry:
        """A consistent copy of the telemetry (arrays copied)."""
        with self.lock:
            t = self.telemetry
            copy = Telemetry(**{k: getattr(t, k) for k in t.__dataclass_fields__})
            copy.statustexts = deque(t.statustexts, maxlen=50)
            if t.position is not None:
                copy.position = t.position.copy()
            if t.velocity is not None:  # set with the position (LOCAL_POSITION_NED)
                copy.velocity = t.velocity.copy()
            return copy

    # ------------------------------------------------------------------ receiving
    def _handle(self, msg) -> None:
        src_system, src_component = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = msg.get_type()
        with self.lock:
            tel = self.telemetry
            if tel.system_id is None:
                # Not configured: adopt the first autopilot heartbeat (not a GCS, not ourselves).
                if (
                    mtype == "HEARTBEAT"
                    and src_component == AUTOPILOT_COMPONENT
                    and _heartbeat_problem(tel, msg) is None
                ):
                    tel.system_id = src_system
                else:
                    return
            if src_system != tel.system_id or src_component != AUTOPILOT_COMPONENT:
                return
            now = time.monotonic()
            tel.last_message = now  # the link is alive, whatever the message says
            handler = _HANDLERS.get(mtype)
            if handler is None:
                return
            problem = handler(self, tel, msg, now)
        if problem is not None:
            self._refuse(f"{mtype}: {problem}", msg)

    def _refuse(self, kind: str, msg) -> None:
        self.refused[kind] += 1
        if self.refused[kind] == 1:
            log.warning(
                "%s: refused %s: %s (treated as no data; counted, further ones not logged)",
                self.name,
                kind,
                str(msg)[:200],
            )

    # Handlers run under self.lock; each returns None, or why the message was refused (a fixed
    # text per kind: the refusal counters stay small whatever arrives).
    def _on_heartbeat(self, tel: Telemetry, msg, now: float) -> str | None:
        problem = _heartbeat_problem(tel, msg)
        if problem is not None:
            return problem
        if tel.autopilot is None:
            tel.autopilot, tel.vehicle_type = int(msg.autopilot), int(msg.type)
        tel.base_mode = int(msg.base_mode)
        tel.custom_mode = int(msg.custom_mode)
        tel.system_status = int(msg.system_status)
        tel.heartbeats += 1
        return None

    def _on_local_position(self, tel: Telemetry, msg, now: float) -> str | None:
        p = np.array([msg.x, msg.y, msg.z], dtype=float)
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return "not finite"
        if float(np.linalg.norm(p)) > MAX_LOCAL_POSITION_M:
            return "position out of range"
        if float(np.linalg.norm(v)) > MAX_SPEED_M_S:
            return "velocity out of range"
        tel.position, tel.velocity = p, v
        tel.position_time = now
        tel.position_boot_ms = int(msg.time_boot_ms)
        return None

    def _on_global_position(self, tel: Telemetry, msg, now: float) -> str | None:
        problem = _geo_problem(msg.lat, msg.lon, msg.alt)
        if problem is not None:
            return problem
        if abs(msg.relative_alt / 1000.0) > MAX_RELATIVE_ALTITUDE_M:
            return "relative altitude out of range"
        tel.altitude_amsl = msg.alt / 1000.0
        tel.altitude_above_home = msg.relative_alt / 1000.0
        return None

    def _on_origin(self, tel: Telemetry, msg, now: float) -> str | None:
        # Never a frame origin unless it is a place on Earth: the plan is shifted through it.
        problem = _geo_problem(msg.latitude, msg.longitude, msg.altitude)
        if problem is not None:
            return problem
        tel.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        return None

    def _on_home(self, tel: Telemetry, msg, now: float) -> str | None:
        problem = _geo_problem(msg.latitude, msg.longitude, msg.altitude)
        if problem is not None:
            return problem
        tel.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        return None

    def _on_extended_sys_state(self, tel: Telemetry, msg, now: float) -> str | None:
        if int(msg.landed_state) not in LANDED_STATES:
            return "unknown landed_state"
        tel.landed_state = int(msg.landed_state)
        return None

    def _on_sys_status(self, tel: Telemetry, msg, now: float) -> str | None:
        # Every bit of this uint32 mask is a defined MAV_SYS_STATUS_SENSOR flag: any value is
        # expressible, there is nothing to refuse.
        tel.sensors_health = int(msg.onboard_control_sensors_health)
        return None

    def _on_statustext(self, tel: Telemetry, msg, now: float) -> str | None:
        tel.statustexts.append((now, int(msg.severity), str(msg.text)))  # bounded deque
        return None

    def _on_command_ack(self, tel: Telemetry, msg, now: float) -> str | None:
        # On a link shared with a ground station, an ACK addressed to someone else is not ours.
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.connection.mav.srcSystem):
            return None
        if int(msg.result) not in MAV_RESULTS:
            return "unknown result"  # never taken as a refusal of a command we sent
        pending = self._commands.get(int(msg.command))
        if pending is not None:
            pending.result = int(msg.result)
            pending.progress = int(getattr(msg, "progress", 0) or 0)
        return None

    # ------------------------------------------------------------------ commands
    def command(self, command: int, params: Sequence[float] = ()) -> PendingCommand:
        """Send COMMAND_LONG to the autopilot; the returned handle fills in with its ACK.
        A new command of the same id replaces the old one's handle (MAVLink ACKs carry only
        the command id)."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        pending = PendingCommand(command, p, time.monotonic())
        with self.lock:
            replaced = self._commands.get(command)
            if replaced is not None and replaced.result is None:
                replaced.attempts = COMMAND_ATTEMPTS  # superseded: it times out, never waits for ever
            self._commands[command] = pending
        self._send_command(pending, confirmation=0)
        return pending

    def _send_command(self, pending: PendingCommand, confirmation: int) -> None:
        target = self.telemetry.system_id or 0
        self.connection.send(
            self.connection.mav.command_long_encode(
                target, AUTOPILOT_COMPONENT, pending.command, confirmation, *pending.params
            )
        )

    def cancel_pending(self) -> None:
        """Stop retrying every unacknowledged command (their handles then time out)."""
        with self.lock:
            for c in self._commands.values():
                if c.result is None:
                    c.attempts = COMMAND_ATTEMPTS

    def service(self) -> None:
        """Re-send unacknowledged commands (call every executor tick)."""
        now = time.monotonic()
        with self.lock:
            due = [
                c
                for c in self._commands.values()
                if c.result is None and c.attempts < COMMAND_ATTEMPTS and now - c.sent_at > COMMAND_RETRY_S
            ]
            for c in due:
                c.attempts += 1
                c.sent_at = now
        for c in due:
            self._send_command(c, confirmation=c.attempts - 1)

    def request_message_interval(self, message_id: int, rate_hz: float) -> PendingCommand:
        return self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz))

    def request_message(self, message_id: int) -> PendingCommand:
        return self.command(mav.MAV_CMD_REQUEST_MESSAGE, (message_id,))

    def set_mode(self, params: Sequence[float]) -> PendingCommand:
        """MAV_CMD_DO_SET_MODE with the flavor's parameters (see flavors.ModeSpec)."""
        return self.command(mav.MAV_CMD_DO_SET_MODE, params)

    def arm(self) -> PendingCommand:
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,))

    # ------------------------------------------------------------------ setpoints
    def send_setpoint(
        self, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray, limits: SetpointLimits
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED (this vehicle's local frame).

        ``acceleration`` is KINEMATIC (0 at hover): for a plan, ``thrust_accel + g``.
        Raises :class:`SetpointRefused` (and sends nothing) if the guard refuses it.
        """
        problem = setpoint_problem(position, velocity, acceleration, limits)
        if problem is not None:
            self.setpoints_refused += 1
            raise SetpointRefused(f"{self.name}: setpoint refused: {problem}")
        target = self.telemetry.system_id or 0
        boot_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.connection.send(
            self.connection.mav.set_position_target_local_ned_encode(
                boot_ms,
                target,
                AUTOPILOT_COMPONENT,
                MAV_FRAME_LOCAL_NED,
                MASK_TRAJECTORY,
                *(float(x) for x in position),
                *(float(x) for x in velocity),
                *(float(x) for x in acceleration),
                0.0,
                0.0,
            )
        )  # yaw (ignored), yaw rate 0: hold heading
        self.setpoints_sent += 1

    def statustexts_since(self, since: float) -> list[str]:
        with self.lock:
            return [text for t, _, text in self.telemetry.statustexts if t >= since]


_HANDLERS = {
    "HEARTBEAT": VehicleLink._on_heartbeat,
    "LOCAL_POSITION_NED": VehicleLink._on_local_position,
    "GLOBAL_POSITION_INT": VehicleLink._on_global_position,
    "GPS_GLOBAL_ORIGIN": VehicleLink._on_origin,
    "HOME_POSITION": VehicleLink._on_home,
    "EXTENDED_SYS_STATE": VehicleLink._on_extended_sys_state,
    "SYS_STATUS": VehicleLink._on_sys_status,
    "STATUSTEXT": VehicleLink._on_statustext,
    "COMMAND_ACK": VehicleLink._on_command_ack,
}


def _heartbeat_problem(tel: Telemetry, msg) -> str | None:
    """Why a HEARTBEAT from the autopilot's ids is not its heartbeat, or None."""
    if msg.autopilot == mav.MAV_AUTOPILOT_INVALID or msg.type in NOT_AUTOPILOT_TYPES:
        return "not an autopilot's"
    if tel.autopilot is not None and (msg.autopilot != tel.autopilot or msg.type != tel.vehicle_type):
        return "autopilot or vehicle type changed"
    return None
