"""One simulated vehicle: :class:`SimVehicle` is :class:`~.core.VehicleCore` (physics,
estimate, controller, flight-stack state) plus the flavor-neutral inbound messages: addressing,
COMMAND_LONG / COMMAND_INT dispatch, arm / disarm, message intervals, parameters, PING,
TIMESYNC.

Flavor subclasses (:mod:`companion.sim.px4`, :mod:`companion.sim.ardupilot`) supply the mode
machine, the flavor's commands, refusals and failsafes, and the HEARTBEAT /
AUTOPILOT_VERSION contents.
"""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from .. import telemetry
from ..targets import RawTarget, raw_position_target
from ..wire import INT32, UINT16, clamp_int, message_id
from .core import VehicleCore
from .records import (
    FORCE_MAGIC,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    VehicleLink,
    param,
)

_GLOBAL_FRAMES = (
    mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)


class SimVehicle(VehicleCore):
    """Base class of a simulated autopilot; see :mod:`companion.sim.vehicle`."""

    UNKNOWN_MESSAGE_RESULT = MAV_RESULT_DENIED  # REQUEST_MESSAGE for a message we lack
    #: Streams SET_MESSAGE_INTERVAL may not change (PX4: HEARTBEAT).
    FIXED_STREAMS: frozenset = frozenset()
    #: Accept target_system 0 (broadcast) in COMMAND_LONG / COMMAND_INT / PARAM_* (ArduPilot
    #: does; PX4 wants its own system id, see BROADCAST_COMMANDS).
    ACCEPT_BROADCAST = True
    #: Commands accepted with target_system 0, and any target_component, even when
    #: ACCEPT_BROADCAST is False (PX4's evaluate_target_ok).
    BROADCAST_COMMANDS: frozenset = frozenset()
    #: The ``command`` field of the COMMAND_ACK answering a SET_MODE message (None: no ACK).
    SET_MODE_ACK_COMMAND: int | None = mav.MAVLINK_MSG_ID_SET_MODE

    # ================================================================== flavor hooks
    def handle_command(self, command: int, p: Sequence[float], msg, link: VehicleLink) -> int:
        """Flavor commands; return a MAV_RESULT."""
        return MAV_RESULT_UNSUPPORTED

    def handle_position_target(self, target: RawTarget, frame: int) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED addressed to us arrived (fields as received:
        each flavor applies its autopilot's rules to NaN, inf and partial type masks)."""

    def handle_set_mode_message(self, base_mode: int, custom_mode: int) -> int:
        return MAV_RESULT_UNSUPPORTED

    def handle_other(self, msg, link: VehicleLink) -> None:
        """Flavor-specific messages (e.g. REQUEST_DATA_STREAM)."""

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


def _interval_us(interval_s: float) -> int:
    """A stream interval (s) as MESSAGE_INTERVAL.interval_us (int32)."""
    return clamp_int(interval_s * 1e6, INT32)


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
