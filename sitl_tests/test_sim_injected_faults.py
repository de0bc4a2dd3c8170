"""Faults the simulator injects for the daemon's tests: an autopilot power cycle in flight, and
a GPS jump the estimator accepts. Lockstep: simulated time moves only when the test says so."""

from __future__ import annotations

import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.sim import VehicleSpec


def _airborne_px4(lockstep, height=5.0):
    ls = lockstep([VehicleSpec(flavor="px4", params={"MIS_TAKEOFF_ALT": height})])
    ls.fleet.advance(1.0)
    ls.sync()
    ls.takeoff_px4(height)
    return ls


def test_power_cycle_in_flight_falls_silent_and_boots_afresh(lockstep):
    ls = _airborne_px4(lockstep)
    assert ls.fleet.truth(0).armed and not ls.fleet.truth(0).on_ground
    before = ls.client.latest["ATTITUDE"].time_boot_ms
    ls.fleet.power_cycle(0, downtime_s=2.0)
    ls.client.wait_for(lambda: False, 0.3)  # let the datagrams already sent arrive
    counts = dict(ls.client.counts)
    ls.fleet.advance(1.9)
    ls.client.wait_for(lambda: False, 0.3)
    assert dict(ls.client.counts) == counts  # silent while down
    assert ls.fleet.truth(0).on_ground  # motors off: it fell (5 m in ~1 s)
    since = time.monotonic()
    ls.fleet.advance(1.2)  # (Lockstep.sync would wait for the old boot's clock)
    beat = ls.client.wait_message("HEARTBEAT", 2.0, after=since)
    assert beat is not None and not beat.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert not ls.fleet.truth(0).armed
    att = ls.client.wait_message("ATTITUDE", 2.0, after=since)
    assert att.time_boot_ms <= 1300 < before  # a new boot: its clock restarted


def test_gps_jump_moves_the_estimate_and_the_vehicle_follows_it(lockstep):
    ls = _airborne_px4(lockstep)
    held = np.array(ls.fleet.truth(0).position)
    ls.fleet.gps_jump(0, (0.0, 5.0, 0.0))
    ls.fleet.advance(0.05)
    s = ls.fleet.truth(0)
    assert np.allclose(
        s.estimate_position - s.position, (0.0, 5.0, 0.0), atol=0.01
    )  # (estimate: before the step)
    jumped_ms = ls.fleet.sim_time * 1000.0 - 50.0
    lp = ls.wait_message("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > jumped_ms)  # sent after the jump
    assert abs(lp.y - (s.position[1] + 5.0)) < 0.2  # what it reports is the estimate
    # holding its (estimated) position, the controller flies the truth 5 m west
    s = ls.advance_until(lambda s: abs(s.position[1] - (held[1] - 5.0)) < 0.3, sim_timeout=15.0)
    assert s is not None, ls.fleet.truth(0).position
