"""Mutated and random MAVLink against a running daemon, over real loopback UDP.

The daemon must never crash (every thread alive, HEARTBEAT at 1 Hz), never put a NaN or an
out-of-limit setpoint on the wire, refuse and count what it cannot use, and still do its job:

* the ground link is blasted from a "GCS" socket with random bytes, packets with bad CRCs,
  wrong payload lengths and lying length fields, unknown message ids, other system and
  component ids, truncated packets, every MAV_CMD the daemon handles and some it does not as
  COMMAND_LONG and COMMAND_INT with NaN / ±inf / float32 max / -1 / huge parameters, and
  FILE_TRANSFER_PROTOCOL garbage (random payloads, wrong sizes, offsets past every limit,
  bursts, sessions never closed, path traversal names); at the same time the vehicle's link
  gets garbage mixed into the simulated vehicle's telemetry, including messages forged with
  the vehicle's own ids carrying NaN, infinite or impossible values (a latitude of 214.7°, an
  unknown landed state, another autopilot's heartbeat). Then a mission is uploaded, started and
  flown to its goal with both links still under fire;
* a fake "PX4" that sends only such values (NaN positions, a latitude-300° origin) is never
  armed, nothing is armed while it is in the mission, and the real vehicle's link stays alive.

Every corpus is seeded random (``SEED``): the same datagrams on every run, so a failure reproduces.
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from conftest import free_port_block, wait_for  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

import companion.daemon.ground as ground_module  # noqa: E402
from companion.daemon.config import DaemonConfig, VehicleConfig  # noqa: E402
from companion.daemon.executor import MissionState  # noqa: E402
from companion.daemon.service import Daemon  # noqa: E402
from companion.demo import SIM_DRAG_PER_S
from companion.mavlink.connection import TRUNCATED, UNKNOWN_MESSAGE  # noqa: E402
from companion.mavlink.ftp import MAX_DATA, TEMP_PREFIX, FtpPayload, Opcode  # noqa: E402
from companion.mavlink.ftp_client import upload  # noqa: E402
from companion.mavlink.setpoint import setpoint_problem  # noqa: E402
from companion.mission import parse_mission  # noqa: E402
from companion.sim import SimFleet  # noqa: E402
from companion.sim.fleet import mission_specs  # noqa: E402

SEED = 20240917
DAEMON_SYSTEM = 1
DAEMON_COMPONENT = 191
NAN, INF = float("nan"), float("inf")
FLOAT32_MAX = 3.4028234663852886e38
#: Command parameters a fuzzer likes: not numbers, not finite, the float32 extremes, negative,
#: fractional, huge, and the few values that mean something.
BAD_FLOATS = [
    NAN,
    INF,
    -INF,
    FLOAT32_MAX,
    -FLOAT32_MAX,
    -1.0,
    0.0,
    -0.0,
    0.5,
    1.0,
    1e30,
    2.0**31,
    float(mav.MAVLINK_MSG_ID_STATUSTEXT),
    1e-45,
]
BAD_INTS = [0, -1, 1, 2**31 - 1, -(2**31), 12345678]
HANDLED = [
    mav.MAV_CMD_MISSION_START,
    mav.MAV_CMD_DO_PAUSE_CONTINUE,
    mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT,
    mav.MAV_CMD_REQUEST_MESSAGE,
]
OTHERS = [
    mav.MAV_CMD_COMPONENT_ARM_DISARM,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_DO_SET_MODE,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL,
    mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    mav.MAV_CMD_DO_REPOSITION,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    0,
    1,
    65535,
]
#: What the ground fuzzer may not send while the test's own mission flies: a valid land or
#: pause is a legitimate order (the link is unsigned here), not an attack to survive.
MISSION_ENDERS = (mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_DO_PAUSE_CONTINUE)
FTP_NAMES = [
    b"/m.yaml",
    b"m.yaml",
    b"../escape.yaml",
    b"/../../etc/passwd",
    b"sub/../../x",
    b"..",
    b"/",
    b"",
    b"a\0b",
    b"\xff\xfe.yaml",
    TEMP_PREFIX.encode() + b"x",
    b"x" * 239,
    b"dir",
    b"dir/m.yaml",
    b"open.yaml",
    b"m.yaml\0\0\0",
]
#: (degE7, degE7, mm) that are no place on Earth a vehicle flies from: INT32_MAX ("unknown"),
#: latitude 300° (wrapped into int32: -129.5°), 95°, longitude 181°, (0, 0) ("no fix"), and a
#: real place at an impossible altitude.
LAT_300 = 3_000_000_000 - 2**32
BAD_GEO = [
    (0x7FFFFFFF, 0x7FFFFFFF, 488000),
    (0x7FFFFFFF, 85455940, 488000),
    (LAT_300, 85455940, 488000),
    (95 * 10**7, 85455940, 488000),
    (473977420, 181 * 10**7, 488000),
    (0, 0, 488000),
    (473977420, 85455940, 0x7FFFFFFF),
    (473977420, 85455940, -(2**31)),
]
OFFSETS = [0, 1, 238, 239, 240, 256 * 1024 - 1, 256 * 1024, 256 * 1024 + 1, 2**31, 2**32 - 1]

MISSION_ONE = """\
name: fuzz_hop
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 3.0, max_thrust_accel: 15.0, max_tilt_deg: 35}
planner: {final_time: free, nodes: 30}
vehicles:
  - name: alpha
    start: {position: [0, 0, -2.5], velocity: [0, 0, 0]}
    goal:  {position: [6, 0, -2.5], velocity: [0, 0, 0]}
