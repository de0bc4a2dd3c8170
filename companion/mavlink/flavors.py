"""What differs between PX4 and ArduPilot Copter for a companion computer, as data.

The daemon's executor is one state machine for both autopilots; a :class:`Flavor` says how
each step is spoken:

==================  =========================================  ==============================
step                PX4                                        ArduPilot Copter
==================  =========================================  ==============================
mode for setpoints  OFFBOARD (main 6), entered after takeoff,  GUIDED (4), entered before
                    with setpoints already streaming           arming (takeoff needs it)
take off            MAV_CMD_NAV_TAKEOFF, param7 = AMSL alt     MAV_CMD_NAV_TAKEOFF, param7 =
                                                               altitude above home
hold                AUTO.LOITER (main 4, sub 3)                BRAKE (17): stops, then holds
land                AUTO.LAND (main 4, sub 6)                  LAND (9)
==================  =========================================  ==============================

Both take modes through MAV_CMD_DO_SET_MODE with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
(COMMAND_ACK'd by both; ArduPilot stopped acknowledging the SET_MODE *message* in 4.6), and
both flag pre-arm readiness with MAV_SYS_STATUS_PREARM_CHECK in SYS_STATUS. The mode
numbers are pymavlink's tables (``mavutil.px4_map``, ``mavutil.mode_mapping_acm``).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from .modes import CopterMode, Px4Mode, copter_mode_name, px4_custom_mode
from .vehicle import Telemetry

CUSTOM_MODE_ENABLED = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@dataclass(frozen=True)
class ModeSpec:
    """One flight mode: its name, HEARTBEAT.custom_mode, and MAV_CMD_DO_SET_MODE params."""

    name: str
    custom_mode: int
    set_mode_params: tuple[float, ...]


def _px4_mode(name: str) -> ModeSpec:
    _base, main, sub = mavutil.px4_map[name]
    return ModeSpec(Px4Mode(main, sub).name, px4_custom_mode(main, sub), (CUSTOM_MODE_ENABLED, main, sub))


def _copter_mode(name: str) -> ModeSpec:
    number = int(CopterMode[name])
    return ModeSpec(name, number, (CUSTOM_MODE_ENABLED, number))


#: Telemetry the daemon needs, requested with MAV_CMD_SET_MESSAGE_INTERVAL on every flavor
#: (ArduPilot streams nothing but HEARTBEAT on a new link until asked; PX4 streams most of it
#: already, and asking again is harmless). Rates in Hz.
STREAMS: dict[int, float] = {
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,  # tracking monitor and flight log
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,  # altitude for the takeoff target
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,  # landed state
    mav.MAVLINK_MSG_ID_SYS_STATUS: 2.0,  # pre-arm check bit
}
#: Sent once when asked (MAV_CMD_REQUEST_MESSAGE), re-asked until they arrive.
ONE_SHOT = (mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mav.MAVLINK_MSG_ID_HOME_POSITION)


@dataclass(frozen=True)
class Flavor:
    name: str
    offboard: ModeSpec  # the mode that follows SET_POSITION_TARGET_LOCAL_NED
    hold: ModeSpec
    land: ModeSpec
    #: ArduPilot takes off in GUIDED, so it enters it before arming; PX4 enters OFFBOARD
    #: after its own takeoff, once setpoints are streaming.
    offboard_before_arming: bool

    def mode_name(self, custom_mode: int) -> str:
        raise NotImplementedError

    def takeoff_altitude(self, telemetry: Telemetry, climb_m: float) -> float:
        """MAV_CMD_NAV_TAKEOFF param7 for a climb of ``climb_m`` from where the vehicle is now,
        measured from the vehicle's own altitude estimate (never from z = 0)."""
        raise NotImplementedError

    def takeoff_params(self, telemetry: Telemetry, climb_m: float) -> tuple[float, ...]:
        nan = float("nan")
        # pitch, empty, empty, yaw (NaN: keep heading), lat, lon (NaN: here), altitude
        return (0.0, 0.0, 0.0, nan, nan, nan, self.takeoff_altitude(telemetry, climb_m))


class _Px4(Flavor):
    def mode_name(self, custom_mode: int) -> str:
        return Px4Mode.from_custom_mode(custom_mode).name

    def takeoff_altitude(self, telemetry: Telemetry, climb_m: float) -> float:
        if telemetry.altitude_amsl is None:
            raise ValueError("no GLOBAL_POSITION_INT altitude yet")
        return telemetry.altitude_amsl + climb_m  # PX4: param7 is AMSL


class _ArduPilot(Flavor):
    def mode_name(self, custom_mode: int) -> str:
        return copter_mode_name(custom_mode)

    def takeoff_altitude(self, telemetry: Telemetry, climb_m: float) -> float:
        if telemetry.altitude_above_home is None:
            raise ValueError("no GLOBAL_POSITION_INT altitude yet")
        return telemetry.altitude_above_home + climb_m  # ArduPilot: param7 is above home


PX4 = _Px4(
    "px4",
    offboard=_px4_mode("OFFBOARD"),
    hold=_px4_mode("LOITER"),
    land=_px4_mode("LAND"),
    offboard_before_arming=False,
)
ARDUPILOT = _ArduPilot(
    "ardupilot",
    offboard=_copter_mode("GUIDED"),
    hold=_copter_mode("BRAKE"),
    land=_copter_mode("LAND"),
    offboard_before_arming=True,
)
FLAVORS: dict[str, Flavor] = {f.name: f for f in (PX4, ARDUPILOT)}
