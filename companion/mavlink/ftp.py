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

This module holds the opcode handlers (:class:`FtpServer`) and the link glue
(:class:`FtpEndpoint`); the request plumbing, path confinement, sessions, uploads and replies
are in :mod:`companion.mavlink.ftp_server`.
"""

from __future__ import annotations

import errno as errno_codes
import logging
import os
import struct

from .ftp_protocol import HEADER_LEN, MAX_DATA, PAYLOAD_LEN, ErrorCode, FtpPayload, Opcode, crc32
from .ftp_server import uploads
from .ftp_server.core import FtpStats, Handler, ServerCore
from .ftp_server.nak import Nak as _Nak
from .ftp_server.nak import nak_for_oserror as _nak_for_oserror
from .ftp_server.paths import TEMP_PREFIX
from .ftp_server.replies import REPLY_CACHE_SENDERS, ack
from .ftp_server.sessions import MAX_READ_SESSIONS, MAX_WRITE_RANGES, ByteRanges, Sender, Session

__all__ = [
    "HEADER_LEN",
    "MAX_DATA",
    "PAYLOAD_LEN",
    "ErrorCode",
    "FtpPayload",
    "Opcode",
    "crc32",
    "MAX_READ_SESSIONS",
    "MAX_WRITE_RANGES",
    "REPLY_CACHE_SENDERS",
    "TEMP_PREFIX",
    "ByteRanges",
    "Sender",
    "Session",
    "FtpStats",
    "FtpServer",
    "FtpEndpoint",
]

log = logging.getLogger("companion.mavlink.ftp")


class FtpServer(ServerCore):
    """MAVLink FTP confined to ``root`` (see module docstring). Thread-safe."""

    def opcode_handlers(self) -> dict[int, Handler]:
        return {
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

    # ------------------------------------------------------------------ opcodes: sessions
    def _op_none(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return ack(req)  # PX4: "ignored, always acked"

    def _op_terminate(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        session = self._session_for(req, sender)
        self.sessions.pop(session.id, None)
        if not session.writing:
            session.close()
            return ack(req)
        self._commit(session)
        return ack(req)

    def _op_reset(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        for session in [s for s in self.sessions.values() if s.owner == sender]:
            self._drop(session)  # only the sender's own sessions (see module docstring)
        return ack(req)

    # ------------------------------------------------------------------ opcodes: reading
    def _op_list(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        directory = self.jail.parse(req.body, allow_root=True)
        if not directory.exists():
            raise _Nak(ErrorCode.FILE_NOT_FOUND)
        if not directory.is_dir():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.ENOTDIR)
        entries = self.jail.list_entries(directory)
        data = b""
        for entry in entries[req.offset :]:
            if len(data) + len(entry) > MAX_DATA:
                break
            data += entry
        if not data:  # nothing from this offset on (see module docstring)
            raise _Nak(ErrorCode.EOF)
        return ack(req, data)

    def _op_open_ro(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        path = self.jail.existing_file(req.body)
        session_id = self._new_session_id(writing=False)
        try:
            fh = open(path, "rb")
            size = os.fstat(fh.fileno()).st_size
        except OSError as err:
            raise _nak_for_oserror(err) from None
        self.sessions[session_id] = Session(session_id, sender, False, path, fh, self.clock(), size=size)
        return ack(req, struct.pack("<I", size & 0xFFFFFFFF), session=session_id)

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
        return ack(req, self._read_chunk(req, sender))

    def _op_burst(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return ack(req, self._read_chunk(req, sender), burst_complete=1)

    def _op_crc(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        path = self.jail.existing_file(req.body)
        value = 0
        try:
            with open(path, "rb") as fh:
                for chunk in iter(lambda: fh.read(65536), b""):
                    value = crc32(chunk, value)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return ack(req, struct.pack("<I", value))

    # ------------------------------------------------------------------ opcodes: writing
    def _op_create(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._open_for_writing(req, sender, keep_content=False)

    def _op_open_wo(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        return self._open_for_writing(req, sender, keep_content=True)

    def _open_for_writing(self, req: FtpPayload, sender: Sender, *, keep_content: bool) -> FtpPayload:
        """CreateFile (PX4: O_CREAT|O_TRUNC, so an upload replaces the file) and OpenFileWO
        (O_CREAT, content kept): both into a temp file beside the target, see _commit."""
        self._check_writable()
        target = self.jail.parse(req.body)
        if target.is_dir():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EISDIR)
        if not target.parent.is_dir():
            raise _Nak(ErrorCode.FILE_NOT_FOUND, why="no such directory")
        self._check_room(target)
        session_id = self._new_session_id(writing=True)
        fh, temp = uploads.temp_file(target)
        session = Session(session_id, sender, True, target, fh, self.clock(), temp=temp)
        if keep_content and target.exists():
            if not target.is_file():  # not a regular file: nothing to keep (and never read)
                session.discard()
                raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "not a regular file")
            uploads.copy_existing(session, self.max_file_bytes)
        self.sessions[session_id] = session
        return ack(req, struct.pack("<I", session.size & 0xFFFFFFFF), session=session_id)

    def _op_write(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        session = self._session_for(req, sender, writing=True)
        try:
            self._check_writable()
            uploads.write(session, req.offset, req.body, self.max_file_bytes)
        except _Nak as refusal:
            session.failed = session.failed or str(refusal)  # never commit a partly refused upload
            raise
        # PX4 _workWrite: the ACK carries the number of bytes written
        return ack(req, struct.pack("<I", len(req.body)))

    def _commit(self, session: Session) -> None:
        """Rename a cleanly finished upload into place, or discard it and NAK why."""
        try:
            uploads.check_complete(session)
            self._check_writable()
            self.jail.check_inside(session.path)  # the directory could have changed meanwhile
            self._check_room(session.path)  # another upload may have taken the last place
            uploads.install(session)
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
        path = self.jail.parse(req.body)
        if path.is_dir() and not path.is_symlink():
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EISDIR)
        try:
            path.unlink()
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return ack(req)

    def _op_mkdir(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        self._check_writable()
        path = self.jail.parse(req.body)
        self._check_room(path)
        try:
            path.mkdir()
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return ack(req)

    def _op_rmdir(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        self._check_writable()
        path = self.jail.parse(req.body, allow_root=True)
        if path == self.root:
            raise _Nak(ErrorCode.FILE_PROTECTED, why="root")
        try:
            path.rmdir()
        except OSError as err:
            raise _nak_for_oserror(err) from None
        return ack(req)

    def _op_truncate(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        """PX4 _workTruncateFile: the file at <path> to <offset> bytes."""
        self._check_writable()
        path = self.jail.existing_file(req.body)
        if req.offset > self.max_file_bytes:
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EFBIG)
        try:
            os.truncate(path, req.offset)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        self._written.append(path)
        return ack(req)

    def _op_rename(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        """PX4 _workRename: data is ``old\\0new``."""
        self._check_writable()
        old_raw, sep, new_raw = req.body.partition(b"\0")
        if not sep or not new_raw.strip(b"\0"):
            raise _Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "no new path")
        old, new = self.jail.parse(old_raw), self.jail.parse(new_raw)
        if not old.exists() and not old.is_symlink():
            raise _Nak(ErrorCode.FILE_NOT_FOUND)
        try:
            os.rename(old, new)
        except OSError as err:
            raise _nak_for_oserror(err) from None
        if new.is_file():
            self._written.append(new)
        return ack(req)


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
