"""The MAVLink FTP server as a pure protocol: payload in, payload out (no sockets).

Every opcode path, path confinement, limits, ownership, retransmission, timeouts, and a
seeded fuzz of thousands of random payloads that must never raise.
"""

from __future__ import annotations

import errno
import os
import random
import struct
from pathlib import Path

import pytest

from companion.mavlink.ftp import (
    HEADER_LEN,
    MAX_DATA,
    PAYLOAD_LEN,
    TEMP_PREFIX,
    ErrorCode,
    FtpPayload,
    FtpServer,
    Opcode,
    crc32,
)

GCS = (245, 190)
OTHER = (246, 190)
MISSION = b"name: test\nvehicles:\n  - name: a\n" + bytes(range(256)) * 3  # > 239, binary-safe


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def request(
    opcode: int,
    data: bytes = b"",
    *,
    seq: int = 0,
    session: int = 0,
    offset: int = 0,
    size: int | None = None,
) -> bytes:
    return FtpPayload(seq, session, opcode, len(data) if size is None else size, 0, 0, offset, data).pack()


class Client:
    """Sends requests to a server from one sender with an advancing sequence number."""

    def __init__(self, server: FtpServer, sender=GCS) -> None:
        self.server, self.sender, self.seq = server, sender, 0
        self.session = 0

    def raw(self, opcode: int, data: bytes = b"", **kw) -> bytes:
        kw.setdefault("session", self.session)
        payload = request(opcode, data, seq=self.seq, **kw)
        self.seq = (self.seq + 1) & 0xFFFF
        reply = self.server.handle(payload, self.sender)
        assert reply is not None and len(reply) == PAYLOAD_LEN
        return reply

    def __call__(self, opcode: int, data: bytes = b"", **kw) -> FtpPayload:
        return FtpPayload.unpack(self.raw(opcode, data, **kw))

    def put(self, name: str, content: bytes, chunk: int = MAX_DATA, terminate: bool = True) -> FtpPayload:
        r = self(Opcode.CREATE_FILE, name.encode())
        assert r.opcode == Opcode.ACK, nak(r)
        self.session = r.session
        for ofs in range(0, len(content), chunk):
            w = self(Opcode.WRITE_FILE, content[ofs : ofs + chunk], offset=ofs)
            if w.opcode != Opcode.ACK:
                return w
        return self(Opcode.TERMINATE_SESSION) if terminate else r


def nak(reply: FtpPayload):
    """(ErrorCode, errno or None) of a NAK; None for an ACK."""
    if reply.opcode == Opcode.ACK:
        return None
    assert reply.opcode == Opcode.NAK
    body = reply.body
    return (ErrorCode(body[0]), body[1] if body[0] == ErrorCode.FAIL_ERRNO else None)


@pytest.fixture
def area(tmp_path):
    """root/ for the server and outside/ next to it, which must stay empty."""
    (tmp_path / "outside").mkdir()
    return tmp_path


@pytest.fixture
def written():
    return []


@pytest.fixture
def server(area, written):
    return FtpServer(area / "root", on_file_written=written.append, clock=FakeClock())


