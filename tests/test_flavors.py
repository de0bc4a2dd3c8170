"""PX4 and ArduPilot Copter as data: modes, DO_SET_MODE params, takeoff altitude."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.flavors import (
    ARDUPILOT,
    CUSTOM_MODE_ENABLED,
    FLAVORS,
    ONE_SHOT,
    PX4,
    STREAMS,
    ModeSpec,
)
from companion.mavlink.vehicle import Telemetry


def test_custom_mode_enabled_flag():
    assert CUSTOM_MODE_ENABLED == mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 1


def test_flavor_table():
    assert FLAVORS == {"px4": PX4, "ardupilot": ARDUPILOT}
    assert PX4.name == "px4" and ARDUPILOT.name == "ardupilot"
    assert PX4.offboard_before_arming is False
    assert ARDUPILOT.offboard_before_arming is True


def test_px4_modes():
    assert PX4.offboard == ModeSpec("OFFBOARD", 6 << 16, (1, 6, 0))
    assert PX4.offboard.custom_mode == 393216
    assert PX4.hold == ModeSpec("AUTO.LOITER", (4 << 16) | (3 << 24), (1, 4, 3))
    assert PX4.hold.custom_mode == 50593792
    assert PX4.land == ModeSpec("AUTO.LAND", (4 << 16) | (6 << 24), (1, 4, 6))


def test_ardupilot_modes():
    assert ARDUPILOT.offboard == ModeSpec("GUIDED", 4, (1, 4))
    assert ARDUPILOT.hold == ModeSpec("BRAKE", 17, (1, 17))
    assert ARDUPILOT.land == ModeSpec("LAND", 9, (1, 9))


@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT], ids=lambda f: f.name)
def test_set_mode_params_start_with_custom_mode_enabled(flavor):
    for spec in (flavor.offboard, flavor.hold, flavor.land):
        assert spec.set_mode_params[0] == CUSTOM_MODE_ENABLED
        assert all(isinstance(p, (int, float)) for p in spec.set_mode_params)


@pytest.mark.parametrize("flavor", [PX4, ARDUPILOT], ids=lambda f: f.name)
def test_mode_name_decodes_the_flavors_own_custom_modes(flavor):
    for spec in (flavor.offboard, flavor.hold, flavor.land):
        assert flavor.mode_name(spec.custom_mode) == spec.name


def test_mode_names_of_other_numbers():
    assert PX4.mode_name(3 << 16) == "POSCTL"
    assert PX4.mode_name((4 << 16) | (2 << 24)) == "AUTO.TAKEOFF"
    assert PX4.mode_name(42 << 16) == "UNKNOWN(42,0)"
    assert ARDUPILOT.mode_name(5) == "LOITER"
    assert ARDUPILOT.mode_name(0) == "STABILIZE"
    assert ARDUPILOT.mode_name(99) == "UNKNOWN(99)"
    # the same number means different things to the two autopilots
    assert PX4.mode_name(4) != ARDUPILOT.mode_name(4)


def _telemetry(amsl, above_home) -> Telemetry:
    return Telemetry(system_id=1, altitude_amsl=amsl, altitude_above_home=above_home)


def test_px4_takeoff_altitude_is_amsl_plus_climb():
    tel = _telemetry(488.25, 0.5)
    assert PX4.takeoff_altitude(tel, 5.0) == pytest.approx(493.25, abs=1e-12)
    params = PX4.takeoff_params(tel, 2.5)
    assert len(params) == 7
    assert params[:3] == (0.0, 0.0, 0.0)
    assert all(math.isnan(p) for p in params[3:6])
    assert params[6] == pytest.approx(490.75, abs=1e-12)


def test_ardupilot_takeoff_altitude_is_above_home_plus_climb():
    tel = _telemetry(488.25, 0.5)
    assert ARDUPILOT.takeoff_altitude(tel, 5.0) == pytest.approx(5.5, abs=1e-12)
    params = ARDUPILOT.takeoff_params(tel, 3.0)
    assert len(params) == 7
    assert params[:3] == (0.0, 0.0, 0.0)
    assert all(math.isnan(p) for p in params[3:6])
    assert params[6] == pytest.approx(3.5, abs=1e-12)


def test_takeoff_altitude_measured_from_where_the_vehicle_is():
    # negative above-home (vehicle below its home) and a negative AMSL both carry through
    assert ARDUPILOT.takeoff_altitude(_telemetry(10.0, -1.25), 4.0) == pytest.approx(2.75)
    assert PX4.takeoff_altitude(_telemetry(-20.0, 0.0), 4.0) == pytest.approx(-16.0)


def test_px4_takeoff_without_altitude_raises():
    with pytest.raises(ValueError):
        PX4.takeoff_altitude(_telemetry(None, 1.0), 5.0)  # only relative altitude: not enough
    with pytest.raises(ValueError):
        PX4.takeoff_params(Telemetry(), 5.0)


def test_ardupilot_takeoff_without_altitude_raises():
    with pytest.raises(ValueError):
        ARDUPILOT.takeoff_altitude(_telemetry(488.0, None), 5.0)
    with pytest.raises(ValueError):
        ARDUPILOT.takeoff_params(Telemetry(), 5.0)


def test_streams_and_one_shot_messages():
    assert STREAMS[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED] >= 30.0
    assert set(STREAMS) == {
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mav.MAVLINK_MSG_ID_SYS_STATUS,
    }
    assert all(rate > 0 for rate in STREAMS.values())
    assert set(ONE_SHOT) == {mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mav.MAVLINK_MSG_ID_HOME_POSITION}
