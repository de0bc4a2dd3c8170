"""FTP sessions: an open download or upload, the ranges an upload has written, and the
session table's lookup and allocation rules (owner-only, lowest free id, bounded)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from ..ftp_protocol import ErrorCode
from .nak import Nak

log = logging.getLogger("companion.mavlink.ftp")

Sender = tuple[int, int]  # (system id, component id) of the requester

MAX_READ_SESSIONS = 2  # downloads are rare on a companion; uploads are limited by the caller
MAX_WRITE_RANGES = 4096  # disjoint written ranges tracked per upload (bounds memory and time)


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


def owned_session(
    sessions: dict[int, Session], session_id: int, sender: Sender, *, writing: bool | None = None
) -> Session:
    """Session ``session_id`` if ``sender`` owns it (and it reads or writes as asked), else NAK."""
    session = sessions.get(session_id)
    if session is None or session.owner != sender or (writing is not None and session.writing != writing):
        raise Nak(ErrorCode.INVALID_SESSION)
    return session


def new_session_id(sessions: dict[int, Session], writing: bool, max_write_sessions: int) -> int:
    """The id for a new session, or NAK NoSessionsAvailable when that kind is at its limit."""
    open_same = sum(s.writing == writing for s in sessions.values())
    limit = max_write_sessions if writing else MAX_READ_SESSIONS
    if open_same >= limit:
        raise Nak(ErrorCode.NO_SESSIONS_AVAILABLE)
    # lowest free id: MAVSDK never reads the id from the ACK and always uses session 0
    return next(i for i in range(256) if i not in sessions)