"""
MISSION_TWO = """\
name: fuzz_pair
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
defaults:
  limits: {max_speed: 3.0, max_thrust_accel: 15.0, max_tilt_deg: 35}
planner: {final_time: free, nodes: 20}
vehicles:
  - name: alpha
    start: {position: [0, -2, -2.5], velocity: [0, 0, 0]}
    goal:  {position: [5, -2, -2.5], velocity: [0, 0, 0]}
  - name: bravo
    start: {position: [0, 2, -2.5], velocity: [0, 0, 0]}
    goal:  {position: [5, 2, -2.5], velocity: [0, 0, 0]}
"""


# ------------------------------------------------------------------------------- packets
def pack(msg, system: int, component: int) -> bytes:
    return bytes(msg.pack(mav.MAVLink(None, srcSystem=system, srcComponent=component)))


def raw_v2(
    msg_id: int,
    payload: bytes,
    system: int,
    component: int,
    *,
    length: int | None = None,
    flags: int = 0,
    crc_ok: bool = True,
) -> bytes:
    """A MAVLink 2 packet built by hand: any payload length, any length field, any flags; the
    CRC is the right one for what was built (with the message's CRC_EXTRA) unless crc_ok=False."""
    payload = payload[:255]
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload) if length is None else length & 0xFF,
        flags,
        0,
        0,
        system,
        component,
        msg_id & 0xFFFF,
        msg_id >> 16,
    )
    crc_input = bytearray(header[1:] + payload)
    if msg_id in mav.mavlink_map:
        crc_input.append(mav.mavlink_map[msg_id].crc_extra)
    crc = mavutil.x25crc(crc_input).crc ^ (0 if crc_ok else 0xA5A5)
    return header + payload + struct.pack("<H", crc)


