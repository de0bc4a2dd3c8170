"""Reply payloads (ACK / NAK, PX4's echo rules) and the per-sender cache of the last reply,
which answers a repeated request without acting twice."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

from ..ftp_protocol import ErrorCode, FtpPayload, Opcode
from .nak import Nak
from .sessions import Sender

REPLY_CACHE_SENDERS = 32  # senders whose last reply is kept for retransmission


def ack(
    req: FtpPayload, data: bytes = b"", *, session: int | None = None, burst_complete: int = 0
) -> FtpPayload:
    """The ACK of ``req``: seq + 1, session and offset echoed (unless ``session`` is given)."""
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


def nak(req: FtpPayload, refusal: Nak) -> FtpPayload:
    """The NAK of ``req``: the error code in data[0], errno in data[1] for FailErrno."""
    data = bytes([refusal.code]) + (
        bytes([refusal.errno & 0xFF]) if refusal.code == ErrorCode.FAIL_ERRNO else b""
    )
    return FtpPayload(
        seq_number=(req.seq_number + 1) & 0xFFFF,
        session=req.session,
        opcode=Opcode.NAK,
        size=len(data),
        req_opcode=req.opcode & 0xFF,
        offset=req.offset,
        data=data,
    )


@dataclass
class _CachedReply:
    request: bytes  # header + data[:size] of the request answered
    reply: bytes


class ReplyCache:
    """The last reply to each of the ``REPLY_CACHE_SENDERS`` most recent senders."""

    def __init__(self) -> None:
        self._replies: OrderedDict[Sender, _CachedReply] = OrderedDict()

    def get(self, sender: Sender, key: bytes) -> bytes | None:
        """The reply already sent to ``sender`` for the byte-identical request ``key``."""
        cached = self._replies.get(sender)
        return cached.reply if cached is not None and cached.request == key else None

    def remember(self, sender: Sender, key: bytes, reply: bytes) -> None:
        self._replies[sender] = _CachedReply(key, reply)
        self._replies.move_to_end(sender)
        while len(self._replies) > REPLY_CACHE_SENDERS:
            self._replies.popitem(last=False)

    def forget(self, sender: Sender) -> None:
        self._replies.pop(sender, None)
