"""Upload a file to a MAVLink FTP server (the daemon's, or an autopilot's) and verify it.

``companion upload`` uses :func:`upload`. The transfer itself is pymavlink's own client,
``pymavlink.mavftp.MAVFTP`` (put with several writes in flight, retries, session handling),
driven programmatically from the caller's ``mavutil`` connection; signing, if the connection
has it, applies to everything MAVFTP sends. What MAVFTP does not give back is checked here:

* the CRC32 the server computes for the stored file: MAVFTP's ``cmd_crc`` only logs it (and
  idles 3.7 s), so that one request is sent here; it must equal the local file's
  (:func:`companion.mavlink.ftp_protocol.crc32`, the PX4/MAVSDK algorithm);
* a put whose final TerminateSession is refused still reports success in MAVFTP (it ignores
  that reply), so the CRC check is also what proves the server kept the file;
* no reply at all is reported as a timeout, not as MAVFTP's generic "Fail".
"""

from __future__ import annotations

import errno as errno_codes
import logging
import os
import struct
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavftp  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from .ftp_protocol import MAX_DATA, FtpPayload, Opcode, crc32  # noqa: E402

log = logging.getLogger("companion.mavlink.ftp_client")

DAEMON_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191: the companion daemon
WRITE_SIZE = 239  # bytes per WriteFile: the most a payload holds (MAVFTP's default is 80)
CRC_RETRY_S = 1.0  # resend an unanswered CalcFileCRC32 after this long
#: MAVFTP gives up on a silent server after this long without sending (its default is 3.7 s;
#: writes are retried well within it, so only a failed put waits it out)
IDLE_S = 2.0
MIN_WAIT_S = 2.5  # MAVFTP asserts its timeouts exceed idle_detection_time

Progress = Callable[[int, int], None]


class FtpError(Exception):
    """An upload failed; ``reason`` names the server's NAK (e.g. ``FileProtected``) or the
    client-side failure (``RemoteReplyTimeout``, ``CrcMismatch``, ...)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


class _Recorder:
    """The caller's mavutil connection, as MAVFTP sees it, keeping the FTP replies it reads
    (MAVFTP consumes them itself): tells "no reply at all" from a refusal."""

    def __init__(self, conn) -> None:
        self._conn = conn
        self.replies: list[object] = []

    def recv_match(self, *args, **kwargs):
        msg = self._conn.recv_match(*args, **kwargs)
        if (
            msg is not None
            and msg.get_type() == "FILE_TRANSFER_PROTOCOL"
            and msg.target_system == self._conn.source_system
            and msg.target_component == self._conn.source_component
        ):
            self.replies.append(msg)
        return msg

    def __getattr__(self, name):
        return getattr(self._conn, name)


def _settings() -> mavftp.MAVFTPSettings:
    return mavftp.MAVFTPSettings(
        [
            ("debug", int, 0),
            ("pkt_loss_tx", int, 0),
            ("pkt_loss_rx", int, 0),
            ("max_backlog", int, 5),
            ("burst_read_size", int, 239),
            ("write_size", int, WRITE_SIZE),
            ("write_qsize", int, 5),
            ("idle_detection_time", float, IDLE_S),
            ("read_retry_time", float, 1.0),
            ("retry_time", float, 0.5),
        ]
    )


def _reason(ret: mavftp.MAVFTPReturn) -> FtpError:
    """MAVFTP's result → FtpError naming the server's error (and errno for FailErrno)."""
    try:
        name = mavftp.FtpError(ret.error_code).name
    except ValueError:
        name = f"error {ret.error_code}"
    detail = ret.operation_name
    if ret.error_code == mavftp.FtpError.FailErrno:
        code = ret.system_error
        detail += f", errno {code} ({errno_codes.errorcode.get(code, '?')}: {os.strerror(code)})"
    elif ret.error_code == mavftp.FtpError.InvalidErrorCode:
        detail += f", code {ret.invalid_error_code}"
    return FtpError(name, detail)


def _check(ret: mavftp.MAVFTPReturn, recorder: _Recorder, replies_before: int) -> None:
    if ret.error_code == mavftp.FtpError.Success:
        return
    replies = recorder.replies[replies_before:]
    if not replies:
        raise FtpError("RemoteReplyTimeout", f"{ret.operation_name}: no reply from the server")
    first = _first_nak(replies)
    if first is None:
        raise _reason(ret)
    try:
        operation = Opcode(first.req_opcode).name
    except ValueError:
        operation = f"opcode {first.req_opcode}"
    raise _nak_error(first, operation)


def _first_nak(replies) -> FtpPayload | None:
    """The server's first refusal, the cause of whatever MAVFTP reports: pymavlink 2.4.50
    sends writes before the CreateFile ACK and then drops a CreateFile NAK as stale, so it
    reports the writes' InvalidSession instead of, say, FileProtected."""
    for msg in replies:
        reply = FtpPayload.unpack(bytes(msg.payload))
        if reply.opcode == Opcode.NAK and reply.req_opcode != Opcode.TERMINATE_SESSION:
            return reply
    return None


