"""A MAVLink 2 endpoint on a UDP socket, with optional impairments and .tlog recording.

The link owns one non-blocking UDP socket bound to a local address and sends to a remote
address. ``follow_sender`` says whether that address changes when datagrams arrive:

* ``"first"`` (default): the first sender heard becomes the remote and stays it, as PX4's
  mavlink_receiver does (``get_client_source_initialized``). A client may listen on the
  port the vehicle sends to, or send first from any port and be answered there; a second
  client talking to the same port later does not steal the telemetry from the first.
* ``"last"``: reply to whoever sent last (``True`` means this too).
* ``"never"``: keep the configured remote (``False`` means this too).

Encoding and decoding use pymavlink's generated MAVLink 2 code (ardupilotmega dialect, a
superset of common). The pymavlink ``MAVLink`` object is exposed as :attr:`UdpLink.mav`, so
MAVLink 2 signing can be switched on with :meth:`UdpLink.enable_signing` (or directly on
``mav.signing``) without changing the link.

The link does not own a thread: the caller polls it (``select`` on :meth:`fileno`, then
:meth:`receive`; and :meth:`service` for delayed datagrams, see :meth:`next_deadline`).

With ``batch_bytes`` > 0, sent packets are packed into one datagram until it would exceed
that size or :meth:`flush` is called; PX4 does the same on UDP links, and every MAVLink
parser (MAVSDK, pymavlink, QGC) accepts several packets per datagram.
"""

from __future__ import annotations

import random
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .impairment import NO_IMPAIRMENT, DelayLine, Impairment
from .tlog import TlogWriter

Address = tuple[str, int]
MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message  # pymavlink is untyped: Any to mypy

_MAX_DATAGRAM = 65535


@dataclass
class LinkStats:
    datagrams_out: int = 0
    datagrams_in: int = 0
    messages_out: int = 0
    messages_in: int = 0
    dropped_out: int = 0  # by the impairment
    dropped_in: int = 0  # by the impairment
    send_errors: int = 0  # socket errors (e.g. nobody listening yet)
    no_peer: int = 0  # messages discarded because no remote address is known
    bad_data: int = 0  # undecodable bytes / bad CRC / bad signature


class _MavWriter:
    """File-like sink that pymavlink's ``MAVLink.send`` writes encoded packets into."""

    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._emit(bytes(buf))


