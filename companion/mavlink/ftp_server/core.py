"""The FTP server's request plumbing: size checks, the reply cache, NAK accounting, the
session table and its expiry, the write guard; the opcode handlers are
:class:`companion.mavlink.ftp.FtpServer`'s."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..ftp_protocol import HEADER_LEN, MAX_DATA, PAYLOAD_LEN, ErrorCode, FtpPayload, Opcode
from .nak import Nak
from .paths import RootJail
from .replies import ReplyCache, nak
from .sessions import Sender, Session, new_session_id, owned_session

log = logging.getLogger("companion.mavlink.ftp")

Handler = Callable[[FtpPayload, Sender], FtpPayload]


@dataclass
class FtpStats:
    requests: int = 0
    retransmitted: int = 0  # repeated requests answered from the reply cache
    ignored: int = 0  # too short/long, or a reply (ACK/NAK) sent to us
    naks: Counter = field(default_factory=Counter)  # by ErrorCode name
    files_written: int = 0
    sessions_expired: int = 0
    internal_errors: int = 0  # bugs: must stay 0 (the fuzz test checks it)


class ServerCore:
    """Everything of :class:`~companion.mavlink.ftp.FtpServer` but the opcodes, which a
    subclass supplies through :meth:`opcode_handlers`. Thread-safe."""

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
        self.jail = RootJail(self.root)
        self.max_file_bytes = int(max_file_bytes)
        self.max_write_sessions = int(max_write_sessions)
        self.max_entries = int(max_entries)
        self.session_timeout_s = float(session_timeout_s)
        self.write_allowed = write_allowed
        self.on_file_written = on_file_written
        self.clock = clock
        self.stats = FtpStats()
        self.sessions: dict[int, Session] = {}
        self._replies = ReplyCache()
        self._written: list[Path] = []  # notifications to deliver outside the lock
        self._lock = threading.RLock()
        self._handlers: dict[int, Handler] = self.opcode_handlers()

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
        cached = self._replies.get(sender, key)
        if cached is not None:
            self.stats.retransmitted += 1  # our reply was lost; do not act twice
            return cached
        reply = self._dispatch(req, sender).pack()
        self._replies.remember(sender, key, reply)
        return reply

    def _dispatch(self, req: FtpPayload, sender: Sender) -> FtpPayload:
        try:
            if req.size > MAX_DATA:  # PX4: "basic sanity checks; must validate length before use"
                raise Nak(ErrorCode.INVALID_DATA_SIZE)
            handler = self._handlers.get(req.opcode)
            if handler is None:
                raise Nak(ErrorCode.UNKNOWN_COMMAND)
            return handler(req, sender)
        except Nak as refusal:
            self.stats.naks[refusal.code.name] += 1
            log.debug("ftp: NAK %s to opcode %d: %s", refusal.code.name, req.opcode, refusal)
            return nak(req, refusal)

    def _deliver_written(self) -> None:
        with self._lock:
            paths, self._written = self._written, []
        for path in paths:
            try:
                self.on_file_written(path)
            except Exception:  # the daemon's business, not the protocol's
                log.exception("ftp: on_file_written(%s) failed", path)

    def _check_room(self, new_name: Path) -> None:
        self.jail.check_room(new_name, self.max_entries)

    def _check_writable(self) -> None:
        """NAK FileProtected while the daemon says no (a mission flying)."""
        try:
            reason = self.write_allowed()
        except Exception:  # fail closed
            log.exception("ftp: write_allowed() failed; refusing the write")
            reason = "write_allowed() failed"
        if reason:
            raise Nak(ErrorCode.FILE_PROTECTED, why=str(reason))

    # ------------------------------------------------------------------ sessions
    def _session_for(self, req: FtpPayload, sender: Sender, *, writing: bool | None = None) -> Session:
        session = owned_session(self.sessions, req.session, sender, writing=writing)
        session.last_activity = self.clock()
        return session

    def _new_session_id(self, writing: bool) -> int:
        return new_session_id(self.sessions, writing, self.max_write_sessions)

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
            self._replies.forget(session.owner)  # PX4 send(): _last_reply_valid = false
        self.stats.sessions_expired += len(expired)
        return len(expired)

    def _drop(self, session: Session) -> None:
        self.sessions.pop(session.id, None)
        session.discard()

    def opcode_handlers(self) -> dict[int, Handler]:
        """The handler of each opcode served (the subclass's)."""
        return {}
