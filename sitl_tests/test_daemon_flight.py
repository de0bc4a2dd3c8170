"""The daemon flies missions on simulated PX4 and ArduPilot vehicles over real loopback UDP.

Each test starts a SimFleet with one vehicle per mission vehicle, on the ground below its
start point (so every vehicle has its own home and local origin), and a Daemon pointed at
them; the flight is judged from the simulator's TRUE state, sampled in the mission frame
while it flies, and from what the vehicles received on the wire.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import MavClient, free_port_block, wait_for
from flights import (
    MISSIONS,
    assert_rod_and_pillar,
    flight_window,
    fly_and_land,
    flying,
    truth_mode,
    wait_flying,
)

from companion.daemon.executor import MissionState, Phase
from companion.daemon.service import MissionRejected
from companion.mavlink.impairment import Impairment
from companion.mission import load_mission, parse_mission


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_rod_around_pillar_flown_by_the_daemon(flavor, tmp_path):
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    with flying(mission, flavor, tmp_path) as (fleet, daemon, recorder):
        fly_and_land(daemon, mission)
        t0, t_end = flight_window(daemon)
        samples = recorder.between(t0, t_end)
        # vehicles with different homes: their local frames differ, the mission frame is one
        homes = [fleet.vehicle(i).cfg.home for i in range(len(mission.vehicles))]
        assert homes[0] != homes[1]
    assert len(samples) > 50
    final = samples[-1]
    for v in mission.vehicles:
        error = np.linalg.norm(final[v.name] - np.array(v.goal.position))
        assert error <= 0.3, f"{v.name} ended {error:.3f} m from its goal"
    assert_rod_and_pillar(mission, samples)


def test_swap4_keeps_separation(tmp_path):
    mission = load_mission(MISSIONS / "swap4.yaml")
    with flying(mission, "px4", tmp_path) as (_fleet, daemon, recorder):
        fly_and_land(daemon, mission)
        samples = recorder.between(*flight_window(daemon))
    names = [v.name for v in mission.vehicles]
    closest = min(
        np.linalg.norm(s[i] - s[j]) for s in samples for k, i in enumerate(names) for j in names[k + 1 :]
    )
    # the plan keeps exactly `separation`; allow the tracking error on both vehicles
    assert closest >= 0.8 * mission.separation, f"closest approach {closest:.3f} m"
    for v in mission.vehicles:
        assert np.linalg.norm(samples[-1][v.name] - np.array(v.goal.position)) <= 0.3


def test_link_cut_mid_flight_others_hold_within_1s(tmp_path):
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    with flying(mission, "px4", tmp_path) as (fleet, daemon, _recorder):
        run = daemon.fly(mission)
        wait_flying(daemon)
        cut = time.monotonic()
        fleet.link(1).set_impairment(Impairment(loss=1.0), Impairment(loss=1.0))  # bravo goes silent
        assert fleet.wait_until(lambda f: truth_mode(f, 0) == "AUTO.LOITER", timeout=1.0), (
            f"alpha is {truth_mode(fleet, 0)} 1 s after bravo's link was cut"
        )
        held_after = time.monotonic() - cut
        faults = daemon.events.find("fault")
        assert faults and faults[0]["vehicle"] == "bravo" and "link lost" in faults[0]["reason"]
        assert run.executor.runs["bravo"].phase is Phase.LOST
    assert held_after <= 1.0


def test_pilot_mode_change_all_hold(tmp_path):
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    gcs = free_port_block(1)
    # (a pilot with an RC: PX4 runs position mode only with manual control)
    with flying(mission, "px4", tmp_path, gcs_port=gcs, vehicle_spec={"manual_control": True}) as (
        fleet,
        daemon,
        _recorder,
    ):
        client = MavClient(gcs, target_system=2)
        try:
            run = daemon.fly(mission)
            wait_flying(daemon)
            client.conn.mav.command_long_send(2, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0)  # DO_SET_MODE POSCTL
            assert fleet.wait_until(lambda f: truth_mode(f, 0) == "AUTO.LOITER", timeout=2.0), truth_mode(
                fleet, 0
            )
            assert truth_mode(fleet, 1) == "POSCTL"  # the pilot's vehicle is left to the pilot
            fault = daemon.events.find("fault")[0]
            assert fault["vehicle"] == "bravo" and "mode changed to POSCTL" in fault["reason"]
            assert run.executor.runs["bravo"].phase is Phase.PILOT
        finally:
            client.close()


def test_gust_over_tracking_bound_holds(tmp_path):
    from companion.sim.environment import Wind, WindSpec

    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    with flying(mission, "px4", tmp_path, tracking_limit_m=1.0) as (fleet, daemon, _recorder):
        run = daemon.fly(mission)
        wait_flying(daemon, 0.5)

        def gust(vehicle):
            vehicle.wind = Wind(WindSpec(mean=(0.0, 25.0, 0.0)))  # a 25 m/s blast from the west

        fleet.call(gust, 0)
        assert daemon.wait(states=(MissionState.ABORTED, MissionState.LANDING), timeout=10) in (
            MissionState.ABORTED,
            MissionState.LANDING,
        )
        fault = daemon.events.find("fault")[0]
        assert fault["vehicle"] == "alpha" and "tracking error" in fault["reason"]
        assert fleet.wait_until(lambda f: truth_mode(f, 1) == "AUTO.LOITER", timeout=1.0), truth_mode(
            fleet, 1
        )
        assert run.executor.outcome.reason.startswith("alpha: tracking error")


def test_infeasible_mission_nothing_armed(tmp_path):
    text = (MISSIONS / "rod_around_pillar.yaml").read_text()
    # both goals beside the pillar's axis, inside its keep-out: the planner must report it
    text = text.replace("goal:  {position: [20, -1, -3]", "goal:  {position: [10, -1, -3]")
    text = text.replace("goal:  {position: [20, 1, -3]", "goal:  {position: [10, 1, -3]")
    mission = parse_mission(text, "infeasible.yaml")
    with flying(mission, "px4", tmp_path) as (fleet, daemon, _recorder):
        with pytest.raises(MissionRejected, match="plan failed"):
            daemon.fly(mission)
        time.sleep(1.0)
        assert not fleet.truth(0).armed and not fleet.truth(1).armed
        rejected = daemon.events.find("plan_rejected")
        assert rejected and rejected[0]["reason"]
        assert daemon.current is None


def test_land_commanded_mid_flight_lands_where_it_is(tmp_path):
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    with flying(mission, "px4", tmp_path) as (fleet, daemon, _recorder):
        run = daemon.fly(mission)
        wait_flying(daemon, 2.0)
        where = np.array(fleet.mission_position("alpha"))
        run.executor.land()
        assert daemon.wait(states=(MissionState.FINISHED,), timeout=40) is MissionState.FINISHED
        landed = np.array(fleet.mission_position("alpha"))
    # it stops and comes down near where it was, never back towards its start point
    assert where[0] > 3.0
    assert np.linalg.norm(landed[:2] - where[:2]) < 3.0, (where, landed)
    assert "landed before completion" in run.executor.outcome.reason


def test_a_pilot_taking_a_holding_vehicle_is_not_fought(tmp_path):
    """Holding at the goal, a pilot switches alpha to AUTO.LAND: the daemon lets go of it (phase
    PILOT) and sends it no mode command afterwards (checked in the daemon's own tlog)."""
    from pymavlink import mavutil

    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    gcs = free_port_block(1)
    with flying(mission, "px4", tmp_path, gcs_port=gcs) as (fleet, daemon, _recorder):
        client = MavClient(gcs, target_system=1)
        try:
            run = daemon.fly(mission)
            assert daemon.wait(timeout=90) is MissionState.COMPLETE
            assert fleet.wait_until(lambda f: truth_mode(f, 0) == "AUTO.LOITER", timeout=3.0)
            assert wait_for(lambda: run.executor.runs["alpha"].mode_seen, 3.0)
            changed_at = time.time()
            client.conn.mav.command_long_send(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0)  # the pilot: AUTO.LAND
            assert wait_for(lambda: run.executor.runs["alpha"].phase is Phase.PILOT, 3.0)
            time.sleep(2.0)
            assert run.executor.runs["alpha"].phase is Phase.PILOT
            tlog = daemon.tlog_path
        finally:
            client.close()
    log = mavutil.mavlink_connection(str(tlog))
    fought = []
    while (m := log.recv_match(type="COMMAND_LONG")) is not None:
        if (
            m.get_srcComponent() == 191
            and m.target_system == 1
            and m.command == 176
            and m._timestamp > changed_at
        ):
            fought.append(m)
    assert fought == []
