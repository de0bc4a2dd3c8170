"""Flights over a bad link: the bound the daemon flies within, and what it does beyond it.

The bound (README, "Reliability"): on each vehicle link, both directions, up to 30 % datagram
loss, 200 ms one-way latency with 30 ms jitter, 5 % duplicated and 5 % reordered datagrams,
all at once. Within it a mission completes: every vehicle at its goal, the rod kept, the
pillar cleared. Beyond it (a link silent for longer than ``link_timeout_s``, or positions
missing for twice that) every vehicle
holds and the reason names the vehicle and what it lost.
"""

from __future__ import annotations

import numpy as np
from flights import (
    MISSIONS,
    assert_rod_and_pillar,
    flight_window,
    fly_and_land,
    flying,
    truth_mode,
    wait_flying,
)

from companion.daemon.executor import MissionState
from companion.mavlink.impairment import Impairment
from companion.mission import load_mission

#: The worst link a mission is promised to complete over (each direction, each vehicle).
WORST_LINK = Impairment(loss=0.30, latency=0.200, jitter=0.030, duplicate=0.05, reorder=0.05)


def test_rod_mission_completes_over_the_worst_link_in_the_bound(tmp_path):
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    with flying(mission, "px4", tmp_path, vehicle_spec={"impairment": WORST_LINK}) as (
        fleet,
        daemon,
        recorder,
    ):
        run = fly_and_land(daemon, mission)
        samples = recorder.between(*flight_window(daemon))
        dropped = [fleet.link(i).stats.dropped_in for i in range(2)]
    assert daemon.events.find("fault") == []
    assert min(dropped) > 100  # the impairment really was there
    for v in mission.vehicles:
        error = np.linalg.norm(samples[-1][v.name] - np.array(v.goal.position))
        assert error <= 0.3, f"{v.name} ended {error:.3f} m from its goal"
    # The rod is two vehicles each fed over its own bad link: their setpoints arrive with
    # independent jitter (30 ms std), losses and reorderings (50 ms), so one can fly up to
    # ~0.1 s behind the other, and at the mission's 3 m/s that is up to 0.2 m of rod: 10 %
    # here (measured: 2.181 m in one of five runs; an unimpaired link keeps 5 %, test_daemon_flight).
    assert_rod_and_pillar(mission, samples, rod_tolerance_rel=0.10)
    print(f"worst tracking error reported {run.executor.outcome.max_tracking_error_m:.2f} m")


def test_beyond_the_bound_every_vehicle_holds_with_the_reason(tmp_path):
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    with flying(mission, "px4", tmp_path) as (fleet, daemon, _recorder):
        run = daemon.fly(mission)
        wait_flying(daemon, 0.5)
        # 97 % loss both ways on bravo: silences longer than the 0.5 s link timeout follow
        fleet.link(1).set_impairment(Impairment(loss=0.97), Impairment(loss=0.97))
        assert daemon.wait(states=(MissionState.ABORTED, MissionState.LANDING), timeout=20) in (
            MissionState.ABORTED,
            MissionState.LANDING,
        )
        assert fleet.wait_until(lambda f: truth_mode(f, 0) == "AUTO.LOITER", timeout=2.0), truth_mode(
            fleet, 0
        )
        fault = daemon.events.find("fault")[0]
        # whichever comes first: total silence, or positions missing while a few messages pass
        assert fault["vehicle"] == "bravo", fault
        assert "link lost" in fault["reason"] or "no LOCAL_POSITION_NED" in fault["reason"], fault
        assert run.executor.outcome.reason.startswith("bravo: ")
