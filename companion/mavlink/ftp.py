"""A MAVLink FTP server (FILE_TRANSFER_PROTOCOL, message 110) confined to one directory.

https://mavlink.io/en/services/ftp.html. :class:`FtpServer` is the pure protocol: it takes a
request's 251-byte payload and the sender's (system, component) and returns the reply payload
(or ``None``); no sockets, no threads. :class:`FtpEndpoint` glues it to a
:class:`~companion.mavlink.connection.MavConnection` (the daemon's ``gcs`` link, the tests).

Wire format and behaviours follow PX4's ``src/modules/mavlink/mavlink_ftp.{h,cpp}``
(``MavlinkFTP``), which pymavlink's ``mavftp`` client and MAVSDK's ftp plugin both talk to:

* the payload header ``PayloadHeader`` (seq_number u16, session u8, opcode u8, size u8,
  req_opcode u8, burst_complete u8, padding u8, offset u32, data[239]), little endian;
* a reply is the request with ``seq_number + 1``, ``opcode`` ACK/NAK, ``req_opcode`` the
  request's opcode, the request's session and offset echoed (pymavlink's put maps a WriteFile
  ACK back to its block by the echoed offset); a NAK carries the error code in ``data[0]``
  and, for FailErrno, errno in ``data[1]``; PX4 turns EEXIST into FileExists and ENOENT into
  FileNotFound (``_process_request``), so does this server;
* ``size > 239`` is InvalidDataSize before anything else (``_process_request``);
* a request repeating the sender's last one gets the last reply again without acting twice
  (PX4 ``_process_request``: "if this is a resent request, resend the last response");
* an idle session is closed after ``session_timeout_s`` (PX4 ``send()``: 10 s).

Deliberate differences from PX4, all for a daemon that stores missions for several ground
stations:

* every path is confined to ``root``: ``/x.yaml``, ``x.yaml`` and ``./x.yaml`` all name
  ``root/x.yaml`` (pymavlink sends the name as given, MAVSDK sends ``remote_dir/filename``,
  PX4 prepends its root to whatever arrives); ``..``, NUL inside a name, undecodable bytes
  and anything that resolves (symlinks included) outside ``root`` are refused;
* an upload is written to a hidden temporary file beside its target and renamed into place
  only when its session is terminated cleanly (every byte from 0 to the end written, no
  write refused, writing still allowed); a session that times out, is reset, or had a write
  refused leaves nothing behind — PX4 writes in place, so a dropped link leaves half a file;
* sessions belong to their sender: another sender's Write/Read/Terminate on them is
  InvalidSession, and ResetSessions closes only the sender's own (PX4 closes all, which
  would let one ground station's ``mavftp`` start-up reset kill another's upload). It also
  matters because pymavlink 2.4.50 sends its first WriteFiles to session 0 before the
  CreateFile ACK: a refused second uploader's writes must not land in the first one's file;
* session ids are the lowest free, so the usual one is 0: MAVSDK never reads the id from the
  ACK and always uses 0 (PX4 has a single session), nor does pymavlink's early writes;
* replies are retransmitted only for a byte-identical request (same header and data), not
  merely the same sequence number: MAVSDK restarts its sequence at 0 for every operation,
  so two consecutive CRC requests for different files both carry seq 0;
* BurstReadFile answers one packet per request with ``burst_complete`` set (handle() has
  one reply); both clients then ask for the next burst from the following offset;
* ListDirectory answers EOF whenever nothing is left, also at offset 0 of an empty
  directory (an empty ACK there makes pymavlink ask again forever).

Everything a client can make is bounded, so no sequence of requests fills the companion's
disk or memory: a file holds at most ``max_file_bytes`` (writes beyond, TruncateFile beyond and
OpenFileWO of a larger file are FailErrno EFBIG); ``root`` holds at most ``max_entries`` files
and directories, all levels together (CreateFile / OpenFileWO of a new name and
CreateDirectory beyond it are FailErrno ENOSPC, checked again when an upload commits), so at
most ``max_entries * max_file_bytes`` bytes; ``max_write_sessions`` uploads and
``MAX_READ_SESSIONS`` downloads at once, each closed after ``session_timeout_s`` idle;
``MAX_WRITE_RANGES`` disjoint pieces per upload; the last reply of ``REPLY_CACHE_SENDERS``
senders. Only regular files are opened, read or truncated: a FIFO or device node inside
``root`` (put there by other means) would block the server in open() or read for ever.
"""

