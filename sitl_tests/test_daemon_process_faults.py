"""Vehicle and process faults: the daemon killed in flight and restarted, a vehicle that never
becomes healthy, a vehicle that reboots in flight, a GPS jump on one vehicle.

The promises: nothing stale is ever flown (a restarted daemon takes over no airborne vehicle,
it reports what it found and leaves each to its failsafe), a mission never starts on a vehicle
that is not ready, and a fault on one vehicle makes every vehicle hold with the reason given.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from conftest import free_port_block, wait_for
from flights import MISSIONS, flying, truth_mode, wait_flying
from pymavlink import mavutil

from companion.daemon.config import DaemonConfig, VehicleConfig
from companion.daemon.executor import MissionState
from companion.daemon.service import Daemon
from companion.demo import SIM_DRAG_PER_S
from companion.mission import load_mission
from companion.sim import SimFleet
from companion.sim.fleet import mission_specs

ROD = MISSIONS / "rod_around_pillar.yaml"


def _events(path: Path):
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # the line being written when the process was killed
            pass
    return out


def _setpoints_sent(tlog: Path):
    log = mavutil.mavlink_connection(str(tlog))
    n = 0
    while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        n += m.get_srcComponent() == 191
    return n


def test_daemon_killed_in_flight_restarted_takes_nothing_over(tmp_path):
    mission = load_mission(ROD)
    origin, specs = mission_specs(mission, "px4")
    # COM_OBL_RC_ACT 5 (Hold), as the README tells users to set it: the default (position
    # mode) falls back to RTL without an RC, as here
    specs = [replace(sp, params={"COM_OBL_RC_ACT": 5}) for sp in specs]
    base = free_port_block(len(specs))
    vehicles = [
        VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", "px4", drag_per_s=SIM_DRAG_PER_S)
        for i, v in enumerate(mission.vehicles)
    ]
    config = tmp_path / "companion.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "vehicles": [
                    {"name": v.name, "url": v.url, "flavor": v.flavor, "drag_per_s": v.drag_per_s}
                    for v in vehicles
                ],
                "log_dir": "first",
                "health_timeout_s": 30,
            }
        )
    )
    with SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin) as fleet:
        stderr = (tmp_path / "first.stderr").open("w")  # a file: a full pipe would block the daemon
        first = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "daemon", "--config", str(config), "--fly", str(ROD)],
            cwd=tmp_path,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
        try:
            assert wait_for(
                lambda: any(
                    e["event"] == "mission_start"
                    for f in (tmp_path / "first").glob("*.jsonl")
                    for e in _events(f)
                ),
                90.0,
            ), (tmp_path / "first.stderr").read_text()[-3000:]
            time.sleep(1.5)  # mid-flight
            first.send_signal(signal.SIGKILL)  # no shutdown path at all: the process is gone
            first.wait(timeout=10)
        finally:
            if first.poll() is None:
                first.kill()
            stderr.close()
        killed_at = [np.array(fleet.mission_position(i)) for i in range(2)]
        # Each vehicle falls into its own offboard-loss failsafe (COM_OF_LOSS_T, then
        # COM_OBL_RC_ACT: Hold) and stays in the air.
        assert fleet.wait_until(
            lambda f: all(truth_mode(f, i) == "AUTO.LOITER" for i in range(2)), timeout=5.0
        ), [truth_mode(fleet, i) for i in range(2)]
        modes = [truth_mode(fleet, i) for i in range(2)]

        cfg = DaemonConfig(
            vehicles=tuple(vehicles), log_dir=tmp_path / "second", mission_dir=tmp_path, health_timeout_s=30.0
        )
        # stopped at the hold point (a state to wait for, not a time: the machine may be busy)
        assert fleet.wait_until(
            lambda f: all(np.linalg.norm(f.truth(i).velocity) < 0.05 for i in range(2)), timeout=15.0
        ), [fleet.truth(i).velocity for i in range(2)]
        settled = [np.array(fleet.mission_position(i)) for i in range(2)]
        with Daemon(cfg, run_name="restarted") as daemon:
            assert wait_for(lambda: len(daemon.events.find("vehicle_found_flying")) == 2, 10.0), (
                daemon.events.find("vehicle_found") + daemon.events.find("vehicle_found_flying")
            )
            found = {e["vehicle"]: e for e in daemon.events.find("vehicle_found_flying")}
            assert found["alpha"]["armed"] and found["alpha"]["mode"] == "AUTO.LOITER"
            assert found["alpha"]["landed_state"] == "MAV_LANDED_STATE_IN_AIR"
            # asked to fly again, it refuses: these vehicles are airborne and not its own
            run = daemon.fly(mission)
            assert daemon.wait(states=(MissionState.FAILED,), timeout=10) is MissionState.FAILED
            assert "already airborne in AUTO.LOITER" in run.executor.outcome.reason, (
                run.executor.outcome.reason
            )
            time.sleep(1.0)
            tlog = daemon.tlog_path
        assert [truth_mode(fleet, i) for i in range(2)] == modes  # nobody commanded them
        assert all(fleet.truth(i).armed for i in range(2))
        held = [np.array(fleet.mission_position(i)) for i in range(2)]
    assert _setpoints_sent(tlog) == 0
    for i in range(2):
        # coasted on the last setpoint for COM_OF_LOSS_T (1 s at up to 3 m/s), stopped, held there
        assert np.linalg.norm(settled[i] - killed_at[i]) < 6.0, (killed_at[i], settled[i])
        # and the restarted daemon moved it nowhere
        assert np.linalg.norm(held[i] - settled[i]) < 0.3, (settled[i], held[i])


def test_a_vehicle_that_never_becomes_healthy_keeps_the_mission_on_the_ground(tmp_path):
    mission = load_mission(ROD)

    def no_gps_on_bravo(i, spec):
        return spec if i == 0 else replace(spec, gps_delay=1e6)

    with flying(mission, "px4", tmp_path, vehicle_spec=no_gps_on_bravo, health_timeout_s=4.0) as (
        fleet,
        daemon,
        _,
    ):
        run = daemon.fly(mission)
        assert daemon.wait(states=(MissionState.FAILED,), timeout=15) is MissionState.FAILED
        reason = run.executor.outcome.reason
        time.sleep(0.5)
        assert not fleet.truth(0).armed and not fleet.truth(1).armed
    assert reason.startswith("bravo: not ready to fly after 4 s") and "no GPS_GLOBAL_ORIGIN" in reason, reason
    assert daemon.events.find("fault")[0]["action"] == "mission failed, nothing armed"


def _sent_to(tlog: Path, system_id: int, after_unix: float):
    log = mavutil.mavlink_connection(str(tlog))
    out = []
    while (m := log.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"])) is not None:
        if m.get_srcComponent() == 191 and m.target_system == system_id and m._timestamp > after_unix:
            out.append(m.get_type())
    return out


def test_a_vehicle_rebooting_in_flight_is_lost_reported_and_never_taken_back(tmp_path):
    mission = load_mission(ROD)
    with flying(mission, "px4", tmp_path) as (fleet, daemon, _recorder):
        run = daemon.fly(mission)
        wait_flying(daemon)
        fleet.power_cycle(1, downtime_s=3.0)  # bravo's autopilot resets: it falls, silent, reboots
        assert fleet.wait_until(lambda f: truth_mode(f, 0) == "AUTO.LOITER", timeout=1.5), truth_mode(
            fleet, 0
        )
        fault = daemon.events.find("fault")[0]
        assert fault["vehicle"] == "bravo" and "link lost" in fault["reason"], fault
        assert wait_for(lambda: daemon.events.find("vehicle_back"), 8.0)
        back = daemon.events.find("vehicle_back")[0]
        assert back["vehicle"] == "bravo" and back["rebooted"] is True and back["armed"] is False, back
        assert daemon.wait(states=(MissionState.FINISHED,), timeout=40) is MissionState.FINISHED
        assert run.executor.outcome.phases["bravo"] == "lost"
        time.sleep(1.0)
        tlog = daemon.tlog_path
    assert _sent_to(tlog, 2, back["time"]) == []  # nothing commanded or streamed to it once back


def test_a_gps_jump_on_one_vehicle_is_a_tracking_fault_and_every_vehicle_holds(tmp_path):
    mission = load_mission(ROD)
    with flying(mission, "px4", tmp_path) as (fleet, daemon, _recorder):
        run = daemon.fly(mission)
        wait_flying(daemon)
        jumped = time.monotonic()
        fleet.gps_jump(0, (0.0, 5.0, 0.0))  # alpha's estimate: 5 m east, at once
        assert daemon.wait(states=(MissionState.ABORTED, MissionState.LANDING), timeout=5) in (
            MissionState.ABORTED,
            MissionState.LANDING,
        )
        reacted = time.monotonic() - jumped
        fault = daemon.events.find("fault")[0]
        assert fault["vehicle"] == "alpha" and "tracking error" in fault["reason"], fault
        assert fleet.wait_until(lambda f: truth_mode(f, 1) == "AUTO.LOITER", timeout=1.5), truth_mode(
            fleet, 1
        )
        assert run.executor.outcome.reason.startswith("alpha: tracking error")
    assert reacted < 0.5