class UdpLink:
    """One MAVLink 2 UDP endpoint (see module docstring)."""

    def __init__(
        self,
        bind: Address = ("127.0.0.1", 0),
        remote: Address | None = None,
        *,
        source_system: int,
        source_component: int,
        outbound: Impairment = NO_IMPAIRMENT,
        inbound: Impairment = NO_IMPAIRMENT,
        follow_sender: bool | str = "first",
        tlog: TlogWriter | None = None,
        rng: random.Random | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str = "",
        batch_bytes: int = 0,
    ) -> None:
        self.name = name or f"udp:{bind[0]}:{bind[1]}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        try:
            self._sock.bind(bind)
        except OSError:
            self._sock.close()
            raise
        self.remote: Address | None = remote
        if follow_sender is True:
            follow_sender = "last"
        elif follow_sender is False:
            follow_sender = "never"
        if follow_sender not in ("first", "last", "never"):
            raise ValueError(f"follow_sender must be 'first', 'last' or 'never', not {follow_sender!r}")
        self.follow_sender: str = follow_sender
        self._peer_locked = False  # "first": a sender has been adopted
        self.tlog = tlog
        self.stats = LinkStats()
        self._clock = clock
        rng = rng or random.Random()
        self._out: DelayLine[bytes] = DelayLine(outbound, random.Random(rng.random()))
        self._in: DelayLine[bytes] = DelayLine(inbound, random.Random(rng.random()))
        self._send_lock = threading.RLock()
        self._batch_bytes = int(batch_bytes)
        self._pending = bytearray()
        self.mav = mavlink2.MAVLink(_MavWriter(self), srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self._closed = False

    # ------------------------------------------------------------------ properties
    @property
    def local_address(self) -> Address:
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def source_system(self) -> int:
        return self.mav.srcSystem

    def fileno(self) -> int:
        return self._sock.fileno()

    # ------------------------------------------------------------------ signing
    def enable_signing(
        self,
        secret_key: bytes,
        link_id: int = 0,
        sign_outgoing: bool = True,
        allow_unsigned: Callable[[object, int], bool] | None = None,
        initial_timestamp: int | None = None,
    ) -> None:
        """Switch on MAVLink 2 signing for this link (32-byte key)."""
        if len(secret_key) != 32:
            raise ValueError("MAVLink 2 signing keys are 32 bytes")
        if initial_timestamp is None:
            # 10 microsecond units since 1 Jan 2015, as the MAVLink spec defines.
            initial_timestamp = int((time.time() - 1420070400) * 1e5)
        signing = self.mav.signing
        signing.secret_key = bytes(secret_key)
        signing.link_id = link_id
        signing.timestamp = initial_timestamp
        signing.sign_outgoing = sign_outgoing
        signing.allow_unsigned_callback = allow_unsigned

    def set_impairment(self, outbound: Impairment | None = None, inbound: Impairment | None = None) -> None:
        """Change the impairment of either direction while running (e.g. loss=1.0: a cut link)."""
        with self._send_lock:
            if outbound is not None:
                self._out.impairment = outbound
            if inbound is not None:
                self._in.impairment = inbound

    # ------------------------------------------------------------------ sending
    def send(self, msg: MAVLinkMessage) -> None:
        """Encode (sequence number, signature) and send one message."""
        with self._send_lock:
            self.mav.send(msg)
        self.stats.messages_out += 1

    def _emit(self, packet: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(packet)
        if self.remote is None:
            self.stats.no_peer += 1
            return
        if self._batch_bytes > 0:
            if self._pending and len(self._pending) + len(packet) > self._batch_bytes:
                self._flush_locked()
            self._pending += packet
            return
        self._datagram(packet)

    def flush(self) -> None:
        """Send the datagram being batched, if any."""
        if self._pending:
            with self._send_lock:
                self._flush_locked()

    def _flush_locked(self) -> None:
        data, self._pending = bytes(self._pending), bytearray()
        if data:
            self._datagram(data)

    def _datagram(self, data: bytes) -> None:
        passed = self._out.push(data, self._clock())
        if passed is not None:
            self._sendto(passed)
        else:
            self.stats.dropped_out = self._out.dropped

    def _sendto(self, packet: bytes) -> None:
        if self.remote is None or self._closed:
            return
        try:
            self._sock.sendto(packet, self.remote)
            self.stats.datagrams_out += 1
        except OSError:
            # ECONNREFUSED from an earlier ICMP "port unreachable" (nobody listening yet),
            # or a full buffer: UDP is lossy anyway, count it and go on.
            self.stats.send_errors += 1

    # ------------------------------------------------------------------ receiving
    def receive(self) -> list[MAVLinkMessage]:
        """Drain the socket; return the messages that are due (impairment permitting)."""
        now = self._clock()
        out: list[MAVLinkMessage] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # Linux reports an ICMP "port unreachable" for an earlier sendto here.
                continue
            except OSError:
                break
            self.stats.datagrams_in += 1
            self._track_sender((addr[0], addr[1]))
            passed = self._in.push(data, now)
            if passed is not None:
                out.extend(self._decode(passed))
        self.stats.dropped_in = self._in.dropped
        return out

    def _track_sender(self, addr: Address) -> None:
        if self.follow_sender == "last" or (self.follow_sender == "first" and not self._peer_locked):
            self.remote = addr
            self._peer_locked = True

    def service(self) -> list[MAVLinkMessage]:
        """Release delayed datagrams of both directions; return inbound messages now due."""
        now = self._clock()
        for packet in self._out.pop_due(now):
            self._sendto(packet)
        out: list[MAVLinkMessage] = []
        for data in self._in.pop_due(now):
            out.extend(self._decode(data))
        return out

    def next_deadline(self) -> float | None:
        """Clock time of the next delayed datagram, if any is queued."""
        a, b = self._out.next_release(), self._in.next_release()
        if a is None:
            return b
        if b is None:
            return a
        return min(a, b)

    def _decode(self, data: bytes) -> list[MAVLinkMessage]:
        # A datagram may carry several packets (PX4, ArduPilot and this simulator batch):
        # the tlog gets one record per decoded message, which is what tlog readers expect.
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.stats.bad_data += 1
            msgs = None
        self._end_of_datagram()
        if not msgs:
            return []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats.bad_data += 1
            else:
                good.append(m)
                if self.tlog is not None:
                    self.tlog.write(m.get_msgbuf())
        self.stats.messages_in += len(good)
        return good

    def _end_of_datagram(self) -> None:
        """Forget a partial packet at the end of a datagram. Every MAVLink sender on UDP (PX4,
        ArduPilot, MAVSDK, pymavlink) puts whole packets in a datagram, so what is left is a
        truncated packet or a lying length field; kept, it would swallow the packets of the
        next datagrams while the parser waits for the bytes it promised."""
        mav = self.mav
        if mav.buf_len() > 0:
            self.stats.bad_data += 1
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> UdpLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"UdpLink({self.name}, local={self.local_address}, remote={self.remote})"