from __future__ import annotations

import errno as errno_codes
import logging
import os
import struct
import tempfile
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from .ftp_protocol import HEADER_LEN, MAX_DATA, PAYLOAD_LEN, ErrorCode, FtpPayload, Opcode, crc32

log = logging.getLogger("companion.mavlink.ftp")

Sender = tuple[int, int]  # (system id, component id) of the requester

MAX_READ_SESSIONS = 2  # downloads are rare on a companion; uploads are limited by the caller
TEMP_PREFIX = ".ftp-upload-"  # hidden, refused as a client path, skipped in listings
MAX_WRITE_RANGES = 4096  # disjoint written ranges tracked per upload (bounds memory and time)
REPLY_CACHE_SENDERS = 32  # senders whose last reply is kept for retransmission


class _Nak(Exception):
    """Raised by a handler to answer NAK ``code`` (with ``errno`` for FailErrno)."""

    def __init__(self, code: ErrorCode, err: int = 0, why: str = "") -> None:
        super().__init__(why or code.name)
        self.code = code
        self.errno = err


def _nak_for_oserror(err: OSError) -> _Nak:
    """PX4 ``_process_request``: EEXIST → FileExists, ENOENT → FileNotFound, else FailErrno."""
    if err.errno == errno_codes.EEXIST:
        return _Nak(ErrorCode.FILE_EXISTS, why=str(err))
    if err.errno == errno_codes.ENOENT:
        return _Nak(ErrorCode.FILE_NOT_FOUND, why=str(err))
    return _Nak(ErrorCode.FAIL_ERRNO, (err.errno or errno_codes.EIO) & 0xFF, str(err))


class ByteRanges:
    """Disjoint, sorted [start, end) ranges written so far (an upload may arrive out of order:
    pymavlink keeps several writes in flight and repeats lost ones)."""

    def __init__(self) -> None:
        self.ranges: list[tuple[int, int]] = []

    def add(self, start: int, end: int) -> None:
        if end <= start:
            return
        kept: list[tuple[int, int]] = []
        for a, b in self.ranges:
            if b < start or a > end:  # disjoint and not touching
                kept.append((a, b))
            else:
                start, end = min(a, start), max(b, end)
        kept.append((start, end))
        kept.sort()
        self.ranges = kept

    def covers(self, length: int) -> bool:
        """True if exactly [0, length) is written, with no hole."""
        return self.ranges == ([(0, length)] if length else [])


@dataclass
class Session:
    """An open file: a download (``fh`` on the file) or an upload (``fh`` on its temp file)."""

    id: int
    owner: Sender
    writing: bool
    path: Path  # the file read, or the upload's final name
    fh: IO[bytes]
    last_activity: float
    size: int = 0  # file size (read), or bytes up to the furthest write (upload)
    temp: Path | None = None
    written: ByteRanges = field(default_factory=ByteRanges)
    failed: str = ""  # why an upload can no longer be committed

    def close(self) -> None:
        try:
            self.fh.close()
        except OSError:
            pass

    def discard(self) -> None:
        """Close; an upload's temp file is removed, so nothing of it is left in root."""
        self.close()
        if self.temp is not None:
            try:
                self.temp.unlink()
            except FileNotFoundError:
                pass
            except OSError as err:
                log.warning("ftp: could not remove %s: %s", self.temp, err)


@dataclass
class FtpStats:
    requests: int = 0
    retransmitted: int = 0  # repeated requests answered from the reply cache
    ignored: int = 0  # too short/long, or a reply (ACK/NAK) sent to us
    naks: Counter = field(default_factory=Counter)  # by ErrorCode name
    files_written: int = 0
    sessions_expired: int = 0
    internal_errors: int = 0  # bugs: must stay 0 (the fuzz test checks it)


@dataclass
class _CachedReply:
    request: bytes  # header + data[:size] of the request answered
    reply: bytes


