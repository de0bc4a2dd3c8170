"""PX4's commands (COMMAND_LONG / COMMAND_INT, SET_MODE) and arming checks: arm, takeoff, land,
RTL, hold, DO_SET_MODE, DO_REPOSITION, DO_SET_HOME, as commander and navigator answer them."""

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import (
    PX4_ALTCTL,
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_RTL,
    PX4_TAKEOFF,
    Px4Mode,
    px4_custom_mode,
)

from ..behaviours import GoTo
from ..geo import GeoPoint
from ..vehicle import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    VehicleLink,
    param,
)
from ..wire import lat_lon_ok
from .config import _MANUAL_MAIN_MODES, MAX_ALT
from .offboard import _Offboard
from .setpoints import Px4Setpoints

M = mav


class Px4Commands(Px4Setpoints):
    """PX4's modes and setpoints plus its command handling."""

    def handle_command(self, command: int, p: Sequence[float], msg, link: VehicleLink) -> int:
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm_disarm(p)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            return self.request_mode(PX4_TAKEOFF, takeoff_alt_amsl=param(p[6], math.nan))
        if command == M.MAV_CMD_NAV_LAND:
            return self.request_mode(PX4_LAND)
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.request_mode(PX4_RTL)
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self.request_mode(PX4_HOLD)
        if command == M.MAV_CMD_DO_SET_MODE:
            base = int(param(p[0], 0))
            if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return MAV_RESULT_UNSUPPORTED
            # main and sub mode are uint8 (PX4 Commander casts param2 / param3 to uint8_t)
            return self.request_mode(
                Px4Mode.from_custom_mode(px4_custom_mode(int(param(p[1], 0)), int(param(p[2], 0))))
            )
        if command == M.MAV_CMD_DO_REPOSITION:
            return self._cmd_reposition(p)
        if command == M.MAV_CMD_DO_SET_HOME:
            return self._cmd_set_home(p)
        if command == M.MAV_CMD_MISSION_START:
            return MAV_RESULT_DENIED
        return MAV_RESULT_UNSUPPORTED

    def handle_set_mode_message(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        return self.request_mode(Px4Mode.from_custom_mode(custom_mode))

    def arming_blockers(self) -> list[str]:
        blockers = super().arming_blockers()
        if self.mode.main in _MANUAL_MAIN_MODES or (
            self.mode in (PX4_POSCTL, PX4_ALTCTL) and not self.cfg.manual_control
        ):
            blockers.append("no manual control input")
        if self.mode == PX4_OFFBOARD and not self._offboard_available():
            blockers.append("no offboard setpoint")
        elif self.mode != PX4_LAND and self.mode != PX4_ALTCTL and not self.gps_fix:
            blockers.append("mode requires a position estimate")
        if self.mode in (PX4_LAND, PX4_RTL):
            blockers.append("mode not armable")
        return blockers

    def _after_arm(self) -> None:
        if self.mode == PX4_TAKEOFF:  # armed in takeoff mode: take off now
            self.behaviour = self._behaviour_for(PX4_TAKEOFF, self._takeoff_alt_amsl)
        elif not isinstance(self.behaviour, _Offboard):
            self.behaviour = self._behaviour_for(self.mode)

    def _cmd_reposition(self, p: Sequence[float]) -> int:
        """DO_REPOSITION (navigator): NaN lat / lon / alt keep the current ones; a
        latitude / longitude outside the globe or an altitude out of MAVLink's int32 mm is
        DENIED (check_latlng-style, as for DO_SET_HOME). The ground speed is capped at
        MPC_XY_VEL_MAX, as FlightTaskAuto caps the cruise speed it is given."""
        if not self.armed or self.landed or self.projection is None:
            return MAV_RESULT_TEMPORARILY_REJECTED
        est = self.estimate()
        here = self.projection.to_geo(*est.position)
        lat, lon = param(p[4], here.lat), param(p[5], here.lon)
        alt = param(p[6], here.alt)
        if not (lat_lon_ok(lat, lon) and abs(alt) <= MAX_ALT):
            return MAV_RESULT_DENIED
        target = self.projection.to_local(GeoPoint(lat, lon, alt))
        speed = param(p[0], -1.0)
        if speed <= 0:
            speed = self.params["MPC_XY_CRUISE"]
        speed = min(speed, self.params["MPC_XY_VEL_MAX"])
        yaw = float(p[3]) if math.isfinite(p[3]) else est.yaw  # PX4: param4 is radians
        self._set_mode(
            PX4_HOLD, "reposition", GoTo(est.position, target, speed, yaw, self.params["MPC_Z_V_AUTO_UP"])
        )
        return MAV_RESULT_ACCEPTED

    def _cmd_set_home(self, p: Sequence[float]) -> int:
        """commander's VEHICLE_CMD_DO_SET_HOME: param1 > 0.5 -> here; otherwise param5..7,
        DENIED unless finite (Commander.cpp), TEMPORARILY_REJECTED without a global local
        frame (HomePosition::setManually). PX4 checks nothing more and would then stream
        lat * 1e7 wrapped in HOME_POSITION's int32; the simulator also DENIES a latitude
        outside +-90, a longitude outside +-180 (ArduPilot's check_latlng, its DENIED for
        DO_SET_HOME) and an altitude HOME_POSITION's int32 millimetres cannot carry."""
        if self.projection is None:
            return MAV_RESULT_TEMPORARILY_REJECTED
        if param(p[0], 0) > 0.5:
            self.set_home_here()
            return MAV_RESULT_ACCEPTED
        lat, lon, alt = p[4], p[5], p[6]
        if not (lat_lon_ok(lat, lon) and math.isfinite(alt) and abs(alt) <= MAX_ALT):
            return MAV_RESULT_DENIED
        self.home = GeoPoint(lat, lon, alt)
        self.home_local = self.projection.to_local(self.home)
        return MAV_RESULT_ACCEPTED
