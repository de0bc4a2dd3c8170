"""The vehicle model seen through the wire: tilt and thrust limits, ground contact, wind,
navigation noise. Commands go over UDP; the true state comes from the fleet."""

from __future__ import annotations

import math
import statistics
import time

import pytest
from conftest import FAST, SetpointStreamer, set_mode, takeoff
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.sim import NoiseSpec, VehicleSpec, WindSpec
from companion.sim.physics import GRAVITY


def tilt(s) -> float:
    return math.degrees(math.acos(min(1.0, math.cos(s.roll) * math.cos(s.pitch))))


@pytest.mark.timeout(40)
@pytest.mark.parametrize("tilt_max", [45.0, 30.0])
def test_acceleration_setpoint_is_limited_by_tilt_and_keeps_altitude(make_fleet, clients, tilt_max):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", params={**FAST, "MPC_TILTMAX_AIR": tilt_max})])
    client = clients(port)
    client.heartbeat()
    assert fleet.truth(0).on_ground and fleet.truth(0).position[2] == 0.0
    takeoff(client, fleet)
    hold = tuple(fleet.truth(0).position)
    stream = SetpointStreamer(client, hold, rate=20.0)
    time.sleep(1.2)
    assert set_mode(client, "OFFBOARD") == mav.MAV_RESULT_ACCEPTED
    stream.stop()

    # Acceleration-only setpoint far beyond what the tilt limit allows: 20 m/s^2 north.
    samples = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        client.set_position_target(acceleration=(20.0, 0.0, 0.0), yaw=0.0)
        samples.append(fleet.truth(0))
        time.sleep(0.02)
    settled = [s for s in samples if s.time - samples[0].time > 0.4]
    max_tilt = max(tilt(s) for s in samples)
    # The tilt SETPOINT is limited; the second-order attitude response (damping ~0.7)
    # overshoots it by a few percent, as a real vehicle's does.
    assert max_tilt <= tilt_max * 1.08
    assert max_tilt > tilt_max - 2.0  # it does use the authority it has
    expected = GRAVITY * math.tan(math.radians(tilt_max))
    # The horizontal thrust is g tan(tilt); drag (k_d v) takes part of it as speed builds.
    drag = fleet.vehicle(0).airframe.drag
    thrust_north = statistics.mean(s.acceleration[0] + drag * s.velocity[0] for s in settled)
    assert thrust_north == pytest.approx(expected, rel=0.15)
    # Vertical thrust has priority: altitude roughly kept while tilted to the limit. (An
    # acceleration-only setpoint has no vertical feedback, and PX4 scales the collective by
    # the commanded tilt while the real tilt still lags it: some climb in the transient.)
    assert max(abs(s.position[2] - hold[2]) for s in samples) < 1.0
    full = GRAVITY / 0.5
    assert all(s.thrust <= full + 1e-6 for s in samples)


@pytest.mark.timeout(40)
def test_position_hold_in_wind(lockstep):
    # Lockstep: the settling time is measured on the simulator clock alone.
    wind = 2.0
    ls = lockstep([VehicleSpec(flavor="px4", params=FAST, wind=WindSpec(mean=(0.0, wind, 0.0)))])
    ls.takeoff_px4(3.0)
    target = (0.0, 0.0, -3.0)
    # The wind's drag (SIH_KDV-like 1 1/s: 2 m/s^2) pushes it east while the velocity
    # integrator (MPC_XY_VEL_I_ACC 0.4) builds up; then it holds the takeoff point ...
    assert ls.advance_until(lambda s: math.dist(s.position, target) < 0.1, 20.0)
    ls.fleet.advance(2.0)
    s = ls.fleet.truth(0)
    assert math.dist(s.position, target) < 0.1
    # ... leaning into the wind (west = negative roll) by atan(drag * wind / g).
    drag = ls.fleet.vehicle(0).airframe.drag
    assert math.degrees(s.roll) == pytest.approx(-math.degrees(math.atan(drag * wind / GRAVITY)), abs=0.6)
    assert ls.wait_message("HEARTBEAT", lambda hb: hb.custom_mode == (4 << 16) | (3 << 24))


@pytest.mark.timeout(40)
def test_navigation_noise_is_reported_and_flown(make_fleet, clients):
    sigma = 0.3
    fleet, port = make_fleet(
        [VehicleSpec(flavor="px4", noise=NoiseSpec(position_std=sigma, position_tau=0.5))]
    )
    client = clients(port)
    client.heartbeat()
    diffs, truth_z = [], []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 4.0:
        lp = client.wait_message("LOCAL_POSITION_NED", 1.0)
        s = fleet.truth(0)
        diffs.append(lp.x - s.position[0])
        truth_z.append(s.position[2])
        time.sleep(0.05)
    # The reported position wanders around the truth with the configured spread ...
    assert 0.4 * sigma < statistics.pstdev(diffs) < 2.0 * sigma
    # ... but the vehicle on the ground does not move and never sinks.
    assert all(z == 0.0 for z in truth_z)
    gps = client.wait_message("GPS_RAW_INT", 2.0)
    assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 10
