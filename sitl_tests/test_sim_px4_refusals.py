"""PX4 flavor refusals and failsafes, checked on the wire (ACK result, mode after).

PX4's commander answers a refused arm / mode change / takeoff with
MAV_RESULT_TEMPORARILY_REJECTED (MAVSDK maps it, like DENIED, to COMMAND_DENIED); the tests
assert that exact value.
"""

from __future__ import annotations

import math
import time

import pytest
from conftest import FAST, first_truth, px4_mode, takeoff, wait_truth
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.sim import VehicleSpec

REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
ACCEPTED = mav.MAV_RESULT_ACCEPTED
HOLD, OFFBOARD, LAND = px4_mode("AUTO.LOITER"), px4_mode("OFFBOARD"), px4_mode("AUTO.LAND")


@pytest.mark.timeout(30)
def test_px4_arming_without_home_is_rejected(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", gps_delay=4.0)])
    client = clients(port)
    client.heartbeat()
    status = client.wait_message("SYS_STATUS", 2.0)
    assert status.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_GPS
    assert not status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS
    assert not status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert (
        client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION) == mav.MAV_RESULT_DENIED
    )
    # No origin yet: no global position, but PX4 streams its local position from boot.
    assert client.wait_message("LOCAL_POSITION_NED", 2.0)
    assert "GLOBAL_POSITION_INT" not in client.latest

    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED
    assert any("Arming denied" in t for t in client.statustexts), client.statustexts
    hb = client.wait_message("HEARTBEAT", 2.0)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == HOLD
    assert not fleet.truth(0).armed
    # Forced arming (param2 = 21196) skips the checks, as on PX4.
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == ACCEPTED
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED

    # Once the GPS has a fix there is a home, the health bits turn on and arming works.
    assert client.wait_message("HOME_POSITION", 6.0)
    assert client.wait_message(
        "SYS_STATUS", 2.0, lambda m: m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    )
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert client.wait_heartbeat_where(lambda hb: hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.mark.timeout(30)
def test_px4_offboard_entry_follows_offboard_check(lockstep):
    # offboardCheck.cpp: OFFBOARD needs one setpoint received within COM_OF_LOSS_T and a
    # valid estimate -- no minimum rate or duration. Disarmed, any mode change is accepted
    # (UserModeIntention::change) and arming checks the mode's requirements. Lockstep: the
    # COM_OF_LOSS_T timing is the simulator's alone.
    ls = lockstep([VehicleSpec(flavor="px4")])
    c = ls.client
    here = tuple(ls.fleet.truth(0).position)
    # Disarmed: OFFBOARD (no setpoint at all) and MANUAL (no RC) are accepted ...
    assert ls.set_mode("OFFBOARD") == ACCEPTED
    assert ls.wait_message("HEARTBEAT", lambda hb: hb.custom_mode == OFFBOARD)
    assert ls.fleet.truth(0).mode == "OFFBOARD"  # no failsafe while disarmed
    # ... but arming in OFFBOARD without a setpoint is not.
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED
    assert any("Arming denied" in t for t in c.statustexts)
    assert ls.set_mode("MANUAL") == ACCEPTED
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED  # no RC
    assert ls.set_mode("AUTO.LOITER") == ACCEPTED
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED

    # Armed: no setpoint -> refused; manual modes (no RC) refused.
    assert ls.set_mode("OFFBOARD") == REJECTED
    assert ls.set_mode("MANUAL") == REJECTED
    assert ls.fleet.truth(0).mode == "AUTO.LOITER"
    # ONE setpoint, then OFFBOARD at once (MAVSDK's offboard example does exactly this).
    c.set_position_target(here, (0.0, 0.0, 0.0), yaw=0.0)
    assert ls.set_mode("OFFBOARD") == ACCEPTED
    assert ls.fleet.truth(0).mode == "OFFBOARD"
    # A setpoint older than COM_OF_LOSS_T (1 s) no longer counts.
    assert ls.set_mode("AUTO.LOITER") == ACCEPTED
    last = ls.fleet.call(lambda v: v.stream.last, 0)
    ls.advance_until(lambda s: s.time - last > 1.05, 2.0)
    assert ls.set_mode("OFFBOARD") == REJECTED
    assert ls.fleet.truth(0).mode == "AUTO.LOITER"


@pytest.mark.timeout(30)
def test_px4_offboard_position_setpoint_needs_a_position_estimate(lockstep):
    ls = lockstep([VehicleSpec(flavor="px4", gps_delay=30.0)])
    ls.client.set_position_target((0.0, 0.0, -2.0), yaw=0.0)
    ls.fleet.advance(0.02)
    assert ls.set_mode("OFFBOARD") == ACCEPTED  # disarmed: accepted ...
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED  # ... not armable
    # An acceleration-only setpoint needs only the attitude: the offboard check passes, the
    # missing home still blocks arming.
    ls.client.set_position_target(acceleration=(0.0, 0.0, 0.0), yaw=0.0)
    ls.fleet.advance(0.02)
    assert ls.fleet.call(lambda v: v._offboard_available(), 0)
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED


@pytest.mark.timeout(30)
def test_px4_offboard_loss_with_rc_goes_to_position_mode_which_brakes_then_holds(lockstep):
    # COM_OBL_RC_ACT 0: position mode, which a pilot's RC makes possible; with centred sticks
    # it brakes from the speed it had at MPC_ACC_HOR and then holds
    # (FlightTaskManualAcceleration). Lockstep.
    ls = lockstep([VehicleSpec(flavor="px4", params=FAST, manual_control=True)])
    c = ls.client
    ls.takeoff_px4(3.0)
    c.set_position_target(velocity=(2.0, 0.0, 0.0), yaw=0.0)
    assert ls.set_mode("OFFBOARD") == ACCEPTED
    for _ in range(120):  # 6 s of 2 m/s north at 20 Hz
        c.set_position_target(velocity=(2.0, 0.0, 0.0), yaw=0.0)
        ls.fleet.advance(0.05)
    # (drag 1 1/s is 2 m/s^2 to make up: the velocity integrator takes a few seconds)
    assert ls.fleet.truth(0).velocity[0] == pytest.approx(2.0, abs=0.3)
    last = ls.fleet.call(lambda v: v.external.received_at, 0)
    switched = ls.advance_until(lambda s: s.mode != "OFFBOARD", 3.0)
    assert switched is not None and switched.mode == "POSCTL"
    assert switched.time - last == pytest.approx(1.0, abs=0.05)  # COM_OF_LOSS_T
    assert switched.failsafe and switched.velocity[0] > 1.4  # still flying the last setpoint
    stopped = ls.advance_until(lambda s: math.hypot(*s.velocity) < 0.05, 5.0)
    assert stopped is not None
    # It kept moving while braking: v^2 / 2a = 0.4 m at MPC_ACC_HOR 3 m/s^2, plus the
    # attitude lag and the velocity integrator still holding the drag compensation ...
    assert 0.4 < stopped.position[0] - switched.position[0] < 3.0
    ls.fleet.advance(2.0)
    held = ls.fleet.truth(0)
    # ... and then holds there, in the air, armed.
    assert math.dist(held.position, stopped.position) < 0.15 and held.armed and not held.on_ground
    assert ls.wait_message(
        "HEARTBEAT",
        lambda hb: hb.custom_mode == px4_mode("POSCTL") and hb.system_status == mav.MAV_STATE_CRITICAL,
    )
    assert any("Failsafe" in t for t in c.statustexts)
    # A commanded mode change clears the failsafe.
    assert ls.set_mode("AUTO.LOITER") == ACCEPTED
    assert ls.wait_message("HEARTBEAT", lambda hb: hb.system_status == mav.MAV_STATE_ACTIVE)


@pytest.mark.timeout(30)
def test_px4_offboard_loss_without_rc_falls_back_to_rtl_and_position_mode_is_refused(lockstep):
    # COM_OBL_RC_ACT 0 without manual control: position mode cannot run (mode_requirements.cpp),
    # and failsafe.cpp's checkModeFallback ends in RTL: the vehicle climbs to RTL_RETURN_ALT
    # and flies home. Commanded, POSCTL and ALTCTL are refused. Lockstep.
    ls = lockstep([VehicleSpec(flavor="px4", params=FAST)])
    c = ls.client
    ls.takeoff_px4(3.0)
    assert ls.set_mode("POSCTL") == REJECTED and ls.set_mode("ALTCTL") == REJECTED
    here = tuple(ls.fleet.truth(0).position)
    c.set_position_target((here[0] + 20.0, here[1], here[2]), (0.0, 0.0, 0.0), yaw=0.0)
    assert ls.set_mode("OFFBOARD") == ACCEPTED
    for _ in range(100):  # 5 s towards a point 20 m north
        c.set_position_target((here[0] + 20.0, here[1], here[2]), (0.0, 0.0, 0.0), yaw=0.0)
        ls.fleet.advance(0.05)
    away = ls.fleet.truth(0).position
    assert away[0] - here[0] > 5.0
    last = ls.fleet.call(lambda v: v.external.received_at, 0)
    switched = ls.advance_until(lambda s: s.mode != "OFFBOARD", 3.0)
    assert switched is not None and switched.mode == "AUTO.RTL" and switched.failsafe
    assert switched.time - last == pytest.approx(1.0, abs=0.05)  # COM_OF_LOSS_T
    # on its way home: it climbs above where it was and comes back towards home
    ls.fleet.advance(6.0)
    now = ls.fleet.truth(0)
    assert now.mode == "AUTO.RTL" and now.armed and now.position[2] < away[2] - 1.0
    assert ls.wait_message(
        "HEARTBEAT",
        lambda hb: hb.custom_mode == px4_mode("AUTO.RTL") and hb.system_status == mav.MAV_STATE_CRITICAL,
    )


@pytest.mark.timeout(30)
def test_px4_hold_entered_in_flight_stops_at_the_braking_point_without_going_back(lockstep):
    # Loiter::on_activation: a multirotor loiters at its braking stop, v (v / (2 MPC_ACC_HOR)
    # + 0.6 s) ahead (2 m/s: 1.87 m), instead of overshooting its entry point and coming back.
    ls = lockstep([VehicleSpec(flavor="px4", params=FAST)])
    c = ls.client
    ls.takeoff_px4(3.0)
    c.set_position_target(velocity=(2.0, 0.0, 0.0), yaw=0.0)
    assert ls.set_mode("OFFBOARD") == ACCEPTED
    for _ in range(120):  # 6 s of 2 m/s north
        c.set_position_target(velocity=(2.0, 0.0, 0.0), yaw=0.0)
        ls.fleet.advance(0.05)
    entry = ls.fleet.truth(0)
    assert ls.set_mode("AUTO.LOITER") == ACCEPTED
    v = entry.velocity[0]
    expected = v * (v / (2 * 3.0) + 0.6)
    north = []
    for _ in range(160):  # 8 s
        ls.fleet.advance(0.05)
        north.append(ls.fleet.truth(0).position[0] - entry.position[0])
    assert north[-1] == pytest.approx(expected, abs=0.3)
    # it did not come back from past its entry point's braking stop: the hold point is ahead
    # (the old model held the entry point, 1.9 m behind the stop). PX4 reaches it on a
    # jerk-limited path; the simulator's position step overshoots it by ~0.3 m.
    assert max(north) < north[-1] + 0.4
    assert math.hypot(*ls.fleet.truth(0).velocity[:2]) < 0.05


@pytest.mark.timeout(30)
@pytest.mark.parametrize("disarm_land", [2.0, 0.0])
def test_px4_offboard_loss_land_then_auto_disarm(lockstep, disarm_land):
    # COM_OBL_RC_ACT 4: land; then COM_DISARM_LAND after the land detector's "landed"
    # (0 disables the auto-disarm). Lockstep.
    params = {**FAST, "COM_OBL_RC_ACT": 4, "COM_DISARM_LAND": disarm_land}
    ls = lockstep([VehicleSpec(flavor="px4", params=params)])
    ls.takeoff_px4(3.0)
    here = tuple(ls.fleet.truth(0).position)
    ls.client.set_position_target(here, (0.0, 0.0, 0.0), yaw=0.0)
    assert ls.set_mode("OFFBOARD") == ACCEPTED
    assert ls.advance_until(lambda s: s.mode == "AUTO.LAND", 2.0)
    landed = ls.advance_until(lambda s: s.landed, 10.0)
    assert landed is not None
    landed_at = ls.fleet.call(lambda v: v.landed_at, 0)
    if disarm_land > 0:
        disarmed = ls.advance_until(lambda s: not s.armed, 4.0)
        assert disarmed is not None
        assert disarmed.time - landed_at == pytest.approx(disarm_land, abs=0.05)
        assert ls.wait_message("HEARTBEAT", lambda hb: not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    else:
        ls.fleet.advance(3.0)
        assert ls.fleet.truth(0).armed


@pytest.mark.timeout(30)
def test_px4_disarm_in_air_is_rejected_and_kill_is_not(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", params=FAST)])
    client = clients(port)
    client.heartbeat()
    takeoff(client, fleet)
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == REJECTED
    assert any("Disarming denied" in t for t in client.statustexts)
    assert fleet.truth(0).armed and not fleet.truth(0).on_ground
    assert client.wait_heartbeat_where(lambda hb: hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    # Kill (forced disarm): motors stop, the vehicle falls to the ground and stays there.
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACCEPTED
    assert wait_truth(fleet, 0, lambda s: s.on_ground, 3.0)
    time.sleep(0.5)
    s = fleet.truth(0)
    assert s.position[2] == 0.0 and not s.armed  # never below ground


@pytest.mark.timeout(30)
def test_px4_auto_disarm_when_armed_without_takeoff(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", params={"COM_DISARM_PRFLT": 2.0})])
    client = clients(port)
    client.heartbeat()
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    armed_at = fleet.call(lambda v: v.armed_at, 0)
    assert client.wait_heartbeat_where(lambda hb: hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    disarmed = first_truth(fleet, 0, lambda s: not s.armed, 4.0)
    assert disarmed is not None
    assert disarmed.time - armed_at == pytest.approx(2.0, abs=0.1)  # sim clock
    assert client.wait_heartbeat_where(lambda hb: not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 2.0)
    assert fleet.truth(0).on_ground