class Corpus:
    """Seeded fuzz datagrams. Subclasses provide ``messages()``: well-formed messages (sender,
    message) that mutations start from."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def pick(self, seq):
        return seq[self.rng.randrange(len(seq))]

    def floats(self, n: int) -> list[float]:
        return [self.pick(BAD_FLOATS) for _ in range(n)]

    def stranger(self, avoid=()) -> tuple[int, int]:
        """A sender that is neither the daemon nor any id in ``avoid`` (a vehicle)."""
        while True:
            ids = (self.rng.randrange(256), self.rng.randrange(256))
            if ids != (DAEMON_SYSTEM, DAEMON_COMPONENT) and ids[0] not in avoid:
                return ids

    def message(self) -> tuple[tuple[int, int], object]:
        raise NotImplementedError

    def mutated(self) -> bytes:
        (system, component), msg = self.message()
        good = bytearray(pack(msg, system, component))
        payload = bytes(good[10:-2])
        kind = self.rng.randrange(8)
        if kind == 0:  # bad CRC
            good[-1] ^= 1 + self.rng.randrange(255)
            return bytes(good)
        if kind == 1:  # one byte anywhere changed
            good[self.rng.randrange(len(good))] = self.rng.randrange(256)
            return bytes(good)
        if kind == 2:  # valid CRC, payload too long (MAVLink 2 allows shorter, never longer)
            return raw_v2(
                msg.id, payload + bytes(self.rng.randrange(256) for _ in range(1, 40)), system, component
            )
        if kind == 3:  # length field lies (the packet is cut short or runs on)
            return raw_v2(
                msg.id, payload, system, component, length=len(payload) + self.rng.choice([-5, 3, 200])
            )
        if kind == 4:  # an id nobody knows (pymavlink checks neither its CRC nor its signature)
            unknown = self.rng.choice([42424, 9999, 0xFFFFFF, 177])
            return raw_v2(unknown, payload, system, component)
        if kind == 5:  # claims a signature it does not have, or incompatibility flags nobody has
            return raw_v2(msg.id, payload + bytes(13), system, component, flags=self.rng.choice([1, 2, 0xFE]))
        if kind == 6:  # cut: the rest never comes (the next datagram starts afresh)
            return bytes(good[: self.rng.randrange(1, len(good))])
        return raw_v2(msg.id, payload, system, component, crc_ok=False)

    def noise(self) -> bytes:
        return bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 300)))

    def datagram(self) -> bytes:
        kind = self.rng.randrange(10)
        if kind == 0:
            return self.noise()
        if kind == 1:  # a burst: several of anything in one datagram
            return b"".join(self.one() for _ in range(self.rng.randrange(2, 12)))
        return self.one()

    def one(self) -> bytes:
        kind = self.rng.randrange(4)
        if kind == 0:
            return self.mutated()
        (system, component), msg = self.message()
        return pack(msg, system, component)


class GroundCorpus(Corpus):
    """What a hostile or broken ground station sends the daemon's gcs link."""

    def __init__(self, seed: int, flying: bool = False) -> None:
        super().__init__(seed)
        self.flying = flying

    def command_id(self) -> int:
        command = self.pick(HANDLED + OTHERS)
        while self.flying and command in MISSION_ENDERS:
            command = self.pick(HANDLED + OTHERS)
        return command

    def target(self) -> tuple[int, int]:
        return (
            self.pick([DAEMON_SYSTEM, DAEMON_SYSTEM, 0, 77]),
            self.pick([DAEMON_COMPONENT, DAEMON_COMPONENT, 0, 1]),
        )

    def ftp_payload(self) -> bytes:
        if self.rng.random() < 0.3:
            return bytes(self.rng.randrange(256) for _ in range(251))
        opcode = self.pick(list(Opcode) + [self.rng.randrange(256)])
        data = (
            self.pick(FTP_NAMES)
            if self.rng.random() < 0.6
            else bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(MAX_DATA + 1)))
        )
        raw = bytearray(
            FtpPayload(
                self.rng.randrange(65536),
                self.pick([0, 0, 1, 2, 255]),
                opcode,
                0,
                0,
                0,
                self.pick(OFFSETS),
                data[:MAX_DATA],
            ).pack()
        )
        raw[4] = self.pick([min(len(data), 255), min(len(data), 255), 0, 239, 240, 255])  # size
        return bytes(raw)

    def message(self):
        sender = self.stranger()
        kind = self.rng.randrange(6)
        if kind == 0:
            return sender, mav.MAVLink_command_long_message(
                *self.target(), self.command_id(), self.rng.randrange(256), *self.floats(7)
            )
        if kind == 1:
            return sender, mav.MAVLink_command_int_message(
                *self.target(),
                self.pick([0, 5, 6, 255]),
                self.command_id(),
                0,
                0,
                *self.floats(4),
                self.pick(BAD_INTS),
                self.pick(BAD_INTS),
                self.pick(BAD_FLOATS),
            )
        if kind in (2, 3):
            return sender, mav.MAVLink_file_transfer_protocol_message(
                self.pick([0, 0, 7]), *self.target(), list(self.ftp_payload())
            )
        if kind == 4:  # a session opened and never closed, from someone new
            payload = FtpPayload(0, 0, Opcode.CREATE_FILE, 9, 0, 0, 0, b"open.yaml").pack()
            return sender, mav.MAVLink_file_transfer_protocol_message(
                0, DAEMON_SYSTEM, DAEMON_COMPONENT, list(payload)
            )
        return sender, self.pick(
            [
                mav.MAVLink_heartbeat_message(self.rng.randrange(256), self.rng.randrange(256), 0, 0, 0, 3),
                mav.MAVLink_statustext_message(
                    self.rng.randrange(256), bytes(self.rng.randrange(256) for _ in range(50))
                ),
                mav.MAVLink_param_request_list_message(DAEMON_SYSTEM, DAEMON_COMPONENT),
                mav.MAVLink_set_position_target_local_ned_message(
                    0, DAEMON_SYSTEM, DAEMON_COMPONENT, 1, 0, *self.floats(11)
                ),
            ]
        )


