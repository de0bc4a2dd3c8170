"""Property-based fuzz of the MAVLink FTP server (pure protocol, no sockets), with hypothesis.

Two properties, both derandomized (no random seed: hypothesis' own choices are the same on
every run; it also draws constants it finds in the project's loaded modules, so the examples
shift when the code, or the set of test modules run together, changes — a failure prints its
shortest request sequence, which reproduces it by hand):

* any sequence of payloads — random bytes of any length, well-formed requests with any opcode,
  session, size and offset, mutated and truncated ones, from several senders, with time passing —
  never makes the server raise or answer something that is not a reply, never touches anything
  outside its root (a symlink inside root points out of it), never stores a file over the size
  bound or more entries than its bound, never holds more sessions than allowed, and leaves no
  temporary file once closed;
* uploads are atomic: a model of each upload (bytes written, holes, refused writes) says when
  TerminateSession may ACK (a complete upload, no write refused), and the file on disk is the
  uploaded bytes after an ACK and unchanged after a NAK, whatever junk another sender interleaves.

Complements the seeded random fuzz in test_ftp_server.py: hypothesis shrinks a failure to its
shortest request sequence.
"""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import Bundle, RuleBasedStateMachine, initialize, invariant, rule

from companion.mavlink.ftp import (
    MAX_DATA,
    MAX_READ_SESSIONS,
    PAYLOAD_LEN,
    TEMP_PREFIX,
    ErrorCode,
    FtpPayload,
    FtpServer,
    Opcode,
)

MAX_FILE = 1000  # small, so size limits are reached in a few writes
MAX_ENTRIES = 12
MAX_WRITE_SESSIONS = 2
SECRET = b"outside root: never read, written or removed"
SENDERS = [(245, 190), (246, 190), (1, 1)]

