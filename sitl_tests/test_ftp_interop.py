"""MAVLink FTP over real loopback UDP: the server behind an :class:`FtpEndpoint` on a
:class:`MavConnection` (``udpin``), and real clients — pymavlink's mavftp, MAVSDK's ftp
plugin (native v4 binding), and ``companion.mavlink.ftp_client.upload``.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from conftest import free_port_block, wait_for  # noqa: E402
from pymavlink import mavftp, mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from companion.mavlink.connection import MavConnection  # noqa: E402
from companion.mavlink.ftp import ErrorCode, FtpEndpoint, FtpPayload, FtpServer, Opcode, crc32  # noqa: E402
from companion.mavlink.ftp_client import FtpError, upload  # noqa: E402

pytestmark = pytest.mark.timeout(20)

SYSID = 7  # not 1: the clients must really address the daemon's system
COMPID = 191
MISSIONS = Path(__file__).resolve().parents[1] / "mission_configs"
MISSION = MISSIONS / "swap4.yaml"


class Harness:
    """The daemon's FTP in miniature: server, endpoint, udpin link, heartbeats (MAVSDK only
    talks to systems it has heard), service() for timeouts."""

    def __init__(self, root: Path, **server_kw) -> None:
        self.port = free_port_block(1)
        self.written: list[Path] = []
        server_kw.setdefault("on_file_written", self.written.append)
        self.server = FtpServer(root, **server_kw)
        self.connection = MavConnection(
            f"udpin:127.0.0.1:{self.port}",
            source_system=SYSID,
            source_component=COMPID,
            on_message=self._on_message,
            name="ftp-test",
        )
        self.endpoint = FtpEndpoint(self.server, self.connection, SYSID, COMPID)
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, daemon=True)

    def start(self) -> Harness:
        self.connection.start()
        self._ticker.start()
        return self

    def _on_message(self, msg) -> None:
        self.endpoint.handle(msg)

    def _tick(self) -> None:
        while not self._stop.wait(0.2):
            self.connection.send(
                self.connection.mav.heartbeat_encode(
                    mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE
                )
            )
            self.server.service()

    def close(self) -> None:
        self._stop.set()
        self._ticker.join(timeout=1.0)
        self.connection.close()
        self.server.close()


@pytest.fixture
def area(tmp_path):
    (tmp_path / "root").mkdir()
    (tmp_path / "outside").mkdir()
    return tmp_path


@pytest.fixture
def make_harness(area):
    made = []

    def make(**server_kw) -> Harness:
        made.append(Harness(area / "root", **server_kw).start())
        return made[-1]

    yield make
    for h in made:
        h.close()


def gcs(port: int, system: int = 245, component: int = 190):
    return mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=system, source_component=component, dialect="ardupilotmega"
    )


def listing(area: Path) -> list[str]:
    return sorted(str(p.relative_to(area)) for p in area.rglob("*"))


class RawClient:
    """Hand-made requests, for the misbehaving clients (abandon, hold a session)."""

    def __init__(self, port: int, system: int) -> None:
        self.conn = gcs(port, system, 190)
        self.system = system
        self.seq = 0

    def __call__(
        self, opcode: int, data: bytes = b"", session: int = 0, offset: int = 0, timeout: float = 2.0
    ) -> FtpPayload:
        seq, self.seq = self.seq, self.seq + 1
        payload = FtpPayload(seq, session, opcode, len(data), 0, 0, offset, data).pack()
        self.conn.mav.file_transfer_protocol_send(0, SYSID, COMPID, payload)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.2)
            # udpin sends to every client it has heard: keep only what is addressed to us
            if msg is not None and (msg.target_system, msg.target_component) == (self.system, 190):
                reply = FtpPayload.unpack(bytes(msg.payload))
                if reply.seq_number == seq + 1:
                    return reply
        raise AssertionError(f"no reply to opcode {opcode}")

    def close(self) -> None:
        self.conn.close()


# ---------------------------------------------------------------------------- (a) pymavlink
def test_pymavlink_mavftp_put(make_harness, area):
    h = make_harness()
    conn = gcs(h.port)
    try:
        client = mavftp.MAVFTP(conn, SYSID, COMPID)  # sends ResetSessions, as mavftp always does
        assert client.cmd_put([str(MISSION), "/swap4.yaml"]).error_code == mavftp.FtpError.Success
        ret = client.process_ftp_reply("put", timeout=10)
        assert ret.error_code == mavftp.FtpError.Success
        assert (area / "root" / "swap4.yaml").read_bytes() == MISSION.read_bytes()
        assert h.written == [h.server.root / "swap4.yaml"]
        # and it lists it, in the format mavftp parses (F<name>\t<size>)
        ret = client.cmd_list(["/"])
        assert [(e.name, e.size_b) for e in ret.directory_listing] == [("swap4.yaml", MISSION.stat().st_size)]
    finally:
        conn.close()
    assert listing(area) == ["outside", "root", "root/swap4.yaml"]


# ---------------------------------------------------------------------------- (b) MAVSDK
def test_mavsdk_ftp_plugin_upload(make_harness, area):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.ftp import Ftp, FtpResult

    h = make_harness()
    local = MISSIONS / "rod_free.yaml"
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{h.port}")  # to the harness's udpin
        assert wait_for(lambda: any(s.get_system_id() == SYSID for s in sdk.get_systems()), 5.0)
        system = next(s for s in sdk.get_systems() if s.get_system_id() == SYSID)
        ftp = Ftp(system)
        ftp.set_target_compid(COMPID)  # MAVSDK's ftp targets the autopilot unless told
        results, done = [], threading.Event()

        def on_upload(result, progress, _user):
            results.append((result, progress.bytes_transferred, progress.total_bytes))
            if result != FtpResult.NEXT:
                done.set()

        ftp.upload_async(str(local), "/", on_upload)  # MAVSDK sends "/rod_free.yaml" + NUL
        assert done.wait(10.0)
        assert results[-1][0] == FtpResult.SUCCESS, results
        assert (area / "root" / "rod_free.yaml").read_bytes() == local.read_bytes()
        # MAVSDK's own CRC32 of the local file against the server's CalcFileCRC32
        assert ftp.are_files_identical(str(local), "/rod_free.yaml") is True
        assert ftp.are_files_identical(str(MISSION), "/rod_free.yaml") is False
    finally:
        sdk.destroy()
    assert listing(area) == ["outside", "root", "root/rod_free.yaml"]


# ---------------------------------------------------------------------------- (c) our client
def test_companion_upload_returns_matching_crc(make_harness, area):
    h = make_harness()
    conn = gcs(h.port)
    progress = []
    try:
        value = upload(conn, MISSION, "swap4.yaml", SYSID, progress=lambda a, b: progress.append((a, b)))
    finally:
        conn.close()
    assert value == crc32(MISSION.read_bytes())
    assert (area / "root" / "swap4.yaml").read_bytes() == MISSION.read_bytes()
    total = MISSION.stat().st_size
    assert progress and progress[-1] == (total, total) and all(b == total for _, b in progress)


def test_companion_upload_signed(make_harness, area):
    key = bytes(range(32))
    h = make_harness()
    # the daemon's link: signs what it sends, accepts unsigned HEARTBEAT only
    h.connection.conn.setup_signing(
        key,
        sign_outgoing=True,
        allow_unsigned_callback=lambda _m, msg_id: msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT,
    )
    conn = gcs(h.port)
    conn.setup_signing(key, sign_outgoing=True)
    try:
        assert upload(conn, MISSION, "signed.yaml", SYSID) == crc32(MISSION.read_bytes())
    finally:
        conn.close()
    unsigned = gcs(h.port, system=246)
    try:
        with pytest.raises(FtpError) as err:  # refused by signing: no reply at all
            upload(unsigned, MISSION, "unsigned.yaml", SYSID, timeout_s=5)
    finally:
        unsigned.close()
    assert err.value.reason == "RemoteReplyTimeout"
    assert listing(area) == ["outside", "root", "root/signed.yaml"]


def test_companion_upload_detects_crc_mismatch(make_harness, area):
    """The stored file differs from what was sent (here: changed right after it is written)."""
    h = make_harness(on_file_written=lambda p: p.write_bytes(p.read_bytes() + b"#"))
    conn = gcs(h.port)
    try:
        with pytest.raises(FtpError) as err:
            upload(conn, MISSION, "swap4.yaml", SYSID)
    finally:
        conn.close()
    assert err.value.reason == "CrcMismatch" and "swap4.yaml" in str(err.value)


def test_upload_refused_while_flying(make_harness, area):
    h = make_harness(write_allowed=lambda: "mission demo is flying")
    conn = gcs(h.port)
    try:
        with pytest.raises(FtpError) as err:
            upload(conn, MISSION, "swap4.yaml", SYSID)
    finally:
        conn.close()
    assert err.value.reason == "FileProtected"
    assert listing(area) == ["outside", "root"]


# ---------------------------------------------------------------------------- (d) confinement
@pytest.mark.parametrize(
    "remote, reason",
    [
        ("../escape.yaml", "FileProtected"),
        ("/../../escape.yaml", "FileProtected"),
        ("sub/../../escape.yaml", "FileProtected"),
        ("ABSOLUTE", "FileNotFound"),  # an absolute path into outside/: root-relative, no such dir
    ],
)
def test_escape_refused(make_harness, area, remote, reason):
    if remote == "ABSOLUTE":
        remote = str(area / "outside" / "escape.yaml")
    h = make_harness()
    conn = gcs(h.port)
    try:
        with pytest.raises(FtpError) as err:
            upload(conn, MISSION, remote, SYSID)
    finally:
        conn.close()
    assert err.value.reason == reason, err.value
    assert listing(area) == ["outside", "root"]
    assert not (area / "escape.yaml").exists() and not (area.parent / "escape.yaml").exists()


# ---------------------------------------------------------------------------- (e) size limit
def test_oversized_file_refused(make_harness, area, tmp_path_factory):
    big = tmp_path_factory.mktemp("local") / "big.yaml"
    big.write_bytes(MISSION.read_bytes() * 4)
    h = make_harness(max_file_bytes=1000)
    conn = gcs(h.port)
    try:
        with pytest.raises(FtpError) as err:
            upload(conn, big, "big.yaml", SYSID)
    finally:
        conn.close()
    assert err.value.reason == "FailErrno" and "EFBIG" in str(err.value)
    assert listing(area) == ["outside", "root"] and h.written == []


# ---------------------------------------------------------------------------- (f) concurrency
def test_second_concurrent_upload_refused(make_harness, area):
    h = make_harness()
    first = RawClient(h.port, system=250)
    second = gcs(h.port, system=245)
    try:
        r = first(Opcode.CREATE_FILE, b"first.yaml")
        assert r.opcode == Opcode.ACK
        with pytest.raises(FtpError) as err:
            upload(second, MISSION, "second.yaml", SYSID)
        assert err.value.reason == "NoSessionsAvailable"
        # the first upload was not disturbed (not even by mavftp's ResetSessions)
        assert first(Opcode.WRITE_FILE, b"one: 1\n", session=r.session).opcode == Opcode.ACK
        assert first(Opcode.TERMINATE_SESSION, session=r.session).opcode == Opcode.ACK
        assert (area / "root" / "first.yaml").read_bytes() == b"one: 1\n"
        # and once it is done, the second one goes through
        assert upload(second, MISSION, "second.yaml", SYSID) == crc32(MISSION.read_bytes())
    finally:
        first.close()
        second.close()
    assert listing(area) == ["outside", "root", "root/first.yaml", "root/second.yaml"]


# ---------------------------------------------------------------------------- (g) truncation
def test_abandoned_transfer_leaves_nothing(make_harness, area):
    h = make_harness(session_timeout_s=1.0)
    client = RawClient(h.port, system=250)
    data = MISSION.read_bytes()
    try:
        r = client(Opcode.CREATE_FILE, b"half.yaml")
        for ofs in range(0, len(data) // 2, 239):
            assert (
                client(Opcode.WRITE_FILE, data[ofs : ofs + 239], session=r.session, offset=ofs).opcode
                == Opcode.ACK
            )
        assert len(os.listdir(area / "root")) == 1  # the hidden temp file, nothing named half.yaml
        # the client goes away: the session times out and its temp file goes with it
        assert wait_for(lambda: os.listdir(area / "root") == [], 5.0)
        reply = client(Opcode.TERMINATE_SESSION, session=r.session)
        assert reply.opcode == Opcode.NAK and reply.body[0] == ErrorCode.INVALID_SESSION
    finally:
        client.close()
    assert listing(area) == ["outside", "root"] and h.written == []


def test_reset_transfer_leaves_nothing(make_harness, area):
    h = make_harness()
    client = RawClient(h.port, system=250)
    try:
        r = client(Opcode.CREATE_FILE, b"half.yaml")
        client(Opcode.WRITE_FILE, b"half", session=r.session)
        assert client(Opcode.RESET_SESSIONS).opcode == Opcode.ACK
        assert os.listdir(area / "root") == []
        # mavftp then reports a missing file on CRC (and our client would raise)
        crc = client(Opcode.CALC_FILE_CRC32, b"half.yaml")
        assert crc.opcode == Opcode.NAK and crc.body[0] == ErrorCode.FILE_NOT_FOUND
    finally:
        client.close()
    assert listing(area) == ["outside", "root"] and h.written == []


def test_crc_request_retransmitted_on_lost_reply(make_harness, area):
    """The same request twice (a lost reply) is answered twice from the reply cache."""
    h = make_harness()
    (area / "root" / "m.yaml").write_bytes(b"abc")
    client = RawClient(h.port, system=250)
    try:
        a = client(Opcode.CALC_FILE_CRC32, b"m.yaml")
        client.seq -= 1
        b = client(Opcode.CALC_FILE_CRC32, b"m.yaml")
    finally:
        client.close()
    assert a == b and struct.unpack("<I", a.body) == (crc32(b"abc"),)
    assert h.server.stats.retransmitted == 1