class VehicleCorpus(Corpus):
    """Garbage on a vehicle's link: from strangers, and forged with the vehicle's own ids but
    carrying values the daemon must refuse (never ones it must believe: those are the
    vehicle's word and a forger with them wins on any unsigned link)."""

    def __init__(self, seed: int, vehicle_system: int) -> None:
        super().__init__(seed)
        self.vehicle = vehicle_system

    def bad_geo(self) -> tuple[int, int, int]:
        return self.pick(BAD_GEO)

    def forged(self):
        """A message with the vehicle's ids whose content must be refused."""
        kind = self.rng.randrange(8)
        nonsense = self.pick([NAN, INF, -INF, FLOAT32_MAX, 1e30, -1e7])
        if kind == 0:
            values = [0.0, 0.0, -2.5, 0.0, 0.0, 0.0]
            values[self.rng.randrange(6)] = nonsense
            return mav.MAVLink_local_position_ned_message(1000, *values)
        if kind == 1:
            lat, lon, alt = self.bad_geo()
            return mav.MAVLink_global_position_int_message(1000, lat, lon, alt, 2500, 0, 0, 0, 0)
        if kind == 2:
            return mav.MAVLink_gps_global_origin_message(*self.bad_geo(), 0)
        if kind == 3:
            return mav.MAVLink_home_position_message(*self.bad_geo(), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0)
        if kind == 4:  # not an autopilot's heartbeat, or another autopilot's
            vtype, autopilot = self.pick(
                [
                    (mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_PX4),
                    (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_INVALID),
                    (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA),
                    (mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_PX4),
                    (mav.MAV_TYPE_ONBOARD_CONTROLLER, 99),
                ]
            )
            return mav.MAVLink_heartbeat_message(
                vtype, autopilot, self.rng.randrange(256), self.rng.randrange(2**32), 4, 3
            )
        if kind == 5:
            return mav.MAVLink_extended_sys_state_message(self.rng.randrange(256), self.rng.randrange(5, 256))
        if kind == 6:  # an answer that is no MAV_RESULT, to commands the daemon sends
            return mav.MAVLink_command_ack_message(
                self.pick([400, 22, 176, 511, 512]),
                self.rng.randrange(10, 256),
                255,
                0,
                DAEMON_SYSTEM,
                DAEMON_COMPONENT,
            )
        return mav.MAVLink_attitude_message(1000, *[self.pick([NAN, INF, 0.0]) for _ in range(6)])

    def message(self):
        if self.rng.random() < 0.5:
            return (self.vehicle, 1), self.forged()
        # a stranger's telemetry: believable values, but not from the vehicle
        sender = self.stranger(avoid=(self.vehicle,))
        return sender, self.pick(
            [
                mav.MAVLink_local_position_ned_message(1000, 50.0, 50.0, -10.0, 5.0, 0.0, 0.0),
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 209, 6 << 16, 4, 3
                ),
                mav.MAVLink_gps_global_origin_message(473000000, 85000000, 400000, 0),
                mav.MAVLink_command_ack_message(
                    400, mav.MAV_RESULT_DENIED, 0, 0, DAEMON_SYSTEM, DAEMON_COMPONENT
                ),
            ]
        )