def _remaining(deadline: float) -> float:
    left = deadline - time.monotonic()
    if left <= 0:
        raise FtpError("RemoteReplyTimeout", "upload took longer than its timeout")
    return max(left, MIN_WAIT_S)


def _local_crc(path: Path) -> int:
    value = 0
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(65536), b""):
            value = crc32(chunk, value)
    return value


def upload(
    conn,
    local_path: Path,
    remote_name: str,
    target_system: int,
    target_component: int = DAEMON_COMPONENT,
    progress: Progress | None = None,
    timeout_s: float = 30,
) -> int:
    """Upload ``local_path`` as ``remote_name`` (e.g. ``"mission.yaml"``; a leading ``/`` is
    the server's root) with pymavlink's MAVFTP over ``conn`` (a mavutil connection, nobody
    else reading it meanwhile), then ask the server for the stored file's CRC32. Returns that
    CRC after checking it equals the local file's; raises :class:`FtpError` otherwise.
    ``progress(bytes_acked, total)`` is called as writes are acknowledged."""
    local_path = Path(local_path)
    try:
        total = local_path.stat().st_size
        local_crc = _local_crc(local_path)
    except OSError as err:
        raise FtpError("FailToOpenLocalFile", str(err)) from None
    deadline = time.monotonic() + max(float(timeout_s), MIN_WAIT_S)
    for attempt in range(1, UPLOAD_ATTEMPTS + 1):
        try:
            remote_crc = _upload_once(
                conn,
                local_path,
                remote_name,
                target_system,
                target_component,
                total,
                local_crc,
                progress,
                deadline,
            )
            break
        except FtpError as err:
            # A lost first packet makes pymavlink's mavftp (which writes before the CreateFile
            # ACK) fail with InvalidSession; a cut transfer shows as a CRC mismatch. Both are
            # safe to redo: the server commits only complete uploads. Refusals are final.
            if err.reason not in TRANSIENT or attempt == UPLOAD_ATTEMPTS or time.monotonic() >= deadline:
                raise
            log.info("upload of %s failed (%s), trying again", remote_name, err)
    log.info("uploaded %s as %s (%d bytes, crc32 0x%08x)", local_path, remote_name, total, remote_crc)
    return remote_crc


#: Errors after which the whole upload is tried again (see upload()).
TRANSIENT = frozenset({"InvalidSession", "CrcMismatch"})
UPLOAD_ATTEMPTS = 3