class FtpServer:
    """MAVLink FTP confined to ``root`` (see module docstring). Thread-safe."""

    def __init__(
        self,
        root: Path,
        *,
        max_file_bytes: int = 1_000_000,
        max_write_sessions: int = 1,
        max_entries: int = 256,
        session_timeout_s: float = 10.0,
        write_allowed: Callable[[], str | None] = lambda: None,
        on_file_written: Callable[[Path], None] = lambda p: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        self.root = root.resolve(strict=True)
        self.max_file_bytes = int(max_file_bytes)
        self.max_write_sessions = int(max_write_sessions)
        self.max_entries = int(max_entries)
        self.session_timeout_s = float(session_timeout_s)
        self.write_allowed = write_allowed
        self.on_file_written = on_file_written
        self.clock = clock
        self.stats = FtpStats()
        self.sessions: dict[int, Session] = {}
        self._replies: OrderedDict[Sender, _CachedReply] = OrderedDict()
        self._written: list[Path] = []  # notifications to deliver outside the lock
        self._lock = threading.RLock()
        self._handlers: dict[int, Callable[[FtpPayload, Sender], FtpPayload]] = {
            Opcode.NONE: self._op_none,
            Opcode.TERMINATE_SESSION: self._op_terminate,
            Opcode.RESET_SESSIONS: self._op_reset,
            Opcode.LIST_DIRECTORY: self._op_list,
            Opcode.OPEN_FILE_RO: self._op_open_ro,
            Opcode.READ_FILE: self._op_read,
            Opcode.BURST_READ_FILE: self._op_burst,
            Opcode.CREATE_FILE: self._op_create,
            Opcode.OPEN_FILE_WO: self._op_open_wo,
            Opcode.WRITE_FILE: self._op_write,
            Opcode.REMOVE_FILE: self._op_remove_file,
            Opcode.CREATE_DIRECTORY: self._op_mkdir,
            Opcode.REMOVE_DIRECTORY: self._op_rmdir,
            Opcode.TRUNCATE_FILE: self._op_truncate,
            Opcode.RENAME: self._op_rename,
            Opcode.CALC_FILE_CRC32: self._op_crc,
        }

    # ------------------------------------------------------------------ entry points
    def handle(self, payload: bytes, sender: tuple[int, int]) -> bytes | None:
        """Answer one request payload from ``sender`` = (system, component): the 251-byte reply
        payload, or None when there is nothing to answer (not a request). Never raises."""
        try:
            with self._lock:
                return self._handle_locked(bytes(payload), (int(sender[0]), int(sender[1])))
        except Exception:  # a bug must not take the link down with it; counted, tested for
            self.stats.internal_errors += 1
            log.exception("ftp: internal error handling a request")
            return None
        finally:
            self._deliver_written()

    def service(self) -> int:
        """Close sessions idle for more than ``session_timeout_s`` (an abandoned upload leaves
        nothing). Call it periodically; :meth:`handle` calls it too. Returns how many closed."""
        with self._lock:
            return self._expire(self.clock())

    def close(self) -> None:
        """Discard every open session (daemon shutdown): unfinished uploads leave nothing."""
        with self._lock:
            for session in list(self.sessions.values()):
                session.discard()
            self.sessions.clear()

    # ------------------------------------------------------------------ request plumbing
    def _handle_locked(self, payload: bytes, sender: Sender) -> bytes | None:
        if not HEADER_LEN <= len(payload) <= PAYLOAD_LEN:
            self.stats.ignored += 1  # no header to answer, or not a MAVLink payload at all
            return None
        req = FtpPayload.unpack(payload)
        if req.opcode in (Opcode.ACK, Opcode.NAK):
            self.stats.ignored += 1  # a reply looped back: answering it could ping-pong
            return None
        self.stats.requests += 1
        self._expire(self.clock())
        key = payload[:HEADER_LEN] + req.body
        cached = self._replies.get(sender)
        if cached is not None and cached.request == key:
            self.stats.retransmitted += 1  # our reply was lost; do not act twice
            return cached.reply
        reply = self._dispatch(req, sender).pack()
        self._remember(sender, key, reply)
        return reply

    def _remember(self, sender: Sender, key: bytes, reply: bytes) -> None:
        self._replies[sender] = _CachedReply(key, reply)
        self._replies.move_to_end(sender)
        while len(self._replies) > REPLY_CACHE_SENDERS:
            self._replies.popitem(last=False)

    def _dispatch(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        try:
            if req.size > MAX_DATA:  # PX4: "basic sanity checks; must validate length before use"
                raise _Nak(ErrorCode.INVALID_DATA_SIZE)
            handler = self._handlers.get(req.opcode)
            if handler is None:
                raise _Nak(ErrorCode.UNKNOWN_COMMAND)
            return handler(req, sender)
        except _Nak as nak:
            return self._nak(req, nak)

    @staticmethod
    def _ack(
        req: FtpPayload, data: bytes = b"", *, session: int | None = None, burst_complete: int = 0
    ) -> FtpPayload:
        return FtpPayload(
            seq_number=(req.seq_number + 1) & 0xFFFF,
            session=req.session if session is None else session,
            opcode=Opcode.ACK,
            size=len(data),
            req_opcode=req.opcode,
            burst_complete=burst_complete,
            offset=req.offset,
            data=data,
        )

    def _nak(self, req: FtpPayload, nak: _Nak) -> FtpPayload:
        self.stats.naks[nak.code.name] += 1
        data = bytes([nak.code]) + (bytes([nak.errno & 0xFF]) if nak.code == ErrorCode.FAIL_ERRNO else b"")
        log.debug("ftp: NAK %s to opcode %d: %s", nak.code.name, req.opcode, nak)
        return FtpPayload(
            seq_number=(req.seq_number + 1) & 0xFFFF,
            session=req.session,
            opcode=Opcode.NAK,
            size=len(data),
            req_opcode=req.opcode & 0xFF,
            offset=req.offset,
            data=data,
        )

    def _deliver_written(self) -> None:
        with self._lock:
            paths, self._written = self._written, []
        for path in paths:
            try:
                self.on_file_written(path)
            except Exception:  # the daemon's business, not the protocol's
                log.exception("ftp: on_file_written(%s) failed", path)

    # ------------------------------------------------------------------ paths
    def _parse_path(self, raw: bytes, *, allow_root: bool = False) -> Path:
        """A client path → a path inside root, or NAK. Leading '/' means root (see docstring)."""
        raw = raw.rstrip(b"\0")  # MAVSDK counts the C string's terminator in size
        if b"\0" in raw:
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "NUL inside a path")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "path is not UTF-8") from None
        parts = [p for p in text.split("/") if p not in ("", ".")]
        if any(p == ".." for p in parts):
            raise _Nak(ErrorCode.FILE_PROTECTED, why="'..' in a path")
        if any(p.startswith(TEMP_PREFIX) for p in parts):
            raise _Nak(ErrorCode.FILE_PROTECTED, why="an upload in progress")
        if not parts and not allow_root:
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "empty path")
        path = self.root.joinpath(*parts)
        self._check_inside(path)
        return path

    def _check_inside(self, path: Path) -> None:
        """Refuse a path that resolves (through symlinks) outside root."""
        try:
            resolved = path.resolve(strict=False)
        except (OSError, RuntimeError):  # symlink loop and the like
            raise _Nak(ErrorCode.FILE_PROTECTED, why="unresolvable path") from None
        if resolved != self.root and self.root not in resolved.parents:
            raise _Nak(ErrorCode.FILE_PROTECTED, why="outside root")

    def _existing_file(self, req: FtpPayload) -> Path:
        path = self._parse_path(req.body)
        if not path.exists():
            raise _Nak(ErrorCode.FILE_NOT_FOUND)
        if path.is_dir():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EISDIR)
        if not path.is_file():  # a FIFO would block open() for ever (see module docstring)
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "not a regular file")
        return path

    def _count_entries(self) -> int:
        """Files and directories under root, every level, symlinks not followed; uploads in
        progress (temp files) not counted: they are bounded by the session limit."""
        count = 0
        for _folder, dirs, files in os.walk(self.root):
            count += len(dirs) + sum(not f.startswith(TEMP_PREFIX) for f in files)
        return count

    def _check_room(self, new_name: Path) -> None:
        """NAK ENOSPC if making ``new_name`` (which does not exist yet) would put more than
        ``max_entries`` entries under root."""
        if new_name.exists() or new_name.is_symlink():
            return  # replacing, not adding
        if self._count_entries() >= self.max_entries:
            raise _Nak(
                ErrorCode.FAIL_ERRNO,
                errno_codes.ENOSPC,
                f"{self.max_entries} files and directories already stored",
            )

    # ------------------------------------------------------------------ sessions
    def _session_for(self, req: FtpPayload, sender: Sender, *, writing: bool | None = None) -> Session:
        session = self.sessions.get(req.session)
        if session is None or session.owner != sender or (writing is not None and session.writing != writing):
            raise _Nak(ErrorCode.INVALID_SESSION)
        session.last_activity = self.clock()
        return session

    def _new_session_id(self, writing: bool) -> int:
        open_same = sum(s.writing == writing for s in self.sessions.values())
        limit = self.max_write_sessions if writing else MAX_READ_SESSIONS
        if open_same >= limit:
            raise _Nak(ErrorCode.NO_SESSIONS_AVAILABLE)
        # lowest free id: MAVSDK never reads the id from the ACK and always uses session 0
        return next(i for i in range(256) if i not in self.sessions)

    def _expire(self, now: float) -> int:
        expired = [s for s in self.sessions.values() if now - s.last_activity > self.session_timeout_s]
        for session in expired:
            log.warning(
                "ftp: session %d of %s closed after %.0f s without activity%s",
                session.id,
                session.owner,
                self.session_timeout_s,
                " (upload discarded)" if session.writing else "",
            )
            self._drop(session)
            self._replies.pop(session.owner, None)  # PX4 send(): _last_reply_valid = false
        self.stats.sessions_expired += len(expired)
        return len(expired)

    def _drop(self, session: Session) -> None:
        self.sessions.pop(session.id, None)
        session.discard()

    def _check_writable(self) -> None:
        """NAK FileProtected while the daemon says no (a mission flying)."""
        try:
            reason = self.write_allowed()
        except Exception:  # fail closed
            log.exception("ftp: write_allowed() failed; refusing the write")
            reason = "write_allowed() failed"
        if reason:
            raise _Nak(ErrorCode.FILE_PROTECTED, why=str(reason))

    # ------------------------------------------------------------------ opcodes: sessions
    def _op_none(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._ack(req)  # PX4: "ignored, always acked"

    def _op_terminate(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        session = self._session_for(req, sender)
        self.sessions.pop(session.id, None)
        if not session.writing:
            session.close()
            return self._ack(req)
        self._commit(session)
        return self._ack(req)

    def _op_reset(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        for session in [s for s in self.sessions.values() if s.owner == sender]:
            self._drop(session)  # only the sender's own sessions (see module docstring)
        return self._ack(req)

    # ------------------------------------------------------------------ opcodes: reading
    def _op_list(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        directory = self._parse_path(req.body, allow_root=True)
        if not directory.exists():
            raise _Nak(ErrorCode.FILE_NOT_FOUND)
        if not directory.is_dir():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.ENOTDIR)
        entries = self._list_entries(directory)
        data = b""
        for entry in entries[req.offset :]:
            if len(data) + len(entry) > MAX_DATA:
                break
            data += entry
        if not data:  # nothing from this offset on (see module docstring)
            raise _Nak(ErrorCode.EOF)
        return self._ack(req, data)

    def _list_entries(self, directory: Path) -> list[bytes]:
        """PX4 ``_workList`` entries, sorted so an offset means the same entry every time:
        ``F<name>\\t<size>\\0`` or ``D<name>\\0``; hidden: uploads in progress, anything that
        resolves outside root, anything else than files and directories, and names too long
        to fit one reply."""
        try:
            children = sorted(directory.iterdir(), key=lambda p: p.name)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        entries = []
        for child in children:
            entry = self._list_entry(child)
            if entry is not None and len(entry) <= MAX_DATA:
                entries.append(entry)
        return entries

    def _list_entry(self, child: Path) -> bytes | None:
        if child.name.startswith(TEMP_PREFIX):
            return None
        try:
            self._check_inside(child)
            name = child.name.encode("utf-8")
            if child.is_dir():
                return b"D" + name + b"\0"
            if child.is_file():
                return b"F" + name + b"\t" + str(child.stat().st_size).encode() + b"\0"
        except (_Nak, OSError, UnicodeEncodeError):
            pass
        return None

    def _op_open_ro(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        path = self._existing_file(req)
        session_id = self._new_session_id(writing=False)
        try:
            fh = open(path, "rb")
            size = os.fstat(fh.fileno()).st_size
        except OSError as err:
            raise _nak_for_oserror(err) from None
        self.sessions[session_id] = Session(session_id, sender, False, path, fh, self.clock(), size=size)
        return self._ack(req, struct.pack("<I", size & 0xFFFFFFFF), session=session_id)

    def _read_chunk(self, req: FtpPayload, sender: Sender) -> bytes:
        session = self._session_for(req, sender, writing=False)
        if req.offset >= session.size:  # PX4 _workRead: "test seek past EOF ourselves"
            raise _Nak(ErrorCode.EOF)
        # the requested size is honoured (pymavlink matches a gap read by (offset, size));
        # 0 means "as much as fits", like PX4, which always reads kMaxDataLength
        want = req.size if 0 < req.size <= MAX_DATA else MAX_DATA
        try:
            session.fh.seek(req.offset)
            return session.fh.read(want)
        except OSError as err:
            raise _nak_for_oserror(err) from None

    def _op_read(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._ack(req, self._read_chunk(req, sender))

    def _op_burst(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._ack(req, self._read_chunk(req, sender), burst_complete=1)

    def _op_crc(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        path = self._existing_file(req)
        value = 0
        try:
            with open(path, "rb") as fh:
                for chunk in iter(lambda: fh.read(65536), b""):
                    value = crc32(chunk, value)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return self._ack(req, struct.pack("<I", value))

    # ------------------------------------------------------------------ opcodes: writing
    def _op_create(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._open_for_writing(req, sender, keep_content=False)

    def _op_open_wo(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._open_for_writing(req, sender, keep_content=True)

    def _open_for_writing(self, req: FtpPayload, sender: Sender, *, keep_content: bool) -> FtpPayload:
        """CreateFile (PX4: O_CREAT|O_TRUNC, so an upload replaces the file) and OpenFileWO
        (O_CREAT, content kept): both into a temp file beside the target, see _commit."""
        self._check_writable()
        target = self._parse_path(req.body)
        if target.is_dir():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EISDIR)
        if not target.parent.is_dir():
            raise _Nak(ErrorCode.FILE_NOT_FOUND, why="no such directory")
        self._check_room(target)
        session_id = self._new_session_id(writing=True)
        fh, temp = self._temp_file(target)
        session = Session(session_id, sender, True, target, fh, self.clock(), temp=temp)
        if keep_content and target.exists():
            if not target.is_file():  # not a regular file: nothing to keep (and never read)
                session.discard()
                raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "not a regular file")
            self._copy_existing(session)
        self.sessions[session_id] = session
        return self._ack(req, struct.pack("<I", session.size & 0xFFFFFFFF), session=session_id)

    def _temp_file(self, target: Path) -> tuple[IO[bytes], Path]:
        try:
            fd, name = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=".part", dir=target.parent)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return os.fdopen(fd, "r+b"), Path(name)

    def _copy_existing(self, session: Session) -> None:
        """OpenFileWO keeps the content: the temp file starts as a copy of it."""
        try:
            if session.path.stat().st_size > self.max_file_bytes:
                raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EFBIG)
            data = session.path.read_bytes()
            session.fh.write(data)
        except (_Nak, OSError) as err:
            session.discard()
            raise err if isinstance(err, _Nak) else _nak_for_oserror(err) from None
        session.size = len(data)
        session.written.add(0, len(data))

    def _op_write(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        session = self._session_for(req, sender, writing=True)
        try:
            self._check_writable()
            self._write(session, req.offset, req.body)
        except _Nak as nak:
            session.failed = session.failed or str(nak)  # never commit a partly refused upload
            raise
        # PX4 _workWrite: the ACK carries the number of bytes written
        return self._ack(req, struct.pack("<I", len(req.body)))

    def _write(self, session: Session, offset: int, data: bytes) -> None:
        end = offset + len(data)
        if end > self.max_file_bytes:
            raise _Nak(
                ErrorCode.FAIL_ERRNO,
                errno_codes.EFBIG,
                f"{session.path.name}: larger than {self.max_file_bytes} bytes",
            )
        if len(session.written.ranges) >= MAX_WRITE_RANGES:
            raise _Nak(ErrorCode.FAIL, why="too fragmented")
        try:
            session.fh.seek(offset)
            session.fh.write(data)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        session.written.add(offset, end)
        session.size = max(session.size, end)

    def _commit(self, session: Session) -> None:
        """Rename a cleanly finished upload into place, or discard it and NAK why."""
        try:
            if session.temp is None:  # every writing session has its temp file (_open_for_writing)
                raise _Nak(ErrorCode.FAIL, why="not an upload")
            if session.failed:
                raise _Nak(ErrorCode.FAIL, why=f"upload had a refused write: {session.failed}")
            if not session.written.covers(session.size):
                raise _Nak(ErrorCode.FAIL, why="upload has holes")
            self._check_writable()
            self._check_inside(session.path)  # the directory could have changed meanwhile
            self._check_room(session.path)  # another upload may have taken the last place
            session.fh.flush()
            os.fsync(session.fh.fileno())  # a companion computer loses power, not just links
            session.close()
            os.replace(session.temp, session.path)
        except _Nak:
            session.discard()
            raise
        except OSError as err:
            session.discard()
            raise _nak_for_oserror(err) from None
        self.stats.files_written += 1
        log.info("ftp: stored %s (%d bytes) from %s", session.path, session.size, session.owner)
        self._written.append(session.path)

    # ------------------------------------------------------------------ opcodes: file system
    def _op_remove_file(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        self._check_writable()
        path = self._parse_path(req.body)
        if path.is_dir() and not path.is_symlink():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EISDIR)
        try:
            path.unlink()
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return self._ack(req)

    def _op_mkdir(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        self._check_writable()
        path = self._parse_path(req.body)
        self._check_room(path)
        try:
            path.mkdir()
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return self._ack(req)

    def _op_rmdir(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        self._check_writable()
        path = self._parse_path(req.body, allow_root=True)
        if path == self.root:
            raise _Nak(ErrorCode.FILE_PROTECTED, why="root")
        try:
            path.rmdir()
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return self._ack(req)

    def _op_truncate(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        """PX4 _workTruncateFile: the file at <path> to <offset> bytes."""
        self._check_writable()
        path = self._existing_file(req)
        if req.offset > self.max_file_bytes:
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EFBIG)
        try:
            os.truncate(path, req.offset)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        self._written.append(path)
        return self._ack(req)

    def _op_rename(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        """PX4 _workRename: data is ``old\\0new``."""
        self._check_writable()
        old_raw, sep, new_raw = req.body.partition(b"\0")
        if not sep or not new_raw.strip(b"\0"):
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "no new path")
        old, new = self._parse_path(old_raw), self._parse_path(new_raw)
        if not old.exists() and not old.is_symlink():
            raise _Nak(ErrorCode.FILE_NOT_FOUND)
        try:
            os.rename(old, new)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        if new.is_file():
            self._written.append(new)
        return self._ack(req)


class FtpEndpoint:
    """Feeds FILE_TRANSFER_PROTOCOL requests addressed to (``system_id``, ``component_id``)
    on ``connection`` (a :class:`MavConnection`: ``.mav`` and ``.send(msg)``) into ``server``,
    and sends each reply back to the requester."""

    def __init__(self, server: FtpServer, connection, system_id: int, component_id: int) -> None:
        self.server = server
        self.connection = connection
        self.system_id = int(system_id)
        self.component_id = int(component_id)

    def handle(self, msg) -> bool:
        """True when ``msg`` was an FTP request for us (answered or deliberately ignored)."""
        if msg.get_type() != "FILE_TRANSFER_PROTOCOL":
            return False
        if msg.target_system != self.system_id or msg.target_component != self.component_id:
            return False  # another component's FTP (the autopilot's, on a shared link)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        reply = self.server.handle(bytes(msg.payload), src)
        if reply is not None:
            self.connection.send(self.connection.mav.file_transfer_protocol_encode(0, src[0], src[1], reply))
        return True
