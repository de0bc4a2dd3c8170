"""`companion upload` and the daemon's ground-station link: FTP intake, mission commands,
signing — over real loopback UDP, the daemon in this process, vehicles simulated."""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from conftest import free_port_block, wait_for
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.daemon.config import DaemonConfig, SigningConfig, VehicleConfig
from companion.daemon.executor import MissionState
from companion.daemon.service import Daemon
from companion.demo import SIM_DRAG_PER_S
from companion.mavlink.ftp_client import upload
from companion.mission import load_mission
from companion.sim import SimFleet
from companion.sim.fleet import mission_specs
from companion.upload import DaemonSession

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "mission_configs"
ROD = MISSIONS / "rod_around_pillar.yaml"


@contextmanager
def daemon_with_ground(tmp_path: Path, key: bytes = None, vehicles: bool = True):
    mission = load_mission(ROD)
    origin, specs = mission_specs(mission, "px4")
    base = free_port_block(len(specs))
    gcs_port = free_port_block(1)
    cfg = DaemonConfig(
        vehicles=tuple(
            VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", "px4", drag_per_s=SIM_DRAG_PER_S)
            for i, v in enumerate(mission.vehicles)
        ),
        gcs=f"udpout:127.0.0.1:{gcs_port}",
        log_dir=tmp_path / "logs",
        mission_dir=tmp_path / "missions",
        health_timeout_s=30.0,
        hold_then_land_s=1.5,
        signing=SigningConfig(None, key),
    )
    if vehicles:
        with (
            SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin) as fleet,
            Daemon(cfg) as daemon,
        ):
            yield daemon, f"udpin:127.0.0.1:{gcs_port}", fleet
    else:
        with Daemon(cfg) as daemon:
            yield daemon, f"udpin:127.0.0.1:{gcs_port}", None


def _upload_cli(*args, timeout=150):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", "upload", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _texts_until(session: DaemonSession, predicate, timeout: float = 10.0):
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        event = session.next_event(deadline - time.monotonic())
        if event is None:
            break
        seen.append(event)
        if predicate(event):
            return seen
    return seen


def test_upload_start_flies_end_to_end(tmp_path):
    with daemon_with_ground(tmp_path) as (daemon, url, fleet):
        done = _upload_cli(ROD, "--to", url, "--start")
        assert done.returncode == 0, done.stderr[-3000:]
        assert "CRC32" in done.stderr and "verified" in done.stderr
        assert "ready T=" in done.stderr and "mission done" in done.stderr
        assert (tmp_path / "missions" / ROD.name).read_bytes() == ROD.read_bytes()
        assert daemon.current.executor.state is MissionState.COMPLETE
        daemon.current.executor.land()
        assert daemon.wait(states=(MissionState.FINISHED,), timeout=40) is MissionState.FINISHED


def test_corrupt_mission_is_refused_naming_line_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(ROD.read_text().replace("max_thrust_accel: 15.0", "max_thrust_accel: 9.0"))
    with daemon_with_ground(tmp_path, vehicles=False) as (daemon, url, _):
        session = DaemonSession(url, None, print)
        try:
            sid = session.find_daemon()
            upload(session.conn, bad, bad.name, sid, 191)
            seen = _texts_until(session, lambda e: e[0] == "text" and e[1].startswith("bad.yaml: invalid"))
        finally:
            session.close()
    verdict = [v for k, v in seen if k == "text" and v.startswith("bad.yaml: invalid")]
    assert verdict, seen
    assert "bad.yaml:6: defaults.limits.max_thrust_accel: 9.0 must exceed g" in verdict[0]