FUZZ = settings(
    derandomize=True,
    database=None,
    deadline=None,
    max_examples=400,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Area:
    """A fresh directory per example: root/ (the server's), outside/ beside it holding a file
    that must stay untouched, and inside root a symlink pointing out, a subdirectory and a file."""

    def __init__(self) -> None:
        self.base = Path(tempfile.mkdtemp(prefix="ftp-fuzz-"))
        self.root = self.base / "root"
        self.outside = self.base / "outside"
        self.outside.mkdir()
        (self.outside / "secret").write_bytes(SECRET)
        self.root.mkdir()
        (self.root / "sub").mkdir()
        (self.root / "m.yaml").write_bytes(b"name: m\n")
        (self.root / "out").symlink_to(self.outside, target_is_directory=True)
        (self.root / "out.yaml").symlink_to(self.outside / "secret")

    def cleanup(self) -> None:
        shutil.rmtree(self.base, ignore_errors=True)

    def tree(self) -> list[Path]:
        """Everything under root, symlinks not followed (the planted one leads outside)."""
        found = []
        for folder, dirs, files in os.walk(self.root):
            found += [Path(folder) / n for n in dirs + files]
        return found

    def temp_files(self) -> list[Path]:
        return [p for p in self.tree() if p.name.startswith(TEMP_PREFIX)]

    def entries(self) -> list[Path]:
        """Files and directories under root but the temp files of uploads in progress."""
        return [p for p in self.tree() if not p.name.startswith(TEMP_PREFIX)]

    def check_untouched(self) -> None:
        assert sorted(os.listdir(self.base)) == ["outside", "root"]
        assert os.listdir(self.outside) == ["secret"]
        assert (self.outside / "secret").read_bytes() == SECRET


# ------------------------------------------------------------------------------- payloads
NAMES = [
    b"",
    b"/",
    b".",
    b"m.yaml",
    b"/m.yaml",
    b"./m.yaml",
    b"new.yaml",
    b"sub",
    b"sub/",
    b"sub/a.yaml",
    b"sub/deeper/x",
    b"..",
    b"../outside/secret",
    b"/../outside/x",
    b"sub/../../outside/secret",
    b"out",
    b"out/secret",
    b"out/new",
    b"out.yaml",
    b"\0",
    b"a\0b",
    b"\xff\xfe",
    b"m.yaml\0",
    TEMP_PREFIX.encode() + b"x",
    b"sub/" + TEMP_PREFIX.encode(),
    b"//",
    b"x" * 239,
    b"d" * 100 + b"/y",
]
OFFSETS = [
    0,
    1,
    MAX_DATA - 1,
    MAX_DATA,
    MAX_DATA + 1,
    MAX_FILE - 1,
    MAX_FILE,
    MAX_FILE + 1,
    2**31 - 1,
    2**31,
    2**32 - 1,
]

#: Requests that move state (create, write, terminate) weigh more, so uploads get committed.
LIKELY = [
    Opcode.CREATE_FILE,
    Opcode.OPEN_FILE_WO,
    Opcode.WRITE_FILE,
    Opcode.WRITE_FILE,
    Opcode.WRITE_FILE,
    Opcode.TERMINATE_SESSION,
    Opcode.TERMINATE_SESSION,
    Opcode.OPEN_FILE_RO,
    Opcode.READ_FILE,
    Opcode.BURST_READ_FILE,
]
opcodes = st.one_of(st.sampled_from(LIKELY), st.sampled_from(list(Opcode)), st.integers(0, 255))
VALID_NAMES = [b"new.yaml", b"/sub/a.yaml", b"m.yaml", b"sub"]
names = st.one_of(st.sampled_from(VALID_NAMES), st.sampled_from(NAMES), st.binary(max_size=MAX_DATA))
data = st.one_of(
    names,
    names,
    st.tuples(st.sampled_from(NAMES), st.sampled_from(NAMES)).map(lambda ab: ab[0] + b"\0" + ab[1]),  # Rename
    st.binary(min_size=MAX_DATA - 3, max_size=MAX_DATA),
)


@st.composite
def requests(draw) -> bytes:
    """A well-formed header with any field values; size may disagree with the data."""
    body = draw(data)
    raw = bytearray(
        FtpPayload(
            draw(st.integers(0, 0xFFFF)),
            draw(st.one_of(st.integers(0, 2), st.integers(0, 255))),
            draw(opcodes),
            0,
            draw(st.integers(0, 255)),
            draw(st.integers(0, 1)),
            draw(st.one_of(st.sampled_from(OFFSETS), st.integers(0, 2**32 - 1))),
            body[:MAX_DATA],
        ).pack()
    )
    raw[4] = draw(
        st.one_of(st.just(min(len(body), 255)), st.just(min(len(body), 255)), st.integers(0, 255))
    )  # size, sometimes not the data's
    if draw(st.integers(0, 3)) == 0:  # cut (MAVLink 2 trims trailing zeros; or just broken)
        return bytes(raw[: draw(st.integers(0, PAYLOAD_LEN))])
    return bytes(raw)


@st.composite
def mutated(draw) -> bytes:
    """A request with a few bytes overwritten (header ones most often), sometimes longer than
    any FILE_TRANSFER_PROTOCOL payload."""
    raw = bytearray(draw(requests()).ljust(PAYLOAD_LEN, b"\0"))
    for _ in range(draw(st.integers(1, 4))):
        where = draw(st.one_of(st.integers(0, 11), st.integers(0, PAYLOAD_LEN - 1)))
        raw[where] = draw(st.integers(0, 255))
    if draw(st.integers(0, 3)) == 0:
        raw += draw(st.binary(min_size=1, max_size=20))
    return bytes(raw)


payloads = st.one_of(requests(), requests(), mutated(), st.binary(max_size=300))
steps = st.one_of(
    st.tuples(st.just("request"), st.sampled_from(SENDERS), payloads),
    st.tuples(st.just("tick"), st.sampled_from([0.5, 4.0, 11.0]), st.none()),  # 11 s: sessions expire
    st.tuples(st.just("repeat"), st.none(), st.none()),
)  # the last request again (a retransmission)


def _check_reply(request: bytes, reply: bytes | None) -> None:
    if reply is None:
        return
    assert len(reply) == PAYLOAD_LEN
    r, q = FtpPayload.unpack(reply), FtpPayload.unpack(request)
    assert r.opcode in (Opcode.ACK, Opcode.NAK)
    assert r.size <= MAX_DATA
    assert r.seq_number == (q.seq_number + 1) & 0xFFFF and r.req_opcode == q.opcode
    if r.opcode == Opcode.NAK:
        ErrorCode(r.body[0])  # always a protocol error code


def _check_server(server: FtpServer, area: Area) -> None:
    assert server.stats.internal_errors == 0
    writing = [s for s in server.sessions.values() if s.writing]
    assert len(writing) <= MAX_WRITE_SESSIONS
    assert len(server.sessions) - len(writing) <= MAX_READ_SESSIONS
    assert len(area.temp_files()) == len(writing)  # one temp file per upload, none left behind
    area.check_untouched()
    assert len(area.entries()) <= MAX_ENTRIES + 4  # + the four the test planted
    for path in area.tree():
        if path.is_file() and not path.is_symlink():
            assert path.stat().st_size <= MAX_FILE, path


@FUZZ
@given(st.lists(steps, min_size=10, max_size=80))
def test_any_request_sequence_is_answered_and_stays_confined(sequence) -> None:
    area = Area()
    clock = FakeClock()
    server = FtpServer(
        area.root,
        max_file_bytes=MAX_FILE,
        max_write_sessions=MAX_WRITE_SESSIONS,
        max_entries=MAX_ENTRIES,
        clock=clock,
    )
    try:
        last: tuple[tuple[int, int], bytes] | None = None
        for kind, arg, payload in sequence:
            if kind == "tick":
                clock.t += arg
                server.service()
                continue
            if kind == "repeat":
                if last is None:
                    continue
                arg, payload = last
            reply = server.handle(payload, arg)
            _check_reply(payload, reply)
            _check_server(server, area)
            last = (arg, payload)
        server.close()
        assert area.temp_files() == []
        area.check_untouched()
    finally:
        area.cleanup()


# ------------------------------------------------------------------------------- uploads
OWNER = (245, 190)
JUNK_SENDER = (250, 190)
TARGETS = ["a.yaml", "b.yaml", "sub/c.yaml"]
#: Names the junk sender may use: never the model's targets, so junk cannot alter what the
#: model predicts (it can still take sessions, fill the folder and send any opcode).
JUNK_NAMES = [b"j.yaml", b"sub", b"sub/j", b"..", b"/", b"out/x", b"\xff"]


class Upload:
    """The model of one upload in progress."""

    def __init__(self, target: str, session: int, content: bytes) -> None:
        self.target, self.session = target, session
        self.content = bytearray(content)
        self.written = [True] * len(content)  # OpenFileWO starts from the file as it is
        self.refused = False

    def write(self, offset: int, chunk: bytes) -> None:
        end = offset + len(chunk)
        if end > len(self.content):
            self.content.extend(b"\0" * (end - len(self.content)))
            self.written.extend([False] * (end - len(self.written)))
        self.content[offset:end] = chunk
        self.written[offset:end] = [True] * len(chunk)

    @property
    def complete(self) -> bool:
        return not self.refused and all(self.written)


class UploadMachine(RuleBasedStateMachine):
    """One owner uploads (create / open-for-write, writes in any order, overlapping, past the
    size limit, terminate, reset) while a junk sender sends anything; see module docstring."""

    sessions = Bundle("sessions")

    @initialize()
    def setup(self) -> None:
        self.area = Area()
        self.clock = FakeClock()
        self.server = FtpServer(
            self.area.root,
            max_file_bytes=MAX_FILE,
            max_write_sessions=MAX_WRITE_SESSIONS,
            max_entries=MAX_ENTRIES,
            clock=self.clock,
        )
        self.seq = 0
        self.uploads: dict[int, Upload] = {}
        self.activity: dict[int, float] = {}  # session -> last request on it (the server's clock)
        self.disk: dict[str, bytes | None] = {t: self._read(t) for t in TARGETS}

    def teardown(self) -> None:
        if hasattr(self, "server"):
            self.server.close()
            assert self.area.temp_files() == []
            self.area.cleanup()

    def _read(self, target: str) -> bytes | None:
        path = self.area.root / target
        return path.read_bytes() if path.is_file() else None

    def _expire(self) -> None:
        """What the server does on every request: uploads idle longer than the timeout go."""
        for session, last in list(self.activity.items()):
            if self.clock.t - last > self.server.session_timeout_s:
                self.uploads.pop(session, None)
                del self.activity[session]

    def _send(self, opcode: int, body: bytes = b"", session: int = 0, offset: int = 0) -> FtpPayload:
        self._expire()
        if opcode in (Opcode.WRITE_FILE, Opcode.TERMINATE_SESSION) and session in self.uploads:
            self.activity[session] = self.clock.t  # requests on a session keep it alive
        self.seq = (self.seq + 1) & 0xFFFF
        request = FtpPayload(self.seq, session, opcode, len(body), 0, 0, offset, body).pack()
        reply = self.server.handle(request, OWNER)
        assert reply is not None
        return FtpPayload.unpack(reply)

    @rule(target=sessions, name=st.sampled_from(TARGETS), keep=st.booleans())
    def open_for_writing(self, name: str, keep: bool):
        opcode = Opcode.OPEN_FILE_WO if keep else Opcode.CREATE_FILE
        r = self._send(opcode, name.encode())
        if r.opcode != Opcode.ACK:
            # refused: no session left, the folder full, or a name taken by a directory
            return -1
        assert r.session not in self.uploads
        existing = self.disk[name] if keep and self.disk[name] is not None else b""
        assert struct.unpack("<I", r.body[:4])[0] == len(existing)
        self.uploads[r.session] = Upload(name, r.session, existing)
        self.activity[r.session] = self.clock.t
        return r.session

    @rule(
        session=sessions,
        offset=st.one_of(st.integers(0, MAX_FILE + 50), st.sampled_from(OFFSETS)),
        chunk=st.binary(max_size=MAX_DATA),
    )
    def write(self, session: int, offset: int, chunk: bytes) -> None:
        r = self._send(Opcode.WRITE_FILE, chunk, session, offset)
        upload = self.uploads.get(session)
        if upload is None:
            assert r.opcode == Opcode.NAK  # closed, expired or never opened
            return
        if offset + len(chunk) > MAX_FILE:
            assert r.opcode == Opcode.NAK and r.body[0] == ErrorCode.FAIL_ERRNO
            upload.refused = True
            return
        if r.opcode == Opcode.ACK:
            upload.write(offset, chunk)
        else:
            upload.refused = True  # e.g. too fragmented: the upload can no longer commit

    @rule(session=sessions)
    def terminate(self, session: int) -> None:
        r = self._send(Opcode.TERMINATE_SESSION, session=session)
        upload = self.uploads.pop(session, None)
        self.activity.pop(session, None)
        if upload is None:
            assert r.opcode == Opcode.NAK
            return
        if r.opcode == Opcode.ACK:
            assert upload.complete, "a partial or refused upload was committed"
            self.disk[upload.target] = bytes(upload.content)
        else:
            # a complete upload may still be refused (the folder full); an incomplete one must be
            assert not upload.complete or r.body[0] == ErrorCode.FAIL_ERRNO

    @rule(session=sessions, chunk=st.binary(min_size=1, max_size=MAX_DATA))
    def write_next(self, session: int, chunk: bytes) -> None:
        """The next chunk after the furthest byte written: how clients upload."""
        upload = self.uploads.get(session)
        self.write(session, len(upload.content) if upload is not None else 0, chunk)

    @rule(what=st.sampled_from(["reset", 1.0, 4.0, 11.0]))
    def interrupt(self, what) -> None:
        if what == "reset":  # the owner's own sessions end, nothing is committed
            assert self._send(Opcode.RESET_SESSIONS).opcode == Opcode.ACK
            self.uploads.clear()
            self.activity.clear()
            return
        self.clock.t += what
        self.server.service()
        self._expire()

    @rule(
        opcode=opcodes,
        session=st.integers(0, 3),
        offset=st.sampled_from(OFFSETS),
        body=st.one_of(st.sampled_from(JUNK_NAMES), st.binary(max_size=MAX_DATA)),
    )
    def junk(self, opcode: int, session: int, offset: int, body: bytes) -> None:
        self._expire()
        request = FtpPayload(self.seq, session, opcode, len(body), 0, 0, offset, body).pack()
        _check_reply(request, self.server.handle(request, JUNK_SENDER))

    @rule(payload=st.binary(max_size=300))
    def noise(self, payload: bytes) -> None:
        self._expire()
        _check_reply(payload, self.server.handle(payload, JUNK_SENDER))

    @invariant()
    def disk_matches_the_model(self) -> None:
        if not hasattr(self, "server"):
            return
        for target in TARGETS:
            assert self._read(target) == self.disk[target], target
        _check_server(self.server, self.area)


UploadMachine.TestCase.settings = settings(FUZZ, max_examples=150, stateful_step_count=50)
test_uploads_are_atomic_under_junk = UploadMachine.TestCase