def _upload_once(
    conn,
    local_path: Path,
    remote_name: str,
    target_system: int,
    target_component: int,
    total: int,
    local_crc: int,
    progress: Progress | None,
    deadline: float,
) -> int:
    recorder = _Recorder(conn)
    # the constructor sends ResetSessions and waits for its reply (up to 5 s)
    client = mavftp.MAVFTP(recorder, target_system, target_component, settings=_settings())
    if not recorder.replies:
        raise FtpError(
            "RemoteReplyTimeout", f"no FTP reply from system {target_system} component {target_component}"
        )
    _put(client, recorder, local_path, remote_name, total, progress, deadline)
    remote_crc = _remote_crc(client, recorder, remote_name, deadline)
    if remote_crc != local_crc:
        raise FtpError(
            "CrcMismatch",
            f"{remote_name}: server has 0x{remote_crc:08x}, "
            f"local file 0x{local_crc:08x} (transfer incomplete?)",
        )
    return remote_crc


def _put(
    client,
    recorder: _Recorder,
    local_path: Path,
    remote_name: str,
    total: int,
    progress: Progress | None,
    deadline: float,
) -> None:
    def on_progress(fraction) -> None:
        if progress is not None and fraction is not None:  # None: MAVFTP's "failed" signal
            progress(min(total, int(round(fraction * total))), total)

    before = len(recorder.replies)
    ret = client.cmd_put([str(local_path), remote_name], progress_callback=on_progress)
    _check(ret, recorder, before)
    ret = client.process_ftp_reply("put", timeout=_remaining(deadline))
    _check(ret, recorder, before)


def _remote_crc(client, recorder: _Recorder, remote_name: str, deadline: float) -> int:
    """CalcFileCRC32, sent here rather than with MAVFTP's ``cmd_crc``: that one only logs the
    value and, having no completion signal, always idles 3.7 s before returning. Same sequence
    stream as MAVFTP; a lost request or reply is simply sent again (the server answers a
    repeated request from its reply cache)."""
    name = remote_name.encode("utf-8")
    if len(name) > MAX_DATA:
        raise FtpError("InvalidArguments", f"remote name longer than {MAX_DATA} bytes")
    seq = client.seq
    client.seq = (seq + 1) & 0xFFFF
    request = FtpPayload(
        seq_number=seq, session=client.session, opcode=Opcode.CALC_FILE_CRC32, size=len(name), data=name
    ).pack()
    conn = recorder._conn
    while time.monotonic() < deadline:
        conn.mav.file_transfer_protocol_send(0, client.target_system, client.target_component, request)
        reply = _await_reply(conn, seq, min(CRC_RETRY_S, max(0.0, deadline - time.monotonic())))
        if reply is None:
            continue
        if reply.opcode == Opcode.ACK and reply.size == 4:
            return struct.unpack_from("<I", reply.data)[0]
        raise _nak_error(reply, f"CalcFileCRC32 {remote_name}")
    raise FtpError("RemoteReplyTimeout", f"CalcFileCRC32 {remote_name}: no reply")


def _await_reply(conn, request_seq: int, wait_s: float) -> FtpPayload | None:
    """The reply to our request ``request_seq`` (seq + 1, PX4 ``_process_request``), or None."""
    end = time.monotonic() + wait_s
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return None
        msg = conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=left)
        if (
            msg is None
            or msg.target_system != conn.source_system
            or msg.target_component != conn.source_component
        ):
            continue
        reply = FtpPayload.unpack(bytes(msg.payload))
        if (
            reply.seq_number == (request_seq + 1) & 0xFFFF
            and reply.req_opcode == Opcode.CALC_FILE_CRC32
            and reply.opcode in (Opcode.ACK, Opcode.NAK)
        ):
            return reply


def _nak_error(reply: FtpPayload, operation: str) -> FtpError:
    """A NAK payload → FtpError named after its error code (PX4 / mavlink.io codes)."""
    body = reply.data[: reply.size]
    if reply.opcode != Opcode.NAK or not body:
        return FtpError("InvalidOpcode", operation)
    try:
        name = mavftp.FtpError(body[0]).name
    except ValueError:
        return FtpError("InvalidErrorCode", f"{operation}, code {body[0]}")
    if body[0] == mavftp.FtpError.FailErrno and len(body) > 1:
        code = body[1]
        operation += f", errno {code} ({errno_codes.errorcode.get(code, '?')}: {os.strerror(code)})"
    return FtpError(name, operation)