def test_upload_and_start_refused_while_flying_and_flight_unaltered(tmp_path):
    with daemon_with_ground(tmp_path) as (daemon, url, fleet):
        run = daemon.fly(load_mission(ROD))
        assert daemon.wait(states=(MissionState.FLYING,), timeout=60) is MissionState.FLYING
        plan_before = run.plan
        other = tmp_path / "other.yaml"
        other.write_text(ROD.read_text().replace("name: rod_around_pillar", "name: other"))
        refused = _upload_cli(other, "--to", url, timeout=60)
        assert refused.returncode == 1
        assert "refused" in refused.stderr and "flying" in refused.stderr, refused.stderr[-2000:]
        assert not (tmp_path / "missions" / "other.yaml").exists()
        session = DaemonSession(url, None, print)
        try:
            session.find_daemon()
            session.command(mav.MAV_CMD_MISSION_START)
            seen = _texts_until(
                session, lambda e: e[0] == "ack" and e[1].command == mav.MAV_CMD_MISSION_START
            )
        finally:
            session.close()
        acks = [v for k, v in seen if k == "ack" and v.command == mav.MAV_CMD_MISSION_START]
        assert acks and acks[0].result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert daemon.current is run and run.plan is plan_before
        assert daemon.wait(timeout=60) is MissionState.COMPLETE


def _status_ack(session: DaemonSession, timeout: float = 2.0):
    session.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_STATUSTEXT)
    seen = _texts_until(
        session, lambda e: e[0] == "ack" and e[1].command == mav.MAV_CMD_REQUEST_MESSAGE, timeout
    )
    return [v for k, v in seen if k == "ack" and v.command == mav.MAV_CMD_REQUEST_MESSAGE]


def test_signing_refuses_unsigned_wrong_and_replayed_and_accepts_the_key(tmp_path):
    key = secrets.token_bytes(32)
    key_file = tmp_path / "key.hex"
    key_file.write_text(key.hex() + "\n")
    with daemon_with_ground(tmp_path, key=key, vehicles=False) as (daemon, url, _):
        # unsigned: heard (heartbeats pass), never acted on
        plain = DaemonSession(url, None, print)
        try:
            plain.find_daemon()
            assert _status_ack(plain) == []
        finally:
            plain.close()
        wrong = DaemonSession(url, secrets.token_bytes(32), print)
        try:
            wrong.find_daemon()
            assert _status_ack(wrong) == []
        finally:
            wrong.close()
        refused_before_replay = daemon.ground.refused
        assert refused_before_replay >= 2
        right = DaemonSession(url, key, print)
        try:
            right.find_daemon()
            acks = _status_ack(right)
            assert acks and acks[0].result == mav.MAV_RESULT_ACCEPTED
            # a replay of a correctly signed command is refused: same bytes, old timestamp
            msg = right.conn.mav.command_long_encode(
                right.system_id,
                191,
                mav.MAV_CMD_REQUEST_MESSAGE,
                0,
                mav.MAVLINK_MSG_ID_STATUSTEXT,
                0,
                0,
                0,
                0,
                0,
                0,
            )
            right.conn.mav.send(msg)
            packet = bytes(msg.get_msgbuf())
            first = _texts_until(right, lambda e: e[0] == "ack", 2.0)
            assert any(k == "ack" for k, _ in first)
            right.conn.write(packet)
            again = _texts_until(right, lambda e: e[0] == "ack", 1.5)
            assert not any(k == "ack" for k, _ in again)
            assert daemon.ground.refused > refused_before_replay
        finally:
            right.close()
        # the CLI without --key is refused with the reason; with it, the upload is accepted
        mission = tmp_path / "m.yaml"
        mission.write_text(ROD.read_text())
        no_key = _upload_cli(mission, "--to", url, timeout=90)
        assert no_key.returncode == 1 and "--key" in no_key.stderr, no_key.stderr[-2000:]
        assert not (tmp_path / "missions" / "m.yaml").exists()
        with_key = _upload_cli(mission, "--to", url, "--key", key_file, timeout=90)
        assert with_key.returncode == 0, with_key.stderr[-2000:]
        assert (tmp_path / "missions" / "m.yaml").read_bytes() == mission.read_bytes()


