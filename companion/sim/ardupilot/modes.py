"""ArduCopter's flight-stack state and mode machine: which behaviour each mode flies, when a mode
change is refused, the landed state, and the per-step logic (takeoff done, disarm after
landing, DISARM_DELAY)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode, copter_mode_name

from .. import telemetry
from ..behaviours import (
    ArduPilotTakeoff,
    Behaviour,
    ExternalSetpoint,
    GoTo,
    Hold,
    Idle,
    Land,
    ReturnToLaunch,
    RtlConfig,
    ShapeLimits,
)
from ..vehicle import MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED, SimVehicle
from .config import _GPS_MODES, _SIMULATED_MODES

M = mav
C = CopterMode


class ArduPilotModes(SimVehicle):
    """ArduCopter's mode machine on a :class:`~companion.sim.vehicle.SimVehicle`."""

    def __init__(self, cfg) -> None:
        self.mode: int = C.STABILIZE
        self.external = ExternalSetpoint()
        self._guided_stop_logged = False  # log the first refused target only
        super().__init__(cfg)
        if "MAV_SYSID" not in cfg.params:
            self.params.set("MAV_SYSID", cfg.system_id)
        if "MOT_THST_HOVER" not in cfg.params:
            self.params.set("MOT_THST_HOVER", cfg.airframe.hover_thrust)

    @property
    def mode_name(self) -> str:
        return copter_mode_name(self.mode)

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
