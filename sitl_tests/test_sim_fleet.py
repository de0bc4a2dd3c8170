"""Many vehicles in one process (ports, ids, homes), the ``companion sim`` command line with
a clean shutdown, and link impairments (loss, latency)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from conftest import MavClient, free_port_block
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.impairment import Impairment
from companion.mission import load_mission
from companion.sim import VehicleSpec
from companion.sim.fleet import mission_specs
from companion.sim.geo import GeoPoint, LocalProjection

REPO = Path(__file__).resolve().parents[1]

MISSION = """
name: three
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 5.0, max_thrust_accel: 15.0}
vehicles:
  - name: alpha
    start: {position: [0, -1, -3], velocity: [0, 0, 0]}
    goal: {position: [5, -1, -3]}
  - name: bravo
    start: {position: [0, 1, -3]}
    goal: {position: [5, 1, -3]}
  - name: charlie
    start: {position: [12.5, -40, -2]}
    goal: {position: [12.5, -35, -2]}
"""


@pytest.mark.timeout(30)
def test_mission_places_each_vehicle_on_its_own_home_port_and_id(tmp_path, make_fleet, clients):
    path = tmp_path / "m.yaml"
    path.write_text(MISSION)
    origin, specs = mission_specs(load_mission(path), flavor="px4")
    assert origin == GeoPoint(47.397742, 8.545594, 488.0)
    specs[2].flavor = "ardupilot"
    fleet, port = make_fleet(specs, mission_origin=origin)
    starts = {"alpha": (0, -1), "bravo": (0, 1), "charlie": (12.5, -40)}
    proj = LocalProjection(origin)
    origins = set()
    for i, (name, (n, e)) in enumerate(starts.items()):
        client = clients(port + i, target_system=i + 1)
        hb = client.heartbeat()
        assert client.latest["HEARTBEAT"].get_srcSystem() == i + 1
        assert hb.autopilot == (
            mav.MAV_AUTOPILOT_ARDUPILOTMEGA if name == "charlie" else mav.MAV_AUTOPILOT_PX4
        )
        if name == "charlie":  # ArduPilot streams only what is asked for (SRn_* = 0)
            client.send(
                mav.MAVLink_request_data_stream_message(i + 1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)
            )
        result, gorigin = client.request(
            mav.MAV_CMD_REQUEST_MESSAGE, "GPS_GLOBAL_ORIGIN", mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
        )
        assert result == mav.MAV_RESULT_ACCEPTED
        # The vehicle's local origin is its own home: the start's north/east, origin alt.
        local = proj.to_local(
            GeoPoint(gorigin.latitude * 1e-7, gorigin.longitude * 1e-7, gorigin.altitude * 1e-3)
        )
        assert local == pytest.approx((n, e, 0.0), abs=0.02)
        origins.add((gorigin.latitude, gorigin.longitude))
        lp = client.wait_message("LOCAL_POSITION_NED", 2.0)
        assert math.dist((lp.x, lp.y, lp.z), (0, 0, 0)) < 0.01  # on the ground at its origin
        assert fleet.mission_position(name) == pytest.approx((n, e, 0.0), abs=0.01)
        assert fleet.truth(name).on_ground
    assert len(origins) == 3


def _cli(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "companion.sim.cli", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.timeout(40)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_runs_vehicles_and_shuts_down_cleanly(sig):
    port = free_port_block(2)
    proc = _cli(
        "--vehicles",
        "2",
        "--flavor",
        "px4,ardupilot",
        "--base-port",
        str(port),
        "--local-port-base",
        "0",
        "--gcs-port",
        "0",
    )
    clients = [MavClient(port + i, target_system=i + 1) for i in range(2)]
    try:
        hbs = [c.heartbeat(timeout=15.0) for c in clients]
        assert [hb.autopilot for hb in hbs] == [mav.MAV_AUTOPILOT_PX4, mav.MAV_AUTOPILOT_ARDUPILOTMEGA]
        # The vehicle answers commands through the CLI process too.
        assert clients[0].command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert clients[0].wait_heartbeat_where(lambda hb: hb.base_mode & 128, 3.0)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10)
    finally:
        for c in clients:
            c.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped after" in err
    assert "vehicle0 (px4 sys 1)" in err and "ARMED" in err  # one log line per state change
    assert "vehicle1: ardupilot sysid 2" in err


def test_cli_rejects_bad_input(tmp_path):
    proc = _cli("--vehicles", "2", "--mission", "x.yaml")
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and "not allowed with" in err
    # --mission is read by the mission loader: every problem as FILE:LINE: FIELD: REASON
    bad = tmp_path / "bad.yaml"
    bad.write_text("origin: {lat: 47.0, lon: 8.0, alt: 400}\nvehicles:\n  - start: {}\n")
    proc = _cli("--mission", str(bad))
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and f"{bad}:3: vehicles[0].name: required field is missing" in err
    bad.write_text(
        "origin: {lat: 47.0, lon: 8.0, alt: 400}\nvehicles:\n  - name: a\n    start: {position: [0, 1]}\n"
    )
    proc = _cli("--mission", str(bad))
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and f"{bad}:4: vehicles[0].start.position: expected 3 values" in err
    bad.write_text("origin: {lat: 47.0, lon: .nan, alt: 400}\nvehicles: []\n")
    proc = _cli("--mission", str(bad))
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and f"{bad}:1: origin.lon: NaN is not allowed" in err
    assert "Traceback" not in err


@pytest.mark.timeout(30)
def test_packet_loss_drops_that_share_of_telemetry(make_fleet, clients):
    fleet, port = make_fleet(
        [VehicleSpec(flavor="px4"), VehicleSpec(flavor="px4", impairment=Impairment(loss=0.4))]
    )
    clean, lossy = clients(port, target_system=1), clients(port + 1, target_system=2)
    clean.heartbeat(), lossy.heartbeat()
    before = clean.counts["LOCAL_POSITION_NED"], lossy.counts["LOCAL_POSITION_NED"]
    time.sleep(4.0)
    n_clean = clean.counts["LOCAL_POSITION_NED"] - before[0]
    n_lossy = lossy.counts["LOCAL_POSITION_NED"] - before[1]
    assert n_clean == pytest.approx(120, rel=0.15)
    # Loss applies to both directions; telemetry sees 40 % of datagrams dropped.
    assert 0.45 < n_lossy / n_clean < 0.75, (n_lossy, n_clean)
    assert fleet.link(1).stats.dropped_out > 0


@pytest.mark.timeout(30)
def test_latency_delays_both_directions(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", impairment=Impairment(latency=0.15, jitter=0.01))])
    client = clients(port)
    client.heartbeat()
    rtts = []
    for seq in range(5):
        t0 = time.monotonic()
        client.send(mav.MAVLink_ping_message(int(t0 * 1e6), seq, 0, 0))
        assert client.wait_message("PING", 2.0, lambda m, s=seq: m.seq == s, after=t0)
        rtts.append(time.monotonic() - t0)
    rtt = sorted(rtts)[2]
    assert 0.27 < rtt < 0.45, rtts  # 2 x 150 ms one way
    # Telemetry still flows at its rate, only later.
    assert client.count_over("ATTITUDE", 2.0) / 2.0 == pytest.approx(100, rel=0.2)


@pytest.mark.timeout(30)
def test_faster_than_real_time_and_tlog(tmp_path, make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4")], speedup=4.0, tlog_dir=tmp_path)
    client = clients(port)
    client.heartbeat()
    t_sim0, t_wall0 = fleet.sim_time, time.monotonic()
    n = client.count_over("HEARTBEAT", 2.0)
    sim_rate = (fleet.sim_time - t_sim0) / (time.monotonic() - t_wall0)
    assert sim_rate == pytest.approx(4.0, rel=0.1)
    assert n == pytest.approx(8, abs=1.5)  # 1 Hz of simulated time, 4 Hz of wall time
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    fleet.stop()
    # Every packet in and out went to a .tlog that pymavlink reads back.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "vehicle0_api.tlog"), dialect="ardupilotmega")
    seen = Counter()
    while (m := log.recv_match()) is not None:
        seen[(m.get_type(), m.get_srcSystem())] += 1
    assert seen[("HEARTBEAT", 1)] >= 8
    assert seen[("COMMAND_LONG", 245)] == 1 and seen[("COMMAND_ACK", 1)] == 1


def test_stop_closes_sockets_without_start_and_only_after_the_thread_ends():
    from companion.sim import SimFleet

    base = free_port_block(1)
    never_started = SimFleet([VehicleSpec(flavor="px4")], api_port_base=base)
    link = never_started.link(0)
    never_started.stop()
    assert link.fileno() == -1  # closed although the loop never ran

    fleet = SimFleet([VehicleSpec(flavor="px4")], api_port_base=base).start()
    link = fleet.link(0)
    with fleet._lock:  # the loop blocks on the simulation lock: join() times out
        time.sleep(0.1)
        fleet.stop(timeout=0.2)
        assert fleet.running and link.fileno() != -1  # the thread still owns its sockets
    assert fleet.wait_until(lambda f: not f.running, 3.0)
    assert link.fileno() == -1  # closed by the thread as it ended