@contextmanager
def daemon_listening(tmp_path: Path):
    """A daemon whose gcs link listens (udpin), as for clients that send first (MAVSDK)."""
    port = free_port_block(1)
    cfg = DaemonConfig(
        vehicles=(
            VehicleConfig("alpha", f"udpin:127.0.0.1:{free_port_block(1)}", "px4"),
            VehicleConfig("bravo", f"udpin:127.0.0.1:{free_port_block(1)}", "px4"),
        ),
        gcs=f"udpin:127.0.0.1:{port}",
        log_dir=tmp_path / "logs",
        mission_dir=tmp_path / "missions",
        system_id=7,
    )
    with Daemon(cfg) as daemon:
        yield daemon, port


def test_mavftp_and_mavsdk_uploads_land_byte_identical_and_are_planned(tmp_path):
    import threading

    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.ftp import Ftp, FtpResult
    from pymavlink import mavftp

    with daemon_listening(tmp_path) as (daemon, port):
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega"
        )
        try:
            conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            client = mavftp.MAVFTP(conn, 7, 191)
            assert (
                client.cmd_put([str(MISSIONS / "swap4.yaml"), "/swap4.yaml"]).error_code
                == mavftp.FtpError.Success
            )
            assert client.process_ftp_reply("CreateFile", timeout=10).error_code == mavftp.FtpError.Success
        finally:
            conn.close()
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
            assert wait_for(lambda: any(s.get_system_id() == 7 for s in sdk.get_systems()), 5.0)
            ftp = Ftp(next(s for s in sdk.get_systems() if s.get_system_id() == 7))
            ftp.set_target_compid(191)
            done, results = threading.Event(), []

            def on_upload(result, _progress, _user):
                results.append(result)
                if result != FtpResult.NEXT:
                    done.set()

            ftp.upload_async(str(ROD), "/", on_upload)
            assert done.wait(10.0) and results[-1] == FtpResult.SUCCESS, results
        finally:
            sdk.destroy()
        for name, source in (("swap4.yaml", MISSIONS / "swap4.yaml"), (ROD.name, ROD)):
            assert (tmp_path / "missions" / name).read_bytes() == source.read_bytes()
            assert wait_for(
                lambda n=name: (
                    (daemon.store.get(n) or None) is not None and daemon.store.get(n).state != "planning"
                ),
                30.0,
            )
        # swap4's vehicles are not in this daemon's config: it is refused, with the reason
        assert daemon.store.get("swap4.yaml").state == "rejected"
        assert "not in the daemon config" in daemon.store.get("swap4.yaml").reason
        assert daemon.store.get(ROD.name).state == "ready"
        assert daemon.store.selected == ROD.name


def test_random_ftp_payloads_and_bytes_leave_the_daemon_serving(tmp_path):
    import random
    import socket

    rng = random.Random(7)
    with daemon_listening(tmp_path) as (daemon, port):
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega"
        )
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            for _ in range(600):
                payload = bytes(rng.randrange(256) for _ in range(251))
                conn.mav.file_transfer_protocol_send(0, 7, 191, payload)
                raw.sendto(
                    bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), ("127.0.0.1", port)
                )
            # The property is "keeps serving", not speed: let it work through the junk first
            # (until its counters stop moving). pymavlink parses UDP as a byte stream, so junk
            # datagrams also swallow some of the FTP payloads around them: not all 600 arrive.
            stats = daemon.ground.connection.stats
            last, still_since = -1, time.monotonic()
            while time.monotonic() - still_since < 1.0:
                now_count = stats.messages_in + stats.bad_data
                if now_count != last:
                    last, still_since = now_count, time.monotonic()
                time.sleep(0.1)
            assert daemon.ground.ftp.stats.requests > 0
            value = upload(conn, ROD, "after.yaml", 7, 191)
        finally:
            raw.close()
            conn.close()
        assert (tmp_path / "missions" / "after.yaml").read_bytes() == ROD.read_bytes()
        assert value
        assert daemon.ground.ftp.stats.internal_errors == 0
        outside = [
            p
            for p in tmp_path.rglob("*")
            if p.is_file() and "missions" not in p.parts and "logs" not in p.parts
        ]
        assert outside == []
