"""A third-party client (MAVSDK, native v4 API, nothing else) flies a PX4-flavored vehicle.

* health and home ok, parameters, arm, take off to 5 m, OFFBOARD entered the way MAVSDK's
  examples do it (one setpoint, then ``offboard.start()`` at once: PX4's offboardCheck
  needs one setpoint within COM_OF_LOSS_T, nothing more), a move 10 m north with
  ``set_position_velocity_acceleration_ned``, land, disarm;
* MAVSDK's canonical offboard example from the ground: arm, one setpoint, start, fly a few
  setpoints, stop (Hold), land.
"""

from __future__ import annotations

import math
import time

import pytest
from conftest import wait_for, wait_truth
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AccelerationNed, Offboard, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

from companion.sim import VehicleSpec


def min_jerk(t: float, duration: float, distance: float):
    """Position, velocity, acceleration of a rest-to-rest minimum-jerk move."""
    s = min(max(t / duration, 0.0), 1.0)
    return (
        distance * (10 * s**3 - 15 * s**4 + 6 * s**5),
        distance * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
        distance * (60 * s - 180 * s**2 + 120 * s**3) / duration**2,
    )


@pytest.mark.timeout(90)
def test_mavsdk_flies_px4_vehicle_in_offboard(make_fleet):
    fleet, port = make_fleet([VehicleSpec(flavor="px4")])
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = mavsdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the simulated autopilot"
        telemetry, action = Telemetry(system), Action(system)
        offboard, param = Offboard(system), Param(system)

        # Health (SYS_STATUS bits) and home (HOME_POSITION) as MAVSDK judges them.
        assert wait_for(lambda: telemetry.health().is_armable and telemetry.health_all_ok(), 10.0), (
            telemetry.health()
        )
        assert telemetry.health().is_home_position_ok
        home = telemetry.home()
        assert home.latitude_deg == pytest.approx(47.397742, abs=1e-6)
        assert home.absolute_altitude_m == pytest.approx(488.0, abs=0.05)

        # Parameter protocol through MAVSDK (PX4 bytewise encoding for ints).
        param.set_param_float("MPC_TKO_SPEED", 2.5)
        param.set_param_float("MPC_LAND_SPEED", 1.5)
        # No auto-disarm after landing: the explicit disarm below must do it.
        param.set_param_float("COM_DISARM_LAND", -1.0)
        assert param.get_param_float("MPC_LAND_SPEED") == pytest.approx(1.5)
        assert param.get_param_int("COM_OBL_RC_ACT") == 0
        action.set_takeoff_altitude(5.0)  # writes MIS_TAKEOFF_ALT
        assert action.get_takeoff_altitude() == pytest.approx(5.0)

        action.arm()
        assert wait_for(telemetry.armed, 3.0)
        action.takeoff()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.TAKEOFF, 3.0)
        assert wait_for(
            lambda: (
                telemetry.flight_mode() == FlightMode.HOLD and telemetry.position().relative_altitude_m > 4.7
            ),
            15.0,
        )
        assert telemetry.in_air()
        assert fleet.truth(0).position[2] == pytest.approx(-5.0, abs=0.3)

        # OFFBOARD as MAVSDK's examples enter it: one setpoint, then start at once.
        start = telemetry.position_velocity_ned().position
        n0, e0, d0 = start.north_m, start.east_m, -5.0
        offboard.set_position_velocity_acceleration_ned(
            PositionNedYaw(n0, e0, d0, 0.0),
            VelocityNedYaw(0.0, 0.0, 0.0, 0.0),
            AccelerationNed(0.0, 0.0, 0.0),
        )
        offboard.start()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0)

        # 10 m north along a minimum-jerk trajectory, pos + vel + acc at 50 Hz.
        duration, distance = 5.0, 10.0
        t0 = time.monotonic()
        while True:
            t = time.monotonic() - t0
            p, v, a = min_jerk(t, duration, distance)
            offboard.set_position_velocity_acceleration_ned(
                PositionNedYaw(n0 + p, e0, d0, 0.0),
                VelocityNedYaw(v, 0.0, 0.0, 0.0),
                AccelerationNed(a, 0.0, 0.0),
            )
            if t > duration + 2.0:
                break
            time.sleep(0.02)

        # A stock PX4 (default gains, SIH drag) trails and overshoots such a move by
        # decimetres (see test_sim_tracking.py); it settles on the goal while MAVSDK keeps
        # re-sending the last setpoint.
        goal = (n0 + distance, e0, d0)
        assert math.dist(fleet.truth(0).position, goal) < 1.0, fleet.truth(0).position

        def reported_near_goal():
            p = telemetry.position_velocity_ned().position
            return math.dist((p.north_m, p.east_m, p.down_m), goal) < 0.2

        assert wait_for(reported_near_goal, 12.0)
        assert math.dist(fleet.truth(0).position, goal) < 0.25
        assert telemetry.flight_mode() == FlightMode.OFFBOARD

        action.land()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 3.0)
        assert wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 15.0)
        assert fleet.truth(0).position[2] == pytest.approx(0.0, abs=1e-6)  # on the ground
        assert telemetry.armed()
        action.disarm()
        assert wait_for(lambda: not telemetry.armed(), 3.0)
        assert not fleet.truth(0).armed
    finally:
        mavsdk.destroy()


@pytest.mark.timeout(60)
def test_mavsdk_canonical_offboard_example_from_the_ground(make_fleet):
    # MAVSDK's offboard example, unchanged in substance: no takeoff command; the vehicle
    # lifts off in OFFBOARD because the setpoints ask it to climb.
    fleet, port = make_fleet([VehicleSpec(flavor="px4", params={"MPC_LAND_SPEED": 1.5})])
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = mavsdk.first_autopilot(10.0)
        assert system is not None
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        assert wait_for(
            lambda: telemetry.health().is_global_position_ok and telemetry.health().is_home_position_ok, 10.0
        )
        action.arm()
        offboard.set_position_velocity_acceleration_ned(
            PositionNedYaw(0.0, 0.0, 0.0, 0.0),
            VelocityNedYaw(0.0, 0.0, 0.0, 0.0),
            AccelerationNed(0.0, 0.0, 0.0),
        )
        offboard.start()
        assert offboard.is_active()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0)

        # A few setpoints: climb 3 m, then 3 m east, each a 3 s minimum-jerk segment.
        for dn, de, dd in ((0.0, 0.0, -3.0), (0.0, 3.0, 0.0)):
            here = fleet.truth(0).setpoint_position
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) <= 3.0:
                p, v, a = min_jerk(t, 3.0, 1.0)
                offboard.set_position_velocity_acceleration_ned(
                    PositionNedYaw(here[0] + dn * p, here[1] + de * p, here[2] + dd * p, 0.0),
                    VelocityNedYaw(dn * v, de * v, dd * v, 0.0),
                    AccelerationNed(dn * a, de * a, dd * a),
                )
                time.sleep(0.05)
        assert telemetry.in_air()
        assert wait_truth(fleet, 0, lambda s: math.dist(s.position, (0.0, 3.0, -3.0)) < 0.3, 10.0)

        offboard.stop()  # MAVSDK switches to Hold
        assert not offboard.is_active()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0)
        action.land()
        assert wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 15.0)
        # COM_DISARM_LAND (2 s): PX4 disarms by itself and is back in Hold.
        assert wait_for(lambda: not telemetry.armed(), 5.0)
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0)
    finally:
        mavsdk.destroy()
