"""The daemon as a MAVLink component, and the commands a user types, run as real processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import yaml
from conftest import free_port_block
from pymavlink import mavutil

from companion.daemon.config import DaemonConfig, VehicleConfig
from companion.daemon.service import Daemon, MissionRejected
from companion.demo import SIM_DRAG_PER_S
from companion.mission import load_mission, parse_mission
from companion.sim import SimFleet
from companion.sim.fleet import mission_specs

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "mission_configs"


def _collect(conn, seconds: float):
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None and msg.get_type() != "BAD_DATA":
            out.append((time.monotonic(), msg))
    return out


def test_component_heartbeats_and_statustext_on_the_gcs_link(tmp_path):
    """HEARTBEAT at 1 Hz from component 191 as MAV_TYPE_ONBOARD_CONTROLLER, and a refused plan
    announced as STATUSTEXT, on the ground-station link."""
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    text = (MISSIONS / "rod_around_pillar.yaml").read_text()
    text = text.replace("goal:  {position: [20, -1, -3]", "goal:  {position: [10, -1, -3]")
    text = text.replace("goal:  {position: [20, 1, -3]", "goal:  {position: [10, 1, -3]")
    impossible = parse_mission(text, "impossible.yaml")
    gcs_port = free_port_block(1)
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{gcs_port}", source_system=255, dialect="ardupilotmega"
    )
    origin, specs = mission_specs(mission, "px4")
    base = free_port_block(len(specs))
    cfg = DaemonConfig(
        vehicles=tuple(
            VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", "px4")
            for i, v in enumerate(mission.vehicles)
        ),
        gcs=f"udpout:127.0.0.1:{gcs_port}",
        log_dir=tmp_path,
        system_id=42,
    )
    try:
        with SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin), Daemon(cfg) as daemon:
            heard = _collect(gcs, 3.2)
            listened = list(heard)  # the rate is judged only while the test was reading
            try:
                daemon.fly(impossible)
            except MissionRejected:
                pass
            heard += _collect(gcs, 1.0)
            tlog = daemon.tlog_path
    finally:
        gcs.close()
    beats = [(t, m) for t, m in listened if m.get_type() == "HEARTBEAT"]
    assert len(beats) >= 3
    for _, m in beats:
        assert (m.get_srcSystem(), m.get_srcComponent()) == (42, 191)
        assert m.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID
    # 1 Hz: the mean period over the window (a single late read on a loaded machine shifts one
    # gap, not the mean), and none missing
    period = (beats[-1][0] - beats[0][0]) / (len(beats) - 1)
    assert 0.85 <= period <= 1.15, [t for t, _ in beats]
    texts = [m.text for _, m in heard if m.get_type() == "STATUSTEXT"]
    assert any("plan failed" in t for t in texts), texts
    # the run's tlog holds the daemon's own heartbeats to the vehicles and their telemetry
    log = mavutil.mavlink_connection(str(tlog))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add((m.get_srcComponent(), m.get_type()))
    assert (191, "HEARTBEAT") in kinds and (1, "LOCAL_POSITION_NED") in kinds


def _run(args, timeout, cwd):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_companion_daemon_fly_as_a_process(tmp_path):
    """`companion daemon --config companion.yaml --fly MISSION` flies it, lands, exits 0."""
    mission = load_mission(MISSIONS / "rod_around_pillar.yaml")
    origin, specs = mission_specs(mission, "ardupilot")
    base = free_port_block(len(specs))
    config = tmp_path / "companion.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "vehicles": [
                    {
                        "name": v.name,
                        "url": f"udpin:127.0.0.1:{base + i}",
                        "flavor": "ardupilot",
                        "drag_per_s": SIM_DRAG_PER_S,
                    }
                    for i, v in enumerate(mission.vehicles)
                ],
                "log_dir": "logs",
                "health_timeout_s": 30,
            }
        )
    )
    with SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin) as fleet:
        done = _run(
            ["daemon", "--config", str(config), "--fly", str(MISSIONS / "rod_around_pillar.yaml")],
            timeout=150,
            cwd=tmp_path,
        )
        # landed = on the ground; ArduPilot disarms itself ~3.3 s after touchdown
        landed = [
            fleet.wait_until(lambda f, i=i: not f.truth(i).armed, timeout=8.0) for i in range(len(specs))
        ]
    assert done.returncode == 0, done.stderr[-2000:]
    assert "finished" in done.stderr
    assert all(landed)
    logs = list((tmp_path / "logs").glob("*.tlog"))
    assert len(logs) == 1 and logs[0].stat().st_size > 10000


def test_companion_daemon_bad_config_exit_2(tmp_path):
    config = tmp_path / "companion.yaml"
    config.write_text("vehicles:\n  - {name: alpha, url: udpin:0.0.0.0:1, flavor: apm}\n")
    done = _run(["daemon", "--config", str(config)], timeout=30, cwd=tmp_path)
    assert done.returncode == 2
    assert f"{config}:2: vehicles[0].flavor: must be one of px4, ardupilot" in done.stderr
    assert "Traceback" not in done.stderr


def test_companion_demo_exits_0(tmp_path):
    out = tmp_path / "demo"
    done = _run(["demo", "--out", str(out)], timeout=150, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = done.stdout
    for words in (
        "completed",
        "landed",
        "SCvx iterations",
        "max tracking error",
        "max rod length error",
        "min obstacle clearance",
    ):
        assert words in summary, summary
    for name in (
        "flight.tlog",
        "flight.events.jsonl",
        "flight_xy.png",
        "rod_length.png",
        "tracking_error.png",
        "summary.txt",
    ):
        assert (out / name).stat().st_size > 0, name