def files_in(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


# ---------------------------------------------------------------------------- wire format
def test_header_layout_is_px4_payload_header():
    p = FtpPayload(
        seq_number=0x1234,
        session=5,
        opcode=7,
        size=3,
        req_opcode=6,
        burst_complete=1,
        offset=0xA1B2C3D4,
        data=b"xyz",
    ).pack()
    assert len(p) == PAYLOAD_LEN == 251 and HEADER_LEN == 12 and MAX_DATA == 239
    assert p[0:2] == b"\x34\x12" and p[2] == 5 and p[3] == 7 and p[4] == 3 and p[5] == 6
    assert p[6] == 1 and p[7] == 0 and p[8:12] == b"\xd4\xc3\xb2\xa1" and p[12:15] == b"xyz"
    assert FtpPayload.unpack(p).body == b"xyz"


def _crc32part(data: bytes, crc: int = 0) -> int:
    """NuttX/PX4 crc32part, bit by bit: reflected 0xEDB88320, no initial or final inversion."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def test_crc32_is_px4_crc32part():
    rng = random.Random(7)
    for n in (0, 1, 9, 255, 1000):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc32(data) == _crc32part(data)
        assert crc32(data[n // 2 :], crc32(data[: n // 2])) == _crc32part(data)  # continues
    assert crc32(b"123456789") == 0x2DFD2D88  # differs from zlib's 0xCBF43926: no inversions


def test_reply_is_request_plus_one_with_req_opcode_and_offset(server):
    r = FtpPayload.unpack(server.handle(request(Opcode.NONE, seq=41, session=3, offset=99), GCS))
    assert (r.opcode, r.req_opcode, r.seq_number, r.session, r.offset) == (Opcode.ACK, Opcode.NONE, 42, 3, 99)
    r = FtpPayload.unpack(server.handle(request(Opcode.NONE, seq=0xFFFF), GCS))
    assert r.seq_number == 0  # wraps


def test_unknown_opcode_bad_size_short_payloads(server):
    for opcode in (16, 50, 127, 130, 255):
        r = FtpPayload.unpack(server.handle(request(opcode, seq=opcode), GCS))
        assert nak(r) == (ErrorCode.UNKNOWN_COMMAND, None) and r.req_opcode == opcode
    r = FtpPayload.unpack(server.handle(request(Opcode.LIST_DIRECTORY, b"/", size=240), GCS))
    assert nak(r) == (ErrorCode.INVALID_DATA_SIZE, None)
    assert server.handle(b"", GCS) is None and server.handle(b"\x01" * 11, GCS) is None
    assert server.handle(b"\0" * 252, GCS) is None
    # ACK/NAK sent to us (a looped-back reply) is not answered: no ping-pong between servers
    assert server.handle(request(Opcode.ACK), GCS) is None
    assert server.handle(request(Opcode.NAK), GCS) is None
    # MAVLink 2 trims trailing zeros: a short payload with a whole header is zero-filled
    r = FtpPayload.unpack(server.handle(request(Opcode.NONE, seq=5)[:HEADER_LEN], GCS))
    assert r.opcode == Opcode.ACK and r.seq_number == 6


# ---------------------------------------------------------------------------- uploads
def test_upload_appears_only_after_terminate(server, area, written):
    c = Client(server)
    r = c(Opcode.CREATE_FILE, b"/m.yaml")
    assert r.opcode == Opcode.ACK and r.req_opcode == Opcode.CREATE_FILE and r.session == 0
    c.session = r.session
    w = c(Opcode.WRITE_FILE, MISSION[:MAX_DATA], offset=0)
    assert w.opcode == Opcode.ACK and w.offset == 0 and struct.unpack("<I", w.body) == (MAX_DATA,)
    for ofs in range(MAX_DATA, len(MISSION), MAX_DATA):
        w = c(Opcode.WRITE_FILE, MISSION[ofs : ofs + MAX_DATA], offset=ofs)
        assert w.opcode == Opcode.ACK and w.offset == ofs  # echoed: pymavlink maps the ACK by it
    root = area / "root"
    assert not (root / "m.yaml").exists() and written == []
    assert all(n.startswith(TEMP_PREFIX) for n in os.listdir(root))  # only the hidden temp file
    assert c(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert (root / "m.yaml").read_bytes() == MISSION and os.listdir(root) == ["m.yaml"]
    assert written == [root / "m.yaml"] and server.stats.files_written == 1


def test_upload_replaces_existing_file_atomically(server, area):
    (area / "root" / "m.yaml").write_bytes(b"old content that is longer than the new one" * 10)
    assert Client(server).put("m.yaml", b"new").opcode == Opcode.ACK
    assert (area / "root" / "m.yaml").read_bytes() == b"new"


def test_empty_upload(server, area):
    assert Client(server).put("empty.yaml", b"").opcode == Opcode.ACK
    assert (area / "root" / "empty.yaml").read_bytes() == b""


def test_out_of_order_and_repeated_writes(server, area):
    """pymavlink keeps five writes in flight and repeats lost ones."""
    c = Client(server)
    c.session = c(Opcode.CREATE_FILE, b"m.yaml").session
    blocks = [(ofs, MISSION[ofs : ofs + 80]) for ofs in range(0, len(MISSION), 80)]
    for ofs, data in reversed(blocks):
        assert c(Opcode.WRITE_FILE, data, offset=ofs).opcode == Opcode.ACK
    ofs, data = blocks[1]
    assert c(Opcode.WRITE_FILE, data, offset=ofs).opcode == Opcode.ACK
    assert c(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert (area / "root" / "m.yaml").read_bytes() == MISSION


def test_upload_with_a_hole_is_discarded(server, area, written):
    c = Client(server)
    c.session = c(Opcode.CREATE_FILE, b"m.yaml").session
    c(Opcode.WRITE_FILE, b"tail", offset=100)
    assert nak(c(Opcode.TERMINATE_SESSION)) == (ErrorCode.FAIL, None)
    assert os.listdir(area / "root") == [] and written == []


@pytest.mark.parametrize("name", ["m.yaml", "/m.yaml", "./m.yaml", "//m.yaml", "m.yaml\0", "/./m.yaml\0\0"])
def test_path_forms_name_root(server, area, name):
    """pymavlink sends the name as given; MAVSDK sends remote_dir/filename with its NUL."""
    assert Client(server).put(name, b"x").opcode == Opcode.ACK
    assert files_in(area) == ["outside", "root", "root/m.yaml"]


def test_upload_into_subdirectory(server, area):
    c = Client(server)
    assert c(Opcode.CREATE_DIRECTORY, b"/missions").opcode == Opcode.ACK
    assert c.put("/missions/a.yaml", b"a").opcode == Opcode.ACK
    assert (area / "root" / "missions" / "a.yaml").read_bytes() == b"a"
    assert nak(c(Opcode.CREATE_FILE, b"nodir/a.yaml")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.CREATE_FILE, b"missions")) == (ErrorCode.FAIL_ERRNO, errno.EISDIR)


def test_open_file_wo_keeps_content(server, area):
    path = area / "root" / "m.yaml"
    path.write_bytes(b"0123456789")
    c = Client(server)
    r = c(Opcode.OPEN_FILE_WO, b"m.yaml")
    assert r.opcode == Opcode.ACK and struct.unpack("<I", r.body) == (10,)
    c.session = r.session
    c(Opcode.WRITE_FILE, b"ab", offset=3)
    assert path.read_bytes() == b"0123456789"  # not before terminate
    assert c(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert path.read_bytes() == b"012ab56789"


# ---------------------------------------------------------------------------- confinement
@pytest.mark.parametrize(
    "name", [b"../x", b"/../x", b"a/../../x", b"../outside/x", b"/../../../etc/x", b"sub/../x", b".."]
)
def test_dotdot_refused(server, area, name):
    c = Client(server)
    for opcode in (
        Opcode.CREATE_FILE,
        Opcode.OPEN_FILE_WO,
        Opcode.OPEN_FILE_RO,
        Opcode.REMOVE_FILE,
        Opcode.CREATE_DIRECTORY,
        Opcode.CALC_FILE_CRC32,
        Opcode.LIST_DIRECTORY,
    ):
        assert nak(c(opcode, name)) == (ErrorCode.FILE_PROTECTED, None), opcode
    assert nak(c(Opcode.RENAME, b"a\0" + name)) == (ErrorCode.FILE_PROTECTED, None)
    assert files_in(area) == ["outside", "root"]


def test_absolute_paths_are_root_relative(server, area):
    """'/tmp/.../outside/x' names root/tmp/.../outside/x (no such directory), never the real one."""
    c = Client(server)
    target = str(area / "outside" / "x").encode()
    assert nak(c(Opcode.CREATE_FILE, target)) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.OPEN_FILE_RO, b"/etc/passwd")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.LIST_DIRECTORY, b"/etc")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert files_in(area) == ["outside", "root"]


def test_nul_and_undecodable_names_refused(server, area):
    c = Client(server)
    assert nak(c(Opcode.CREATE_FILE, b"m.yaml\0../../x")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)
    assert nak(c(Opcode.CREATE_FILE, b"\xff\xfe.yaml")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)
    assert nak(c(Opcode.CREATE_FILE, b"")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)
    assert nak(c(Opcode.CREATE_FILE, b"/")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)
    assert files_in(area) == ["outside", "root"]


def test_symlinks_leaving_root_refused(server, area):
    root, outside = area / "root", area / "outside"
    (outside / "secret").write_bytes(b"secret")
    (root / "out").symlink_to(outside, target_is_directory=True)
    (root / "secret").symlink_to(outside / "secret")
    (root / "fine.yaml").write_bytes(b"fine")
    (root / "alias.yaml").symlink_to(root / "fine.yaml")  # inside root: allowed
    c = Client(server)
    assert nak(c(Opcode.CREATE_FILE, b"out/x")) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(c(Opcode.OPEN_FILE_RO, b"secret")) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(c(Opcode.CALC_FILE_CRC32, b"out/secret")) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(c(Opcode.LIST_DIRECTORY, b"out")) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(c(Opcode.REMOVE_FILE, b"secret")) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(c(Opcode.TRUNCATE_FILE, b"secret")) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(c(Opcode.RENAME, b"fine.yaml\0out/stolen")) == (ErrorCode.FILE_PROTECTED, None)
    listing = c(Opcode.LIST_DIRECTORY, b"/").body
    assert b"out" not in listing and b"secret" not in listing and b"Falias.yaml\t4\0" in listing
    r = c(Opcode.CALC_FILE_CRC32, b"alias.yaml")
    assert struct.unpack("<I", r.body) == (crc32(b"fine"),)
    assert os.listdir(outside) == ["secret"] and (outside / "secret").read_bytes() == b"secret"


def test_temp_files_are_not_client_paths(server, area):
    c = Client(server)
    c.session = c(Opcode.CREATE_FILE, b"m.yaml").session
    temp = [n for n in os.listdir(area / "root") if n.startswith(TEMP_PREFIX)][0]
    other = Client(server, OTHER)
    for opcode in (Opcode.OPEN_FILE_RO, Opcode.REMOVE_FILE, Opcode.CALC_FILE_CRC32):
        assert nak(other(opcode, temp.encode())) == (ErrorCode.FILE_PROTECTED, None)
    assert nak(other(Opcode.LIST_DIRECTORY, b"")) == (ErrorCode.EOF, None)  # hidden


# ---------------------------------------------------------------------------- limits
def test_oversized_upload_refused_and_discarded(area, written):
    server = FtpServer(area / "root", max_file_bytes=500, on_file_written=written.append)
    c = Client(server)
    r = c.put("big.yaml", MISSION)  # 1000 bytes > 500
    assert r.req_opcode == Opcode.WRITE_FILE and nak(r) == (ErrorCode.FAIL_ERRNO, errno.EFBIG)
    # a client that goes on (MAVSDK and pymavlink terminate after a NAK) gets nothing stored
    assert nak(c(Opcode.WRITE_FILE, b"x", offset=0)) is None
    assert nak(c(Opcode.TERMINATE_SESSION)) == (ErrorCode.FAIL, None)
    assert os.listdir(area / "root") == [] and written == []
    assert Client(server, OTHER).put("ok.yaml", MISSION[:500]).opcode == Opcode.ACK  # exactly the limit


def test_second_concurrent_upload_refused(server, area):
    a, b = Client(server, GCS), Client(server, OTHER)
    a.session = a(Opcode.CREATE_FILE, b"a.yaml").session
    assert nak(b(Opcode.CREATE_FILE, b"b.yaml")) == (ErrorCode.NO_SESSIONS_AVAILABLE, None)
    assert nak(b(Opcode.OPEN_FILE_WO, b"b.yaml")) == (ErrorCode.NO_SESSIONS_AVAILABLE, None)
    assert nak(a(Opcode.CREATE_FILE, b"c.yaml")) == (ErrorCode.NO_SESSIONS_AVAILABLE, None)
    a(Opcode.WRITE_FILE, b"a", offset=0)
    assert a(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert b.put("b.yaml", b"b").opcode == Opcode.ACK  # the slot is free again
    assert files_in(area / "root") == ["a.yaml", "b.yaml"]


def test_max_write_sessions_two(area):
    server = FtpServer(area / "root", max_write_sessions=2)
    a, b, c = Client(server, (1, 1)), Client(server, (2, 1)), Client(server, (3, 1))
    ra, rb = a(Opcode.CREATE_FILE, b"a"), b(Opcode.CREATE_FILE, b"b")
    assert (ra.session, rb.session) == (0, 1)
    assert nak(c(Opcode.CREATE_FILE, b"c")) == (ErrorCode.NO_SESSIONS_AVAILABLE, None)


def test_write_allowed_refusal(area, written):
    refusal = {"why": "mission demo is flying"}
    server = FtpServer(area / "root", write_allowed=lambda: refusal["why"], on_file_written=written.append)
    (area / "root" / "keep.yaml").write_bytes(b"keep")
    c = Client(server)
    for opcode, data in (
        (Opcode.CREATE_FILE, b"m.yaml"),
        (Opcode.OPEN_FILE_WO, b"keep.yaml"),
        (Opcode.REMOVE_FILE, b"keep.yaml"),
        (Opcode.CREATE_DIRECTORY, b"d"),
        (Opcode.REMOVE_DIRECTORY, b"d"),
        (Opcode.TRUNCATE_FILE, b"keep.yaml"),
        (Opcode.RENAME, b"keep.yaml\0x.yaml"),
    ):
        assert nak(c(opcode, data)) == (ErrorCode.FILE_PROTECTED, None), opcode
    # reading is still fine while a mission flies
    assert c(Opcode.CALC_FILE_CRC32, b"keep.yaml").opcode == Opcode.ACK
    # a mission that starts mid-upload: the rest is refused and nothing is stored
    refusal["why"] = None
    c.session = c(Opcode.CREATE_FILE, b"m.yaml").session
    assert c(Opcode.WRITE_FILE, b"abc", offset=0).opcode == Opcode.ACK
    refusal["why"] = "mission demo is flying"
    assert nak(c(Opcode.WRITE_FILE, b"def", offset=3)) == (ErrorCode.FILE_PROTECTED, None)
    refusal["why"] = None
    assert nak(c(Opcode.TERMINATE_SESSION)) == (ErrorCode.FAIL, None)
    assert files_in(area / "root") == ["keep.yaml"] and written == []


def test_write_allowed_checked_at_commit_and_fails_closed(area):
    state = {"why": None}

    def allowed():
        if state["why"] == "raise":
            raise RuntimeError("boom")
        return state["why"]

    server = FtpServer(area / "root", write_allowed=allowed)
    c = Client(server)
    c.put("m.yaml", b"abc", terminate=False)
    state["why"] = "raise"
    assert nak(c(Opcode.TERMINATE_SESSION)) == (ErrorCode.FILE_PROTECTED, None)
    assert os.listdir(area / "root") == []


# ---------------------------------------------------------------------------- sessions
def test_sessions_belong_to_their_sender(server, area):
    a, b = Client(server, GCS), Client(server, OTHER)
    a.session = a(Opcode.CREATE_FILE, b"a.yaml").session
    b.session = a.session
    assert nak(b(Opcode.WRITE_FILE, b"evil", offset=0)) == (ErrorCode.INVALID_SESSION, None)
    assert nak(b(Opcode.TERMINATE_SESSION)) == (ErrorCode.INVALID_SESSION, None)
    assert b(Opcode.RESET_SESSIONS).opcode == Opcode.ACK  # resets only b's own
    a(Opcode.WRITE_FILE, b"good", offset=0)
    assert a(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert (area / "root" / "a.yaml").read_bytes() == b"good"


def test_invalid_session_and_wrong_kind(server, area):
    (area / "root" / "r.yaml").write_bytes(b"r")
    c = Client(server)
    assert nak(c(Opcode.TERMINATE_SESSION, session=7)) == (ErrorCode.INVALID_SESSION, None)
    assert nak(c(Opcode.WRITE_FILE, b"x", session=7)) == (ErrorCode.INVALID_SESSION, None)
    assert nak(c(Opcode.READ_FILE, session=7)) == (ErrorCode.INVALID_SESSION, None)
    ro = c(Opcode.OPEN_FILE_RO, b"r.yaml").session
    assert nak(c(Opcode.WRITE_FILE, b"x", session=ro)) == (ErrorCode.INVALID_SESSION, None)
    wo = c(Opcode.CREATE_FILE, b"w.yaml").session
    assert nak(c(Opcode.READ_FILE, session=wo)) == (ErrorCode.INVALID_SESSION, None)
    assert nak(c(Opcode.BURST_READ_FILE, session=wo)) == (ErrorCode.INVALID_SESSION, None)
    assert (area / "root" / "r.yaml").read_bytes() == b"r"


def test_reset_sessions_discards_uploads(server, area, written):
    c = Client(server)
    c.put("m.yaml", MISSION, terminate=False)
    assert c(Opcode.RESET_SESSIONS).opcode == Opcode.ACK
    assert os.listdir(area / "root") == [] and written == [] and server.sessions == {}
    assert nak(c(Opcode.TERMINATE_SESSION)) == (ErrorCode.INVALID_SESSION, None)


def test_timeout_discards_abandoned_upload(area, written):
    clock = FakeClock()
    server = FtpServer(area / "root", session_timeout_s=10.0, clock=clock, on_file_written=written.append)
    c = Client(server)
    c.put("m.yaml", MISSION[:300], terminate=False)
    clock.t += 9.0
    assert server.service() == 0 and len(os.listdir(area / "root")) == 1  # temp still there
    c(Opcode.WRITE_FILE, MISSION[300:400], offset=300)  # activity restarts the clock
    clock.t += 9.5
    assert server.service() == 0
    clock.t += 1.0
    assert server.service() == 1 and server.stats.sessions_expired == 1
    assert os.listdir(area / "root") == [] and written == []
    assert nak(c(Opcode.TERMINATE_SESSION)) == (ErrorCode.INVALID_SESSION, None)


def test_timeout_also_applied_by_handle(area):
    """A stale upload does not block a new one even if nobody calls service()."""
    clock = FakeClock()
    server = FtpServer(area / "root", clock=clock)
    Client(server, GCS).put("a.yaml", b"a", terminate=False)
    b = Client(server, OTHER)
    assert nak(b(Opcode.CREATE_FILE, b"b.yaml")) == (ErrorCode.NO_SESSIONS_AVAILABLE, None)
    clock.t += 10.5
    assert b.put("b.yaml", b"b").opcode == Opcode.ACK
    assert os.listdir(area / "root") == ["b.yaml"]


def test_close_discards_everything(server, area):
    Client(server).put("m.yaml", b"abc", terminate=False)
    server.close()
    assert os.listdir(area / "root") == [] and server.sessions == {}


# ---------------------------------------------------------------------------- retransmission
def test_repeated_request_gets_same_reply_without_acting_twice(server, area, written):
    create = request(Opcode.CREATE_FILE, b"m.yaml", seq=10)
    first = server.handle(create, GCS)
    assert server.handle(create, GCS) == first and len(server.sessions) == 1  # no second session
    session = FtpPayload.unpack(first).session
    write = request(Opcode.WRITE_FILE, b"abc", seq=11, session=session)
    assert server.handle(write, GCS) == server.handle(write, GCS)
    term = request(Opcode.TERMINATE_SESSION, seq=12, session=session)
    ack = server.handle(term, GCS)
    assert FtpPayload.unpack(ack).opcode == Opcode.ACK
    assert server.handle(term, GCS) == ack  # not InvalidSession: the ACK was lost, say
    assert written == [area / "root" / "m.yaml"] and server.stats.files_written == 1
    assert server.stats.retransmitted == 3
    # the same request from another sender is that sender's own, not a repeat
    assert nak(FtpPayload.unpack(server.handle(term, OTHER))) == (ErrorCode.INVALID_SESSION, None)


def test_same_sequence_different_request_is_new(server, area):
    """MAVSDK restarts at seq 0 for every operation: two CRC requests may share it."""
    (area / "root" / "a").write_bytes(b"a")
    (area / "root" / "b").write_bytes(b"b")
    ra = FtpPayload.unpack(server.handle(request(Opcode.CALC_FILE_CRC32, b"a\0", seq=0), GCS))
    rb = FtpPayload.unpack(server.handle(request(Opcode.CALC_FILE_CRC32, b"b\0", seq=0), GCS))
    assert struct.unpack("<I", ra.body) == (crc32(b"a"),) and struct.unpack("<I", rb.body) == (crc32(b"b"),)


# ---------------------------------------------------------------------------- reading
def test_open_read_burst_terminate(server, area):
    (area / "root" / "m.yaml").write_bytes(MISSION)
    c = Client(server)
    r = c(Opcode.OPEN_FILE_RO, b"/m.yaml")
    assert r.opcode == Opcode.ACK and struct.unpack("<I", r.body) == (len(MISSION),)
    c.session = r.session
    r = c(Opcode.READ_FILE, offset=0, size=80)
    assert r.body == MISSION[:80] and r.offset == 0  # the requested size is honoured
    r = c(Opcode.READ_FILE, offset=10, size=0)
    assert r.body == MISSION[10 : 10 + MAX_DATA]
    got, ofs = b"", 0
    while True:
        r = c(Opcode.BURST_READ_FILE, offset=ofs, size=MAX_DATA)
        if r.opcode == Opcode.NAK:
            assert nak(r) == (ErrorCode.EOF, None)
            break
        assert r.burst_complete == 1 and r.offset == ofs and r.req_opcode == Opcode.BURST_READ_FILE
        got, ofs = got + r.body, ofs + len(r.body)
    assert got == MISSION
    assert nak(c(Opcode.READ_FILE, offset=len(MISSION))) == (ErrorCode.EOF, None)
    assert c(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert nak(c(Opcode.READ_FILE, offset=0)) == (ErrorCode.INVALID_SESSION, None)


def test_open_ro_errors_and_read_session_limit(server, area):
    (area / "root" / "m.yaml").write_bytes(b"m")
    (area / "root" / "d").mkdir()
    c = Client(server)
    assert nak(c(Opcode.OPEN_FILE_RO, b"missing")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.OPEN_FILE_RO, b"d")) == (ErrorCode.FAIL_ERRNO, errno.EISDIR)
    sessions = {c(Opcode.OPEN_FILE_RO, b"m.yaml").session for _ in range(2)}
    assert len(sessions) == 2
    assert nak(c(Opcode.OPEN_FILE_RO, b"m.yaml")) == (ErrorCode.NO_SESSIONS_AVAILABLE, None)
    assert c(Opcode.CREATE_FILE, b"w").opcode == Opcode.ACK  # uploads have their own limit


def test_list_directory(server, area):
    root = area / "root"
    (root / "b.yaml").write_bytes(b"12345")
    (root / "a.yaml").write_bytes(b"")
    (root / "sub").mkdir()
    c = Client(server)
    for path in (b"", b"/", b"/\0", b"."):
        r = c(Opcode.LIST_DIRECTORY, path)
        assert r.opcode == Opcode.ACK and r.body == b"Fa.yaml\t0\0Fb.yaml\t5\0Dsub\0", path
    r = c(Opcode.LIST_DIRECTORY, b"/", offset=2)
    assert r.body == b"Dsub\0" and r.offset == 2
    assert nak(c(Opcode.LIST_DIRECTORY, b"/", offset=3)) == (ErrorCode.EOF, None)
    assert nak(c(Opcode.LIST_DIRECTORY, b"sub")) == (ErrorCode.EOF, None)  # empty: EOF at once
    assert nak(c(Opcode.LIST_DIRECTORY, b"nope")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.LIST_DIRECTORY, b"b.yaml")) == (ErrorCode.FAIL_ERRNO, errno.ENOTDIR)


def test_list_directory_pages_long_listings(server, area):
    names = {f"mission_{i:03d}_with_a_long_name.yaml" for i in range(40)}
    for name in names:
        (area / "root" / name).write_bytes(b"x")
    c = Client(server)
    seen, offset = [], 0
    while True:
        r = c(Opcode.LIST_DIRECTORY, b"/", offset=offset)
        if r.opcode == Opcode.NAK:
            assert nak(r) == (ErrorCode.EOF, None)
            break
        assert len(r.body) <= MAX_DATA
        entries = [e for e in r.body.split(b"\0") if e]
        seen += [e[1:].split(b"\t")[0].decode() for e in entries]
        offset += len(entries)
    assert sorted(seen) == sorted(names) and len(seen) == 40


# ---------------------------------------------------------------------------- file system ops
def test_remove_file(server, area):
    root = area / "root"
    (root / "m.yaml").write_bytes(b"m")
    (root / "d").mkdir()
    c = Client(server)
    assert c(Opcode.REMOVE_FILE, b"/m.yaml").opcode == Opcode.ACK and not (root / "m.yaml").exists()
    assert nak(c(Opcode.REMOVE_FILE, b"m.yaml")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.REMOVE_FILE, b"d")) == (ErrorCode.FAIL_ERRNO, errno.EISDIR)


def test_directories(server, area):
    root = area / "root"
    c = Client(server)
    assert c(Opcode.CREATE_DIRECTORY, b"d").opcode == Opcode.ACK and (root / "d").is_dir()
    assert nak(c(Opcode.CREATE_DIRECTORY, b"d")) == (ErrorCode.FILE_EXISTS, None)
    assert nak(c(Opcode.CREATE_DIRECTORY, b"x/y")) == (ErrorCode.FILE_NOT_FOUND, None)
    (root / "d" / "f").write_bytes(b"f")
    assert nak(c(Opcode.REMOVE_DIRECTORY, b"d")) == (ErrorCode.FAIL_ERRNO, errno.ENOTEMPTY)
    (root / "d" / "f").unlink()
    assert c(Opcode.REMOVE_DIRECTORY, b"d").opcode == Opcode.ACK and not (root / "d").exists()
    assert nak(c(Opcode.REMOVE_DIRECTORY, b"d")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.REMOVE_DIRECTORY, b"/")) == (ErrorCode.FILE_PROTECTED, None)
    assert root.is_dir()


def test_rename(server, area, written):
    root = area / "root"
    (root / "a.yaml").write_bytes(b"a")
    c = Client(server)
    assert c(Opcode.RENAME, b"a.yaml\0b.yaml").opcode == Opcode.ACK  # pymavlink: no final NUL
    assert c(Opcode.RENAME, b"/b.yaml\0/c.yaml\0").opcode == Opcode.ACK  # MAVSDK: both NULs
    assert files_in(root) == ["c.yaml"] and written == [root / "b.yaml", root / "c.yaml"]
    assert nak(c(Opcode.RENAME, b"c.yaml")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)
    assert nak(c(Opcode.RENAME, b"c.yaml\0")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)
    assert nak(c(Opcode.RENAME, b"zz\0y")) == (ErrorCode.FILE_NOT_FOUND, None)


def test_truncate(area, written):
    server = FtpServer(area / "root", max_file_bytes=100, on_file_written=written.append)
    path = area / "root" / "m.yaml"
    path.write_bytes(b"0123456789")
    c = Client(server)
    assert c(Opcode.TRUNCATE_FILE, b"m.yaml", offset=4).opcode == Opcode.ACK
    assert path.read_bytes() == b"0123" and written == [path]
    assert nak(c(Opcode.TRUNCATE_FILE, b"m.yaml", offset=101)) == (ErrorCode.FAIL_ERRNO, errno.EFBIG)
    assert nak(c(Opcode.TRUNCATE_FILE, b"missing", offset=1)) == (ErrorCode.FILE_NOT_FOUND, None)


def test_crc(server, area):
    (area / "root" / "m.yaml").write_bytes(MISSION * 100)  # several read chunks
    c = Client(server)
    r = c(Opcode.CALC_FILE_CRC32, b"/m.yaml")
    assert (
        r.opcode == Opcode.ACK and r.size == 4 and struct.unpack("<I", r.body) == (_crc32part(MISSION * 100),)
    )
    assert nak(c(Opcode.CALC_FILE_CRC32, b"missing")) == (ErrorCode.FILE_NOT_FOUND, None)
    assert nak(c(Opcode.CALC_FILE_CRC32, b"/")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL)


def test_on_file_written_errors_do_not_break_the_server(area):
    def explode(path):
        raise RuntimeError("intake failed")

    server = FtpServer(area / "root", on_file_written=explode)
    assert Client(server).put("m.yaml", b"m").opcode == Opcode.ACK
    assert server.stats.internal_errors == 0


# ---------------------------------------------------------------------------- fuzz
_NAMES = [
    b"",
    b"/",
    b"m.yaml",
    b"/m.yaml",
    b"../x",
    b"..",
    b"/../outside/x",
    b"sub",
    b"sub/m.yaml",
    b"\0",
    b"a\0b",
    b"\xff",
    b"./.",
    TEMP_PREFIX.encode() + b"x",
    b"//",
    b"x" * 239,
]


def _structured(rng: random.Random) -> bytes:
    opcode = rng.choice([rng.randrange(0, 20), rng.randrange(256)])
    data = (
        rng.choice(_NAMES)
        if rng.random() < 0.6
        else bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
    )
    if opcode == Opcode.RENAME and rng.random() < 0.5:
        data = rng.choice(_NAMES) + b"\0" + rng.choice(_NAMES)
    size = rng.choice([min(len(data), 255), rng.randrange(256)])
    offset = rng.choice([0, rng.randrange(2000), rng.randrange(2**32)])
    payload = FtpPayload(rng.randrange(65536), rng.randrange(4), opcode, 0, 0, 0, offset, data[:239]).pack()
    payload = bytearray(payload)
    payload[4] = size  # may exceed data or 239
    return bytes(payload[: rng.choice([PAYLOAD_LEN, rng.randrange(PAYLOAD_LEN + 1)])])


def test_fuzz_never_raises_never_escapes(area):
    clock = FakeClock()
    server = FtpServer(area / "root", max_file_bytes=4096, max_write_sessions=2, clock=clock)
    (area / "root" / "m.yaml").write_bytes(MISSION)
    rng = random.Random(20240611)
    senders = [(1, 1), (245, 190), (246, 190), (0, 0), (255, 255)]
    for i in range(12000):
        if i % 3 == 0:  # fully random bytes, any length
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 270)))
        else:
            payload = _structured(rng)
        sender = rng.choice(senders)
        reply = server.handle(payload, sender)
        if rng.random() < 0.1:  # and a repeat, as a retransmission
            assert server.handle(payload, sender) == reply
        if reply is not None:
            assert len(reply) == PAYLOAD_LEN
            r = FtpPayload.unpack(reply)
            assert r.opcode in (Opcode.ACK, Opcode.NAK) and r.size <= MAX_DATA
            if r.opcode == Opcode.NAK:
                ErrorCode(r.body[0])  # a protocol error code, always
        if rng.random() < 0.01:
            clock.t += rng.choice([1.0, 11.0])
            server.service()
    assert server.stats.internal_errors == 0
    assert server.stats.requests > 5000
    assert os.listdir(area / "outside") == []
    for path in (area / "root").rglob("*"):
        assert path.resolve().is_relative_to((area / "root").resolve())
        if path.is_file():
            assert path.stat().st_size <= max(4096, len(MISSION))
    server.close()
    assert not [p for p in (area / "root").rglob(TEMP_PREFIX + "*")]


def test_fuzz_stateful_sessions(area):
    """Random but session-aware traffic, so writes, reads and commits are reached often."""
    clock = FakeClock()
    server = FtpServer(area / "root", max_file_bytes=3000, max_write_sessions=2, clock=clock)
    (area / "root" / "m.yaml").write_bytes(MISSION)
    rng = random.Random(99)
    senders = [(245, 190), (246, 190), (1, 1)]
    sessions = {s: [] for s in senders}
    seqs = {s: 0 for s in senders}
    ops = [
        Opcode.CREATE_FILE,
        Opcode.OPEN_FILE_WO,
        Opcode.OPEN_FILE_RO,
        Opcode.WRITE_FILE,
        Opcode.WRITE_FILE,
        Opcode.WRITE_FILE,
        Opcode.READ_FILE,
        Opcode.BURST_READ_FILE,
        Opcode.TERMINATE_SESSION,
        Opcode.RESET_SESSIONS,
        Opcode.CALC_FILE_CRC32,
        Opcode.LIST_DIRECTORY,
        Opcode.TRUNCATE_FILE,
    ]
    acks = 0
    for _ in range(6000):
        sender = rng.choice(senders)
        opcode = rng.choice(ops)
        session = (
            rng.choice(sessions[sender] + [rng.randrange(256)]) if sessions[sender] else rng.randrange(4)
        )
        if opcode in (Opcode.WRITE_FILE,):
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(MAX_DATA + 1)))
        else:
            data = rng.choice(_NAMES[:9])
        offset = rng.choice([0, rng.randrange(3200), rng.randrange(2**32), 2**32 - 1])
        payload = bytearray(FtpPayload(seqs[sender], session, opcode, 0, 0, 0, offset, data).pack())
        payload[4] = rng.choice([len(data)] * 4 + [rng.randrange(256)])
        seqs[sender] = (seqs[sender] + rng.choice([1, 1, 1, 0])) & 0xFFFF
        reply = server.handle(bytes(payload), sender)
        assert reply is not None
        r = FtpPayload.unpack(reply)
        if r.opcode == Opcode.ACK:
            acks += 1
            if opcode in (Opcode.CREATE_FILE, Opcode.OPEN_FILE_WO, Opcode.OPEN_FILE_RO):
                sessions[sender].append(r.session)
        if rng.random() < 0.005:
            clock.t += 11.0
        for path in (area / "root").rglob("*"):
            if path.is_file() and not path.name.startswith(TEMP_PREFIX):
                assert path.stat().st_size <= max(3000, len(MISSION))
    assert server.stats.internal_errors == 0
    assert acks > 500 and server.stats.files_written > 5, (acks, server.stats)
    server.close()
    assert os.listdir(area / "outside") == []
    assert not [p for p in (area / "root").rglob(TEMP_PREFIX + "*")]


# ---------------------------------------------------------------------------- bounds
def test_entry_bound_refuses_new_files_and_directories(area):
    """root holds at most max_entries files and directories, every level together: a client
    cannot fill the disk with small files. Replacing a file is not a new entry."""
    server = FtpServer(area / "root", max_entries=3, clock=FakeClock())
    client = Client(server)
    assert client.put("a.yaml", b"a").opcode == Opcode.ACK
    assert client(Opcode.CREATE_DIRECTORY, b"sub").opcode == Opcode.ACK
    assert client.put("sub/b.yaml", b"b").opcode == Opcode.ACK
    assert nak(client(Opcode.CREATE_FILE, b"c.yaml")) == (ErrorCode.FAIL_ERRNO, errno.ENOSPC)
    assert nak(client(Opcode.OPEN_FILE_WO, b"sub/c.yaml")) == (ErrorCode.FAIL_ERRNO, errno.ENOSPC)
    assert nak(client(Opcode.CREATE_DIRECTORY, b"other")) == (ErrorCode.FAIL_ERRNO, errno.ENOSPC)
    assert client.put("a.yaml", b"again").opcode == Opcode.ACK  # replaces: allowed
    assert (area / "root" / "a.yaml").read_bytes() == b"again"
    assert client(Opcode.REMOVE_FILE, b"sub/b.yaml").opcode == Opcode.ACK
    assert client.put("c.yaml", b"c").opcode == Opcode.ACK  # room again
    assert files_in(area / "root") == ["a.yaml", "c.yaml", "sub"]


def test_entry_bound_is_checked_again_when_an_upload_commits(area):
    """Two uploads of new names may both open with one place left; only the first commits."""
    server = FtpServer(area / "root", max_entries=1, max_write_sessions=2, clock=FakeClock())
    first, second = Client(server, GCS), Client(server, OTHER)
    assert first.put("a.yaml", b"a", terminate=False).opcode == Opcode.ACK
    assert second.put("b.yaml", b"b", terminate=False).opcode == Opcode.ACK
    assert first(Opcode.TERMINATE_SESSION).opcode == Opcode.ACK
    assert nak(second(Opcode.TERMINATE_SESSION)) == (ErrorCode.FAIL_ERRNO, errno.ENOSPC)
    assert files_in(area / "root") == ["a.yaml"]  # and no temp file left


def test_only_regular_files_are_opened(area):
    """A FIFO in root (put there by other means) would block open() for ever, and with it the
    ground link's reader; it is refused like any non-file."""
    server = FtpServer(area / "root", clock=FakeClock())
    os.mkfifo(area / "root" / "pipe.yaml")
    client = Client(server)
    for opcode in (Opcode.OPEN_FILE_RO, Opcode.CALC_FILE_CRC32, Opcode.TRUNCATE_FILE, Opcode.OPEN_FILE_WO):
        assert nak(client(opcode, b"pipe.yaml")) == (ErrorCode.FAIL_ERRNO, errno.EINVAL), opcode
    assert server.sessions == {}
    assert files_in(area / "root") == ["pipe.yaml"]