# ------------------------------------------------------------------------------- fuzzing
class Sniffer:
    """Parses what arrives on a socket (the daemon's messages to it) and keeps HEARTBEATs,
    setpoints and commands with their arrival times."""

    KEPT = ("HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.received: list[tuple[float, object]] = []
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True

    def read(self, timeout: float = 0.0) -> None:
        if not select.select([self.sock], [], [], timeout)[0]:
            return
        try:
            data = self.sock.recv(65536)
        except OSError:
            return
        now = time.monotonic()
        for msg in self._parser.parse_buffer(data) or []:
            if msg.get_type() in self.KEPT:
                self.received.append((now, msg))

    def of_type(self, mtype: str, sender=(DAEMON_SYSTEM, DAEMON_COMPONENT)) -> list[tuple[float, object]]:
        return [
            (t, m)
            for t, m in self.received
            if m.get_type() == mtype and (m.get_srcSystem(), m.get_srcComponent()) == sender
        ]


class Blaster:
    """Sends ``count`` (default: unlimited) of a corpus' datagrams to ``address``, ``rate`` per
    second, from its own socket (or ``sock``) in a thread, reading what comes back (a
    :class:`Sniffer`) until stopped."""

    def __init__(
        self,
        corpus: Corpus,
        address: tuple[str, int],
        rate: float,
        count: int | None = None,
        sock: socket.socket | None = None,
    ) -> None:
        self.corpus, self.address, self.period, self.count = corpus, address, 1.0 / rate, count
        sock = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sniffer = Sniffer(sock)
        self.sent = 0
        self.done = threading.Event()  # all ``count`` sent
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Blaster:
        self._thread.start()
        return self

    def _run(self) -> None:
        next_send = time.monotonic()
        while not self._stop.is_set():
            if self.count is not None and self.sent >= self.count:
                self.done.set()
                self.sniffer.read(0.05)
                continue
            self.sniffer.read(max(0.0, next_send - time.monotonic()))
            if time.monotonic() >= next_send:
                try:
                    self.sniffer.sock.sendto(self.corpus.datagram(), self.address)
                except OSError:
                    pass  # e.g. ECONNREFUSED from an earlier datagram: UDP, go on
                self.sent += 1
                next_send += self.period

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sniffer.sock.close()


def assert_heartbeating(times: list[float], label: str) -> None:
    """1 Hz: the mean period over the window (one late read shifts one gap, not the mean) and
    no beat missing."""
    assert len(times) >= 4, f"{label}: {len(times)} heartbeats"
    gaps = np.diff(times)
    assert 0.85 <= float(np.mean(gaps)) <= 1.15, (label, gaps)
    assert float(np.max(gaps)) < 1.8, (label, gaps)


def daemon_setpoints(tlog: Path) -> list[object]:
    """Every SET_POSITION_TARGET_LOCAL_NED the daemon sent, from its own tlog."""
    log = mavutil.mavlink_connection(str(tlog))
    out = []
    while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if (m.get_srcSystem(), m.get_srcComponent()) == (DAEMON_SYSTEM, DAEMON_COMPONENT):
            out.append(m)
    return out


def daemon_commands(tlog: Path) -> list[object]:
    log = mavutil.mavlink_connection(str(tlog))
    out = []
    while (m := log.recv_match(type="COMMAND_LONG")) is not None:
        if (m.get_srcSystem(), m.get_srcComponent()) == (DAEMON_SYSTEM, DAEMON_COMPONENT):
            out.append(m)
    return out


def assert_setpoints_sane(setpoints, limits) -> None:
    for sp in setpoints:
        values = [sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz, sp.yaw, sp.yaw_rate]
        assert all(math.isfinite(v) for v in values), f"non-finite setpoint on the wire: {sp}"
        problem = setpoint_problem(
            (sp.x, sp.y, sp.z), (sp.vx, sp.vy, sp.vz), (sp.afx, sp.afy, sp.afz), limits
        )
        assert problem is None, f"{problem}: {sp}"


def assert_no_crash(daemon: Daemon) -> None:
    assert daemon.ground is not None and daemon.ground.alive
    assert all(link.connection.alive for link in daemon.links.values())
    assert daemon._heartbeat.is_alive()
    for conn in [daemon.ground.connection] + [link.connection for link in daemon.links.values()]:
        assert not conn.stats.handler_errors, (conn, conn.stats.handler_errors)
        assert conn.stats.reader_errors == 0, conn
    assert daemon.ground.ftp.stats.internal_errors == 0


# ------------------------------------------------------------------------------- tests
def test_fuzzed_ground_and_vehicle_links_then_a_fuzzed_flight(tmp_path, monkeypatch):
    # Abandoned FTP sessions (the corpus opens some and never closes them) keep uploads out
    # until they time out; 1.5 s instead of PX4's 10 s keeps this test short.
    monkeypatch.setattr(ground_module, "FTP_SESSION_TIMEOUT_S", 1.5)
    mission_file = tmp_path / "fuzz_hop.yaml"
    mission_file.write_text(MISSION_ONE)
    mission = parse_mission(MISSION_ONE, str(mission_file))
    origin, specs = mission_specs(mission, "px4")
    base = free_port_block(1)
    gcs_port = free_port_block(1)
    cfg = DaemonConfig(
        vehicles=(VehicleConfig("alpha", f"udpin:127.0.0.1:{base}", "px4", drag_per_s=SIM_DRAG_PER_S),),
        gcs=f"udpout:127.0.0.1:{gcs_port}",
        log_dir=tmp_path / "logs",
        mission_dir=tmp_path / "missions",
        system_id=DAEMON_SYSTEM,
        health_timeout_s=30.0,
        hold_then_land_s=1.5,
    )
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", gcs_port))
    blasters: list[Blaster] = []
    with (
        SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin) as fleet,
        Daemon(cfg) as daemon,
    ):
        try:
            alpha = daemon.links["alpha"]
            # The first autopilot heartbeat is trusted (as the system id is): the forger comes after.
            assert wait_for(
                lambda: alpha.telemetry.heartbeats > 0 and alpha.telemetry.origin is not None, 10.0
            )
            true_origin = alpha.telemetry.origin
            gcs.settimeout(3.0)
            _, daemon_address = gcs.recvfrom(65536)  # its first heartbeat says where it listens
            gcs.settimeout(None)

            # ---- phase 1: both links under fire, no mission
            vehicle_fuzz = Blaster(
                VehicleCorpus(SEED, vehicle_system=1), ("127.0.0.1", base), rate=300
            ).start()
            blasters.append(vehicle_fuzz)
            ground_fuzz = Blaster(
                GroundCorpus(SEED + 1), daemon_address, rate=600, count=2400, sock=gcs
            ).start()
            blasters.append(ground_fuzz)
            assert ground_fuzz.done.wait(30.0)
            time.sleep(2.0)  # heartbeats after the blast, too
            ground_fuzz.stop()  # closes the socket: the gcs port is free for the real ground station
            assert_heartbeating(
                [t for t, _ in ground_fuzz.sniffer.of_type("HEARTBEAT")], "gcs link under fire"
            )
            assert_no_crash(daemon)
            stats = daemon.ground.connection.stats
            for kind in ("bad CRC", "bad prefix", "bad incompat_flags", UNKNOWN_MESSAGE, TRUNCATED):
                assert stats.refused[kind] > 0, (kind, stats.refused)
            assert daemon.ground.refusals["unsupported command"] > 0, daemon.ground.refusals
            assert daemon.ground.refusals["invalid command parameter"] > 0, daemon.ground.refusals
            ftp = daemon.ground.ftp.stats
            assert (
                ftp.requests > 100 and ftp.naks["FILE_PROTECTED"] > 0 and ftp.naks["INVALID_DATA_SIZE"] > 0
            ), ftp
            for kind in (
                "LOCAL_POSITION_NED: not finite",
                "GPS_GLOBAL_ORIGIN: latitude/longitude out of range",
                "GLOBAL_POSITION_INT: latitude/longitude out of range",
                "HEARTBEAT: not an autopilot's",
                "HEARTBEAT: autopilot or vehicle type changed",
                "EXTENDED_SYS_STATE: unknown landed_state",
                "COMMAND_ACK: unknown result",
            ):
                assert alpha.refused[kind] > 0, (kind, alpha.refused)
            assert alpha.telemetry.origin == true_origin  # never replaced by a forged one
            assert daemon.current is None  # nothing the fuzzer sent started anything
            outside = [
                p for p in tmp_path.rglob("*") if p.relative_to(tmp_path).parts[0] not in ("missions", "logs")
            ]
            assert outside == [mission_file], outside
            assert wait_for(lambda: not daemon.ground.ftp.sessions, 5.0)  # abandoned uploads expired

            # ---- phase 2: a real upload and start, then the flight under fire
            station = mavutil.mavlink_connection(
                f"udpin:127.0.0.1:{gcs_port}",
                source_system=245,
                source_component=190,
                dialect="ardupilotmega",
            )
            try:
                beats = _GroundStation(station)
                assert beats.wait("HEARTBEAT", lambda m: m.get_srcComponent() == DAEMON_COMPONENT, 3.0)
                upload(station, mission_file, mission_file.name, DAEMON_SYSTEM, DAEMON_COMPONENT)
                verdict = beats.wait(
                    "STATUSTEXT",
                    lambda m: m.text.startswith("fuzz_hop.yaml: ") and not m.text.endswith("planning"),
                    30.0,
                )
                assert verdict is not None and "ready" in verdict.text, verdict
                station.mav.command_long_send(
                    DAEMON_SYSTEM, DAEMON_COMPONENT, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0
                )
                ack = beats.wait(
                    "COMMAND_ACK",
                    lambda m: m.command == mav.MAV_CMD_MISSION_START and m.target_system == 245,
                    3.0,
                )
                assert ack is not None and ack.result == mav.MAV_RESULT_IN_PROGRESS, ack
                flight_fuzz = Blaster(GroundCorpus(SEED + 2, flying=True), daemon_address, rate=300).start()
                blasters.append(flight_fuzz)
                beats.beats.clear()
                run = daemon.current
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline and run.executor.state not in (
                    MissionState.COMPLETE,
                    MissionState.ABORTED,
                    MissionState.FAILED,
                    MissionState.FINISHED,
                ):
                    beats.pump(0.2)
                assert run.executor.state is MissionState.COMPLETE, run.executor.outcome.reason
                beats.pump(1.5)
            finally:
                station.close()
            beats = beats.beats
            assert_heartbeating(beats, "gcs link during the fuzzed flight")
            goal = np.array(mission.vehicles[0].goal.position)
            assert np.linalg.norm(np.array(fleet.mission_position("alpha")) - goal) <= 0.3
            assert daemon.events.find("fault") == [], daemon.events.find("fault")
            assert run.executor.internal_errors == 0
            assert_no_crash(daemon)
            assert alpha.telemetry.origin == true_origin
            limits = run.executor.runs["alpha"].limits
            sent = alpha.setpoints_sent
        finally:
            for b in blasters:
                b.stop()
            gcs.close()
        tlog = daemon.tlog_path
    # what was refused is in the event log (written at close)
    refused = daemon.events.find("input_refused")
    assert refused and refused[0]["gcs"]["link"] and refused[0]["alpha"]["link"], refused
    # every setpoint the daemon sent (its tlog), and every one the forger heard on the wire
    recorded = daemon_setpoints(tlog)
    assert len(recorded) == sent > 100
    assert_setpoints_sane(recorded, limits)
    heard = [m for _, m in vehicle_fuzz.sniffer.of_type("SET_POSITION_TARGET_LOCAL_NED")]
    assert len(heard) >= 0.9 * sent
    assert_setpoints_sane(heard, limits)


