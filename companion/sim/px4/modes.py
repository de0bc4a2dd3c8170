"""PX4's flight-stack state and mode machine: which behaviour each mode flies, when a mode is
refused, the per-step logic (takeoff done, offboard loss failsafe, auto-disarm) and the mode
returned to after disarming."""

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import (
    PX4_ALTCTL,
    PX4_HOLD,
    PX4_LAND,
    PX4_MISSION,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_RTL,
    PX4_TAKEOFF,
    Px4AutoSubMode,
    Px4MainMode,
    Px4Mode,
)

from ..behaviours import (
    Behaviour,
    Brake,
    ExternalSetpoint,
    GoTo,
    Hold,
    Idle,
    Land,
    Px4Takeoff,
    ReturnToLaunch,
    RtlConfig,
    Takeoff,
)
from ..vehicle import MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, SimVehicle
from .config import (
    _MANUAL_MAIN_MODES,
    OBL_ALTITUDE,
    OBL_DISARM,
    OBL_LAND,
    OBL_MANUAL,
    OBL_POSITION,
    OBL_RETURN,
    OBL_TERMINATE,
)
from .offboard import OffboardSignal, _Offboard

M = mav


class Px4Modes(SimVehicle):
    """PX4's mode machine on a :class:`~companion.sim.vehicle.SimVehicle`."""

    def __init__(self, cfg) -> None:
        self.mode: Px4Mode = PX4_HOLD
        self.external = ExternalSetpoint()
        self.stream = OffboardSignal()
        self._mode_after_disarm: Px4Mode = PX4_HOLD  # UserModeIntention's
        self._takeoff_alt_amsl = math.nan
        self._invalid_setpoint = False
        super().__init__(cfg)
        if "MAV_SYS_ID" not in cfg.params:
            self.params.set("MAV_SYS_ID", cfg.system_id)
        if "MPC_THR_HOVER" not in cfg.params:
            self.params.set("MPC_THR_HOVER", cfg.airframe.hover_thrust)

    @property
    def mode_name(self) -> str:
        return self.mode.name

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode == PX4_TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode == PX4_LAND or (
            self.mode == PX4_RTL and isinstance(self.behaviour, ReturnToLaunch) and self.behaviour.landing
        ):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    # ------------------------------------------------------------------ mode machine
    def _set_mode(self, mode: Px4Mode, reason: str, behaviour: Behaviour | None = None) -> None:
        old = self.mode
        self.mode = mode
        self.behaviour = behaviour or self._behaviour_for(mode)
        if mode != old:
            self.log_mode_change(old.name, mode.name, reason)

    def _hold_here(self) -> Behaviour:
        est = self.estimate()
        if self.landed:
            return Idle(est.position, est.yaw)
        return Hold(est.position, est.yaw)

    def _behaviour_for(self, mode: Px4Mode, takeoff_alt_amsl: float = math.nan) -> Behaviour:
        est = self.estimate()
        p = self.params
        if mode == PX4_TAKEOFF:
            return self._takeoff_behaviour(takeoff_alt_amsl)
        if mode == PX4_LAND:
            return Land(est.position, est.yaw, p["MPC_LAND_SPEED"], p["MPC_Z_V_AUTO_DN"], p["MPC_LAND_ALT2"])
        if mode == PX4_RTL:
            home = self.home_local if self.home_local is not None else est.position
            return ReturnToLaunch(
                est,
                home,
                RtlConfig(
                    return_height=p["RTL_RETURN_ALT"],
                    cruise_speed=p["MPC_XY_CRUISE"],
                    climb_speed=p["MPC_Z_V_AUTO_UP"],
                    land_speed=p["MPC_LAND_SPEED"],
                    fast_descent_speed=p["MPC_Z_V_AUTO_DN"],
                    slow_below=p["MPC_LAND_ALT2"],
                ),
            )
        if mode == PX4_OFFBOARD:
            return _Offboard(self.external)
        if mode in (PX4_POSCTL, PX4_ALTCTL) and not self.landed:
            return self._brake()
        if mode == PX4_HOLD and not self.landed:
            return self._loiter_at_braking_stop()
        return self._hold_here()

    def _loiter_at_braking_stop(self) -> Behaviour:
        """AUTO.LOITER entered in flight: navigator's Loiter::on_activation holds a multirotor at
        its braking stop (Navigator::calculate_breaking_stop: "otherwise the vehicle will
        overshoot and go back"), ahead along the course over ground by TrajMath's
        computeBrakingDistanceFromVelocity(v, MPC_JERK_AUTO, MPC_ACC_HOR, 0.6 MPC_JERK_AUTO)
        = v (v / (2 MPC_ACC_HOR) + 0.6 s), at the current altitude (3.3 m at 3 m/s). PX4 flies
        there on a jerk-limited path; here the hold point is a position step, which overshoots
        it by ~0.3 m from 2 m/s (sitl_tests/test_sim_px4_refusals.py)."""
        est = self.estimate()
        p = self.params
        vx, vy = float(est.velocity[0]), float(est.velocity[1])
        speed = math.hypot(vx, vy)
        # (accel_delay_max / jerk = 0.6 MPC_JERK_AUTO / MPC_JERK_AUTO: 0.6 s whatever the jerk)
        distance = speed * (speed / (2.0 * p["MPC_ACC_HOR"]) + 0.6)
        x, y, z = (float(c) for c in est.position)
        if speed > 0.0:
            x, y = x + distance * vx / speed, y + distance * vy / speed
        return Hold((x, y, z), est.yaw)

    def _takeoff_behaviour(self, alt_amsl: float) -> Behaviour:
        """navigator/takeoff.cpp set_takeoff_position: param7 is AMSL; below home +
        MIS_TAKEOFF_ALT (or NaN) the minimum, home + MIS_TAKEOFF_ALT, is used."""
        est = self.estimate()
        p = self.params
        base_z = self.home_local[2] if self.home_local is not None else float(est.position[2])
        min_height = p["MIS_TAKEOFF_ALT"]
        height = min_height
        if math.isfinite(alt_amsl) and self.home is not None:
            height = alt_amsl - self.home.alt
            if height < min_height:
                if height < min_height - 0.1:
                    self.statustext(
                        M.MAV_SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {min_height:.2f} m"
                    )
                height = min_height
        target_z = min(base_z - height, float(est.position[2]))  # takeoff never descends
        if not self.landed:
            return Takeoff(est.position, target_z, p["MPC_TKO_SPEED"], est.yaw)
        spoolup_left = max(0.0, p["COM_SPOOLUP_TIME"] - (self.t - self.armed_at))
        return Px4Takeoff(
            est.position,
            target_z,
            p["MPC_TKO_SPEED"],
            est.yaw,
            spoolup_left,
            p["MPC_TKO_RAMP_T"],
            p["MPC_Z_VEL_P_ACC"],
        )

    def _brake(self) -> Behaviour:
        """Position / altitude mode with centred sticks: brake at MPC_ACC_HOR, then hold."""
        p = self.params
        return Brake(self.estimate(), p["MPC_ACC_HOR"], p["MPC_ACC_DOWN_MAX"])

    def _offboard_available(self) -> bool:
        return self.stream.available(self.t, self.params["COM_OF_LOSS_T"], self.gps_fix)

    def _mode_refusal(self, mode: Px4Mode) -> str | None:
        """Why PX4 would refuse to switch to ``mode`` now, or None."""
        if mode.main not in Px4MainMode.__members__.values():
            return "unknown mode"
        if mode.main == Px4MainMode.AUTO and mode.sub not in (
            Px4AutoSubMode.LOITER,
            Px4AutoSubMode.TAKEOFF,
            Px4AutoSubMode.LAND,
            Px4AutoSubMode.RTL,
            Px4AutoSubMode.MISSION,
        ):
            return "unsupported auto mode"
        if not self.armed:
            return None  # UserModeIntention::change: always allowed while disarmed
        if mode.main in _MANUAL_MAIN_MODES:
            return "no manual control input (the simulator flies no manual or attitude mode)"
        if mode in (PX4_POSCTL, PX4_ALTCTL) and not self.cfg.manual_control:
            # mode_requirements.cpp: both need manual control
            return "no manual control input (no RC: VehicleSpec.manual_control)"
        if mode == PX4_MISSION:
            return "no valid mission"
        if mode != PX4_LAND and mode != PX4_ALTCTL and not self.gps_fix:
            return "no valid position estimate"
        if mode == PX4_RTL and self.home is None:
            return "no home position"
        if mode == PX4_OFFBOARD and not self._offboard_available():
            return "no offboard setpoint in the last COM_OF_LOSS_T s or no valid estimate"
        return None

    def request_mode(self, mode: Px4Mode, reason: str = "command", takeoff_alt_amsl: float = math.nan) -> int:
        refusal = self._mode_refusal(mode)
        if refusal:
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {mode.name} is currently not possible")
            self._log(f"mode change to {mode.name} refused: {refusal}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.set_failsafe(None)  # a commanded mode change ends a failsafe (PX4 does so too)
        self._note_intended(mode)
        if mode == PX4_TAKEOFF:
            self._takeoff_alt_amsl = takeoff_alt_amsl
        if mode == self.mode and mode != PX4_TAKEOFF:
            return MAV_RESULT_ACCEPTED
        behaviour = self._behaviour_for(mode, takeoff_alt_amsl)
        self._set_mode(mode, reason, behaviour)
        return MAV_RESULT_ACCEPTED

    def _note_intended(self, mode: Px4Mode) -> None:
        # UserModeIntention::change: modes that prevent arming (mode_requirements.cpp:
        # AUTO.LAND, AUTO.RTL, ...) are not returned to after disarming.
        if mode not in (PX4_LAND, PX4_RTL):
            self._mode_after_disarm = mode

    def set_armed(self, armed: bool, reason: str) -> None:
        was_armed = self.armed
        super().set_armed(armed, reason)
        if was_armed and not self.armed and self.mode != self._mode_after_disarm:
            # UserModeIntention::onDisarm.
            self._set_mode(self._mode_after_disarm, "disarmed")

    # ------------------------------------------------------------------ per-step logic
    def update_logic(self, dt: float) -> None:
        t = self.t
        p = self.params
        if (
            self.mode == PX4_OFFBOARD
            and self.armed
            and not self.failsafe
            and t - self.external.received_at > p["COM_OF_LOSS_T"]
        ):
            self._offboard_lost()  # failsafes act on armed vehicles only
        if self.mode == PX4_TAKEOFF and self.armed and self.behaviour.done:
            target = self.behaviour.target  # type: ignore[attr-defined]  # PX4_TAKEOFF flies a Px4Takeoff (a GoTo)
            self._note_intended(PX4_HOLD)  # commander: takeoff done -> user intention Hold
            self._set_mode(PX4_HOLD, "takeoff complete", Hold(target, self.body.state.yaw))
        if isinstance(self.behaviour, GoTo) and self.mode == PX4_HOLD and self.behaviour.done:
            self.behaviour = Hold(self.behaviour.target, self.behaviour.yaw)
        if isinstance(self.behaviour, Idle) and self.armed and not self.landed:
            self.behaviour = self._hold_here()
        if (
            isinstance(self.behaviour, Hold)
            and self.landed
            and self.armed
            and self.mode in (PX4_HOLD, PX4_POSCTL, PX4_ALTCTL)
        ):
            if float(self.behaviour.position[2]) >= float(self.est_pos[2]) - 0.3:
                self.behaviour = self._hold_here()  # holding on the ground = idle
        self._auto_disarm()

    def _offboard_lost(self) -> None:
        """commander's failsafe (failsafe.cpp fromOffboardLossActParam, checkModeFallback):
        0 position mode, 1 altitude mode, 2 stabilized, 3 RTL, 4 land, 5 Hold, 6/7 disarm.
        Position, altitude and stabilized need manual control (mode_requirements.cpp): without
        an RC they fall back to RTL (checkModeFallback's last check), and RTL without a home to
        Land (getSelectedAction's fallthrough). Stabilized is not flown here: Hold."""
        action = int(self.params["COM_OBL_RC_ACT"])
        reason = "failsafe: offboard setpoints lost"
        self.set_failsafe("offboard setpoint loss")
        manual = action in (OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL)
        if manual and not self.cfg.manual_control:
            action = OBL_RETURN
        if action in (OBL_TERMINATE, OBL_DISARM):
            self._set_mode(PX4_HOLD, reason)
            self.set_armed(False, "offboard loss failsafe")
        elif action == OBL_RETURN and self.home is not None:
            self._set_mode(PX4_RTL, reason)
        elif action in (OBL_RETURN, OBL_LAND):  # (RTL cannot run without a home: Land)
            self._set_mode(PX4_LAND, reason)
        elif action == OBL_POSITION:
            # Position mode with centred sticks: brakes from the current velocity, holds.
            self._set_mode(PX4_POSCTL, reason, self._brake())
        elif action == OBL_ALTITUDE:
            self._set_mode(PX4_ALTCTL, reason, self._brake())
        else:
            self._set_mode(PX4_HOLD, reason)

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        p = self.params
        if self.airborne_since_arm:
            delay = p["COM_DISARM_LAND"]
            if delay > 0 and self.t - self.landed_at >= delay:  # PX4: <= 0 disables
                self.set_armed(False, "auto disarm after landing")
        else:
            delay = p["COM_DISARM_PRFLT"]
            if delay > 0 and self.t - self.armed_at >= delay and self.mode != PX4_TAKEOFF:
                self.set_armed(False, "auto disarm: no takeoff")
