"""Takeoff, landing and GUIDED timing as the real autopilots' code produces it, measured in
lockstep on the simulator clock (load-independent); commands and setpoints on the wire."""

from __future__ import annotations

import math

import pytest
from conftest import NAN
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode
from companion.sim import VehicleSpec

ACCEPTED = mav.MAV_RESULT_ACCEPTED


@pytest.mark.timeout(30)
def test_px4_takeoff_accepted_before_ready_amsl_ramp_and_back_to_hold(lockstep):
    ls = lockstep([VehicleSpec(flavor="px4", gps_delay=3.0)])
    assert ls.fleet.truth(0).geo is not None and ls.fleet.vehicle(0).home is None
    # Disarmed and without a position yet: NAV_TAKEOFF is accepted (a mode change), with
    # param7 an AMSL altitude: 4 m above the 488 m home.
    assert ls.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 492.0) == ACCEPTED
    assert ls.fleet.truth(0).mode == "AUTO.TAKEOFF"
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert ls.advance_until(lambda s: ls.fleet.vehicle(0).home is not None, 4.0)
    # Armed in AUTO.TAKEOFF it takes off: spool-up (COM_SPOOLUP_TIME 1 s), then the climb
    # rate ramps (MPC_TKO_RAMP_T 3 s from -g/MPC_Z_VEL_P_ACC to MPC_TKO_SPEED 1.5 m/s).
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    armed_at = ls.fleet.sim_time
    lift = ls.advance_until(lambda s: s.position[2] < -0.05, 5.0)
    assert lift is not None and 2.5 < lift.time - armed_at < 3.3
    at_4m = ls.advance_until(lambda s: s.position[2] < -3.8, 10.0)
    assert at_4m is not None
    # ~1 m/s on average from lift-off, not MPC_TKO_SPEED all the way.
    average = 3.8 / (at_4m.time - lift.time)
    assert 0.8 < average < 1.3
    hold = ls.advance_until(lambda s: s.mode == "AUTO.LOITER", 5.0)
    assert hold is not None and hold.position[2] == pytest.approx(-4.0, abs=0.3)
    # Land: AUTO.LAND, auto-disarm, and back to the last mode that does not prevent arming.
    assert ls.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    disarmed = ls.advance_until(lambda s: not s.armed, 20.0)
    assert disarmed is not None and disarmed.mode == "AUTO.LOITER" and disarmed.on_ground


@pytest.mark.timeout(30)
def test_px4_takeoff_below_the_minimum_uses_mis_takeoff_alt(lockstep):
    ls = lockstep([VehicleSpec(flavor="px4", params={"MIS_TAKEOFF_ALT": 3.0})])
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    # MAVProxy's "takeoff 5" sends param7 = 5: 5 m AMSL is below home -> minimum.
    assert ls.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5.0) == ACCEPTED
    assert any("minimum takeoff altitude" in t for t in ls.client.statustexts)
    hold = ls.advance_until(lambda s: s.mode == "AUTO.LOITER", 15.0)
    assert hold is not None and hold.position[2] == pytest.approx(-3.0, abs=0.3)


def _ap_guided_airborne(ls, height: float) -> float:
    assert (
        ls.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(CopterMode.GUIDED))
        == ACCEPTED
    )
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    start = ls.fleet.sim_time
    assert ls.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, height) == ACCEPTED
    reached = ls.advance_until(lambda s: s.position[2] < -(height - 0.05), 15.0)
    assert reached is not None
    return reached.time - start


@pytest.mark.timeout(30)
def test_ardupilot_takeoff_time_and_guided_position_targets_at_20hz(lockstep):
    ls = lockstep([VehicleSpec(flavor="ardupilot")])
    # Spool-up (MOT_SPOOL_TIME 0.5 s) + throttle slew to hover (TKOFF_SLEW_TIME 2 s * 0.5) +
    # a climb shaped at WPNAV_ACCEL_Z 1 m/s^2 / PSC_JERK_Z 5 m/s^3: ~6 s to 5 m (a real
    # Copter 4.7 SITL: 6.6 s), not 5 m / WPNAV_SPEED_UP = 2 s.
    took = _ap_guided_airborne(ls, 5.0)
    assert 5.0 < took < 7.5
    ls.fleet.advance(2.0)
    # A position target 20 m north, re-sent at 20 Hz (a GCS "fly to"): the position
    # controller keeps its kinematic state, so it accelerates at WPNAV_ACCEL (2.5 m/s^2)
    # instead of restarting from rest on every copy of the target.
    p0 = ls.fleet.truth(0).position
    goal = (p0[0] + 20.0, p0[1], p0[2])
    speeds = []
    for _ in range(80):  # 4 s
        ls.client.set_position_target(goal, yaw=0.0)
        ls.fleet.advance(0.05)
        speeds.append(ls.fleet.truth(0).velocity[0])
    assert max(speeds) > 4.0
    assert ls.fleet.truth(0).position[0] - p0[0] > 8.0
    for _ in range(160):
        ls.client.set_position_target(goal, yaw=0.0)
        ls.fleet.advance(0.05)
    assert math.dist(ls.fleet.truth(0).position, goal) < 0.3