class _GroundStation:
    """Reads a pymavlink ground-station connection: the daemon's HEARTBEAT times, and waits."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.beats: list[float] = []

    def _recv(self, timeout: float):
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        if (
            msg is not None
            and msg.get_type() == "HEARTBEAT"
            and (msg.get_srcSystem(), msg.get_srcComponent()) == (DAEMON_SYSTEM, DAEMON_COMPONENT)
        ):
            self.beats.append(time.monotonic())
        return msg

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._recv(0.05)

    def wait(self, mtype: str, condition: Callable, timeout: float):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self._recv(0.05)
            if (
                msg is not None
                and msg.get_type() == mtype
                and msg.get_srcComponent() == DAEMON_COMPONENT
                and condition(msg)
            ):
                return msg
        return None


class FakePx4:
    """A socket that says it is a PX4 (its HEARTBEATs are a PX4's, system 2) and sends only
    telemetry the daemon must refuse: NaN and infinite positions, a velocity of 1e30, an origin
    at latitude 300° (wrapped into int32: -129.5°) or INT32_MAX, a global position at
    (INT32_MAX, INT32_MAX), impossible altitudes, an unknown landed state, NaN attitude, a
    SYS_STATUS whose every bit is set (pre-arm check passing included), answers that are no
    MAV_RESULT — and random bytes and bad CRCs between them. It reads what the daemon sends."""

    SYSTEM = 2

    def __init__(self, port: int, seed: int) -> None:
        self.address = ("127.0.0.1", port)
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sniffer = Sniffer(self.sock)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> FakePx4:
        self._thread.start()
        return self

    def _cycle(self) -> list[bytes]:
        ids = (self.SYSTEM, 1)
        bad = self.rng.choice([NAN, INF, -INF, FLOAT32_MAX, 1e30])
        msgs = [
            mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 81, 3 << 16, 3, 3),
            mav.MAVLink_sys_status_message(
                *([0xFFFFFFFF] * 3), 1000, 12000, -1, 50, 0, 0, 0, 0, 0, 0, 0xFFFFFFFF, 0xFFFFFFFF, 0xFFFFFFFF
            ),
            mav.MAVLink_local_position_ned_message(1000, bad, 0.0, 0.0, 0.0, 0.0, 0.0),
            mav.MAVLink_local_position_ned_message(1000, 0.0, 0.0, 0.0, 1e30, 0.0, 0.0),
            mav.MAVLink_global_position_int_message(1000, 0x7FFFFFFF, 0x7FFFFFFF, 488000, 0, 0, 0, 0, 0),
            mav.MAVLink_global_position_int_message(
                1000, 473977420, 85455940, 0x7FFFFFFF, 0x7FFFFFFF, 0, 0, 0, 0
            ),
            mav.MAVLink_gps_global_origin_message(LAT_300, 85455940, 488000, 0),
            mav.MAVLink_gps_global_origin_message(0x7FFFFFFF, 0x7FFFFFFF, 0x7FFFFFFF, 0),
            mav.MAVLink_home_position_message(LAT_300, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0),
            mav.MAVLink_extended_sys_state_message(0, 77),
            mav.MAVLink_attitude_message(1000, NAN, NAN, INF, NAN, NAN, NAN),
            mav.MAVLink_command_ack_message(
                mav.MAV_CMD_SET_MESSAGE_INTERVAL, 200, 0, 0, DAEMON_SYSTEM, DAEMON_COMPONENT
            ),
        ]
        out = [pack(m, *ids) for m in msgs]
        broken = bytearray(pack(msgs[2], *ids))
        broken[-1] ^= 0xFF
        out.append(bytes(broken))
        out.append(bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 100))))
        return out

    def _run(self) -> None:
        while not self._stop.is_set():
            for datagram in self._cycle():
                self.sock.sendto(datagram, self.address)
                self.sniffer.read()
            end = time.monotonic() + 0.05  # a cycle at 20 Hz, reading meanwhile
            while time.monotonic() < end:
                self.sniffer.read(0.01)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def test_fake_px4_with_impossible_telemetry_is_never_armed_and_the_other_link_lives(tmp_path):
    mission = parse_mission(MISSION_TWO, "fuzz_pair.yaml")
    origin, specs = mission_specs(mission, "px4")
    alpha_port, bravo_port = free_port_block(1), free_port_block(1)
    cfg = DaemonConfig(
        vehicles=(
            VehicleConfig("alpha", f"udpin:127.0.0.1:{alpha_port}", "px4"),
            VehicleConfig("bravo", f"udpin:127.0.0.1:{bravo_port}", "px4"),
        ),
        log_dir=tmp_path / "logs",
        mission_dir=tmp_path / "missions",
        system_id=DAEMON_SYSTEM,
        health_timeout_s=4.0,
    )
    armed_seen = []
    with (
        SimFleet(specs[:1], api_port_base=alpha_port, gcs_port=0, mission_origin=origin) as fleet,
        Daemon(cfg) as daemon,
    ):
        fake = FakePx4(bravo_port, SEED + 3).start()
        try:
            alpha, bravo = daemon.links["alpha"], daemon.links["bravo"]
            assert wait_for(
                lambda: alpha.telemetry.origin is not None and bravo.system_id == FakePx4.SYSTEM, 10.0
            )
            run = daemon.fly(mission)
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline and run.executor.state is not MissionState.FAILED:
                armed_seen.append(fleet.truth(0).armed)
                time.sleep(0.05)
            assert run.executor.state is MissionState.FAILED
            reason = run.executor.outcome.reason
            assert reason.startswith("bravo: not ready to fly"), reason
            for missing in ("no GPS_GLOBAL_ORIGIN", "no LOCAL_POSITION_NED", "no GLOBAL_POSITION_INT"):
                assert missing in reason, reason
            heartbeats = alpha.telemetry.heartbeats
            time.sleep(1.5)
            # the real vehicle's link: alive, fresh, believed
            tel = alpha.snapshot()
            assert tel.heartbeats > heartbeats and time.monotonic() - tel.last_message < 0.5
            assert tel.position is not None and time.monotonic() - tel.position_time < 0.5
            assert not alpha.refused, alpha.refused
            # the fake: heard (its heartbeats count), nothing else believed
            tb = bravo.snapshot()
            assert tb.heartbeats > 0
            assert tb.origin is None and tb.home is None and tb.position is None and tb.altitude_amsl is None
            assert tb.landed_state == mav.MAV_LANDED_STATE_UNDEFINED
            for kind in (
                "LOCAL_POSITION_NED: not finite",
                "LOCAL_POSITION_NED: velocity out of range",
                "GPS_GLOBAL_ORIGIN: latitude/longitude out of range",
                "GLOBAL_POSITION_INT: latitude/longitude out of range",
                "GLOBAL_POSITION_INT: altitude out of range",
                "HOME_POSITION: latitude/longitude out of range",
                "EXTENDED_SYS_STATE: unknown landed_state",
                "COMMAND_ACK: unknown result",
            ):
                assert bravo.refused[kind] > 0, (kind, bravo.refused)
            assert bravo.connection.stats.refused["bad CRC"] > 0
            assert_no_crash_links(daemon)
            assert daemon.events.find("fault")[0]["action"] == "mission failed, nothing armed"
        finally:
            fake.stop()
        tlog = daemon.tlog_path
    assert not any(armed_seen) and armed_seen
    # nothing armed, no mode changed, nothing taken off, no setpoint: in the tlog and on the wire
    sent = {m.command for m in daemon_commands(tlog)}
    assert not sent & {mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_DO_SET_MODE}, (
        sent
    )
    assert daemon_setpoints(tlog) == []
    assert fake.sniffer.of_type("SET_POSITION_TARGET_LOCAL_NED") == []
    assert not [
        m
        for _, m in fake.sniffer.of_type("COMMAND_LONG")
        if m.command != mav.MAV_CMD_SET_MESSAGE_INTERVAL and m.command != mav.MAV_CMD_REQUEST_MESSAGE
    ]


def assert_no_crash_links(daemon: Daemon) -> None:
    assert all(link.connection.alive for link in daemon.links.values())
    assert daemon._heartbeat.is_alive()
    for link in daemon.links.values():
        assert not link.connection.stats.handler_errors and link.connection.stats.reader_errors == 0


class _StubDaemon:
    """What GroundLink needs of a daemon, with an intake that blocks until released and
    records how many run at once."""

    def __init__(self, tmp_path: Path) -> None:
        from types import SimpleNamespace

        self.config = SimpleNamespace(system_id=DAEMON_SYSTEM, mission_dir=tmp_path / "missions")
        self.events = SimpleNamespace(emit=lambda *a, **k: None)
        self.tlog = None
        self.current = None
        self.busy = False
        self.release = threading.Event()
        self.running = 0
        self.most_at_once = 0
        self.planned: list[str] = []
        self.store = self

    def intake(self, path: Path, plan):
        self.running += 1
        self.most_at_once = max(self.most_at_once, self.running)
        self.release.wait(10.0)
        self.planned.append(path.name)
        self.running -= 1
        from types import SimpleNamespace

        return SimpleNamespace(state="invalid", name=path.name, reason="stub")

    def plan(self, mission):
        raise AssertionError("not called by the stub's intake")


def test_a_flood_of_uploads_is_planned_one_at_a_time_from_a_bounded_queue(tmp_path):
    """Each arrived mission used to get its own planning thread: a client committing small
    uploads in a loop made threads without bound. One worker, at most MAX_QUEUED_INTAKES
    waiting; a name already waiting is not queued twice."""
    stub = _StubDaemon(tmp_path)
    link = ground_module.GroundLink(stub, f"udpout:127.0.0.1:{free_port_block(1)}", None).start()
    try:
        names = [tmp_path / "missions" / f"m{i}.yaml" for i in range(20)]
        link._on_mission_file(names[0])
        assert wait_for(lambda: stub.running == 1, 2.0)  # m0 is being planned, off the queue
        for path in names[1:] + names[1:5]:  # and some again while they wait
            link._on_mission_file(path)
        queued = ground_module.MAX_QUEUED_INTAKES
        assert link.refusals["mission intake (queue full)"] == 19 - queued
        threads = threading.active_count()
        stub.release.set()
        assert wait_for(lambda: len(stub.planned) == 1 + queued, 5.0)
        time.sleep(0.2)
        assert stub.planned == [p.name for p in names[: 1 + queued]]
        assert stub.most_at_once == 1 and threading.active_count() <= threads
        assert link.alive
    finally:
        link.close()
