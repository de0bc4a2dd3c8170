"""Uploads: the hidden temp file beside the target, bounded writes into it, and the checks and
atomic rename that commit a cleanly finished upload."""

from __future__ import annotations

import errno as errno_codes
import os
import tempfile
from pathlib import Path
from typing import IO

from ..ftp_protocol import ErrorCode
from .nak import Nak, nak_for_oserror
from .paths import TEMP_PREFIX
from .sessions import MAX_WRITE_RANGES, Session


def temp_file(target: Path) -> tuple[IO[bytes], Path]:
    """A new hidden temp file in ``target``'s directory, open for reading and writing."""
    try:
        fd, name = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=".part", dir=target.parent)
    except OSError as err:
        raise nak_for_oserror(err) from None
    return os.fdopen(fd, "r+b"), Path(name)


def copy_existing(session: Session, max_file_bytes: int) -> None:
    """OpenFileWO keeps the content: the temp file starts as a copy of it."""
    try:
        if session.path.stat().st_size > max_file_bytes:
            raise Nak(ErrorCode.FAIL_ERRNO, errno_codes.EFBIG)
        data = session.path.read_bytes()
        session.fh.write(data)
    except (Nak, OSError) as err:
        session.discard()
        raise err if isinstance(err, Nak) else nak_for_oserror(err) from None
    session.size = len(data)
    session.written.add(0, len(data))


def write(session: Session, offset: int, data: bytes, max_file_bytes: int) -> None:
    """``data`` at ``offset`` of the upload, within ``max_file_bytes`` and MAX_WRITE_RANGES."""
    end = offset + len(data)
    if end > max_file_bytes:
        raise Nak(
            ErrorCode.FAIL_ERRNO,
            errno_codes.EFBIG,
            f"{session.path.name}: larger than {max_file_bytes} bytes",
        )
    if len(session.written.ranges) >= MAX_WRITE_RANGES:
        raise Nak(ErrorCode.FAIL, why="too fragmented")
    try:
        session.fh.seek(offset)
        session.fh.write(data)
    except OSError as err:
        raise nak_for_oserror(err) from None
    session.written.add(offset, end)
    session.size = max(session.size, end)


def check_complete(session: Session) -> None:
    """NAK unless the upload can be committed: every byte written, no write refused."""
    if session.temp is None:  # every writing session has its temp file (open_for_writing)
        raise Nak(ErrorCode.FAIL, why="not an upload")
    if session.failed:
        raise Nak(ErrorCode.FAIL, why=f"upload had a refused write: {session.failed}")
    if not session.written.covers(session.size):
        raise Nak(ErrorCode.FAIL, why="upload has holes")


def install(session: Session) -> None:
    """Flush the temp file to disk and rename it over the target (raises OSError)."""
    assert session.temp is not None  # check_complete
    session.fh.flush()
    os.fsync(session.fh.fileno())  # a companion computer loses power, not just links
    session.close()
    os.replace(session.temp, session.path)
