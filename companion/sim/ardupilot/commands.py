"""ArduCopter's commands (COMMAND_LONG / COMMAND_INT, SET_MODE), arming checks, takeoff and
REQUEST_DATA_STREAM."""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode

from ..behaviours import ArduPilotTakeoff
from ..vehicle import MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED, VehicleLink, param
from .config import _GPS_MODES, _NOT_ARMABLE, STREAM_GROUPS
from .setpoints import ArduPilotSetpoints

M = mav
C = CopterMode


class ArduPilotCommands(ArduPilotSetpoints):
    """ArduCopter's modes and targets plus its command handling."""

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
