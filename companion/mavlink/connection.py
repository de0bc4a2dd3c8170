"""A MAVLink 2 connection to any endpoint pymavlink accepts, with a reader thread.

The daemon talks to autopilots over whatever the hardware offers: ``udpin:0.0.0.0:14540``
(PX4 SITL's API port), ``tcp:127.0.0.1:5760`` (ArduPilot SITL), ``/dev/ttyACM0,921600`` (a
serial link). :class:`MavConnection` opens it with ``pymavlink.mavutil`` (ardupilotmega
dialect, MAVLink 2) and adds what flight software needs around it:

* one reader thread that hands every decoded message to a callback; an exception in the
  callback (or anywhere in handling one message) is counted and logged once per message type,
  and the reader goes on — one bad message never stops a link;
* input that is not a good message is refused, counted per kind (:attr:`ConnectionStats.refused`:
  bad prefix, bad CRC, bad length, bad signature, unknown message id, ...) and logged once per
  kind; unknown message ids (pymavlink checks neither their CRC nor their signature) are
  recorded in the ``.tlog`` but never handed to the callback;
* every packet already in the parser's buffer is parsed before the next datagram is read
  (pymavlink parses one packet per datagram read, so datagrams packed with many small
  packets would otherwise grow its buffer without bound and delay every real message behind
  the backlog);
* on UDP, a packet ends with its datagram: what is left of an incomplete packet when the next
  datagram arrives is dropped (counted as "truncated packet"). pymavlink parses UDP as one byte
  stream, so a two-byte datagram announcing a 255-byte packet would swallow the next real
  packets; sent a few hundred times a second, it blinds the daemon to its vehicle. No MAVLink
  sender splits a packet over datagrams;
* MAVLink 2 signing with pymavlink's implementation, except that a stream's replay timestamp
  is advanced only by a correctly signed message (pymavlink advances it before checking the
  signature, so one forged packet with a far-future timestamp locks the real sender out);
* every message in and out recorded to a shared ``.tlog``, one record per message (a datagram
  carrying several packets is split, so ``mavutil`` reads the log back message by message);
* a send lock, so several threads may send;
* counters (:class:`ConnectionStats`).
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
import time
import types
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # mavutil reads this when it loads the dialect

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as _mavlink  # noqa: E402

from .tlog import TlogWriter  # noqa: E402

log = logging.getLogger("companion.mavlink")

MessageHandler = Callable[[object], None]


#: Kinds of refused input, from pymavlink's BAD_DATA reasons (matched by prefix, lower case).
_BAD_DATA_KINDS = (
    ("bad prefix", "bad prefix"),
    ("invalid mavlink crc", "bad CRC"),
    ("invalid mavlink message length", "bad length"),
    ("invalid incompat_flags", "bad incompat_flags"),
    ("invalid signature", "bad signature"),
    ("unable to unpack", "undecodable"),
    ("bad message of type", "undecodable"),
    ("unable to instantiate", "undecodable"),
)
UNKNOWN_MESSAGE = "unknown message id"
TRUNCATED = "truncated packet"


def bad_data_kind(reason: str) -> str:
    """The kind of a BAD_DATA reason (a bounded set: counters keyed by it stay small)."""
    text = str(reason).lower()
    for prefix, kind in _BAD_DATA_KINDS:
        if text.startswith(prefix):
            return kind
    return "bad data"


@dataclass
class ConnectionStats:
    messages_in: int = 0  # good messages handed to the callback
    messages_out: int = 0
    bad_data: int = 0  # undecodable bytes, bad CRC, bad signature
    refused: Counter = field(default_factory=Counter)  # by kind: bad_data_kind(), UNKNOWN_MESSAGE
    handler_errors: Counter = field(default_factory=Counter)  # by message type
    reader_errors: int = 0  # exceptions from the transport / parser
    last_message: float = 0.0  # time.monotonic() of the last good message


class MavConnection:
    """One MAVLink link opened from a pymavlink URL (see module docstring).

    ``udp_client_timeout_s`` (``udpin`` links only, 0 = never): pymavlink sends to every
    address a ``udpin`` link has ever heard from; with a timeout, an address silent for that
    long is forgotten while others remain, so senders that came and went (a fuzzer, a spoofer
    hopping source ports) do not pile up. Right for an autopilot, which streams; not for a
    ground station, which may only listen for minutes.
    """

    def __init__(
        self,
        url: str,
        *,
        source_system: int,
        source_component: int,
        on_message: MessageHandler,
        tlog: TlogWriter | None = None,
        name: str = "",
        udp_client_timeout_s: float = 0.0,
    ) -> None:
        self.url = url
        self.name = name or url
        self.stats = ConnectionStats()
        self._on_message = on_message
        #: Called with each BAD_DATA pseudo-message (bad CRC, refused signature), if set.
        self.on_bad_data: MessageHandler | None = None
        self._tlog = tlog
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._reported_errors: set = set()
        self.conn = mavutil.mavlink_connection(
            url,
            source_system=source_system,
            source_component=source_component,
            dialect="ardupilotmega",
            robust_parsing=True,
            autoreconnect=False,
        )
        # No autoreconnect: pymavlink reconnects a TCP link inside send(), blocking the caller
        # (the executor, streaming every vehicle) for seconds. A dropped link is a lost link.
        self.conn.mav.set_send_callback(self._sent)
        if isinstance(self.conn, mavutil.mavudp):
            if udp_client_timeout_s > 0 and self.conn.udp_server:
                self.conn.timeout = float(udp_client_timeout_s)  # mavudp.write() forgets silent clients
            self._read_datagram = self.conn.recv
            self.conn.recv = self._recv_datagram  # mavudp.recv_msg() reads through self.recv
        self._thread = threading.Thread(target=self._reader, name=f"mav-{self.name}", daemon=True)

    @property
    def mav(self):
        """pymavlink's ``MAVLink`` object (encoders ``*_encode``, signing state)."""
        return self.conn.mav

    def start(self) -> MavConnection:
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        """The reader thread is running (it only ends at :meth:`close`)."""
        return self._thread.is_alive()

    # ------------------------------------------------------------------ signing
    def enable_signing(self, key: bytes, allow_unsigned: Callable[[int], bool]) -> None:
        """MAVLink 2 signing with pymavlink's own implementation: everything sent is signed;
        a received message whose signature is missing or wrong is dropped unless
        ``allow_unsigned(message_id)`` says it may pass unsigned; replays (a timestamp not
        newer than the last one of its (link id, system, component) stream) fail the
        signature check."""
        if len(key) != 32:
            raise ValueError("MAVLink 2 signing keys are 32 bytes")
        self.conn.setup_signing(
            key, sign_outgoing=True, allow_unsigned_callback=lambda _mav, msg_id: bool(allow_unsigned(msg_id))
        )
        # decode() calls self.check_signature: an instance attribute replaces pymavlink's.
        self.conn.mav.check_signature = types.MethodType(_check_signature, self.conn.mav)

    # ------------------------------------------------------------------ sending
    def send(self, msg) -> None:
        """Encode and send one message (thread-safe). Transport errors are counted, not raised:
        a link that is down is the monitors' business, not the sender's."""
        with self._send_lock:
            try:
                self.conn.mav.send(msg)
            except OSError as err:
                self._report_once("send", f"{self.name}: send failed: {err}")

    def _sent(self, msg, *args, **kwargs) -> None:
        self.stats.messages_out += 1
        self._record(msg)

    def _record(self, msg) -> None:
        if self._tlog is None:
            return
        try:
            self._tlog.write(bytes(msg.get_msgbuf()))
        except Exception as err:  # a full disk must not stop the link it records
            self._report_once("tlog", f"{self.name}: tlog write failed: {err!r}")

    # ------------------------------------------------------------------ receiving
    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
                while msg is not None:
                    self._dispatch(msg)
                    msg = self._buffered()
            except Exception as err:  # transport or parser trouble: count, go on
                if self._stop.is_set():
                    return
                self.stats.reader_errors += 1
                self._report_once("reader", f"{self.name}: receive error: {err!r}")
                if isinstance(err, OSError):
                    time.sleep(0.05)  # a transport that is down: do not spin

    def _recv_datagram(self, n=None):
        """mavudp.recv with packets ending at datagram boundaries (see module docstring)."""
        data = self._read_datagram(n)
        if data:
            mav_ = self.conn.mav
            if mav_.buf_len() > 0:
                self.stats.bad_data += 1
                self.stats.refused[TRUNCATED] += 1
                if self.stats.refused[TRUNCATED] == 1:
                    log.warning(
                        "%s: refused input (%s): %d bytes (counted per kind; further ones not logged)",
                        self.name,
                        TRUNCATED,
                        mav_.buf_len(),
                    )
                mav_.buf = bytearray()
                mav_.buf_index = 0
                mav_.expected_length = _mavlink.HEADER_LEN_V1 + 2  # the parser's initial state
                mav_.have_prefix_error = False
        return data

    def _buffered(self):
        """The next packet already in pymavlink's buffer (None if there is no whole one): what
        ``recv_msg`` would return on a later call, without reading another datagram first."""
        mav_ = self.conn.mav
        if mav_.buf_len() == 0:
            return None
        msg = mav_.parse_char(b"")
        if msg is not None:
            self.conn.post_message(msg)
        return msg

    def _dispatch(self, msg) -> None:
        """Count, log and hand on one parsed message. Never raises: whatever goes wrong with one
        message (the callback, the tlog) is counted and logged once per message type."""
        mtype = "?"
        try:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.stats.bad_data += 1
                self._refuse(bad_data_kind(getattr(msg, "reason", "")), msg)
                if self.on_bad_data is not None:  # e.g. to count refused signatures
                    self.on_bad_data(msg)
                return
            self._record(msg)
            if mtype.startswith("UNKNOWN_"):
                # Another dialect's message, or bytes that happen to look like one: pymavlink
                # checks neither CRC nor signature for ids it does not know. Logged, not used.
                self._refuse(UNKNOWN_MESSAGE, msg)
                return
            self.stats.messages_in += 1
            self.stats.last_message = time.monotonic()
            self._on_message(msg)
        except Exception:
            self.stats.handler_errors[mtype] += 1
            if mtype not in self._reported_errors:
                self._reported_errors.add(mtype)
                log.exception("%s: error handling %s (counted; further ones not logged)", self.name, mtype)

    def _refuse(self, kind: str, msg) -> None:
        self.stats.refused[kind] += 1
        if self.stats.refused[kind] == 1:
            detail = getattr(msg, "reason", "") or msg.get_type()
            log.warning(
                "%s: refused input (%s): %s (counted per kind; further ones not logged)",
                self.name,
                kind,
                str(detail)[:120],
            )

    def _report_once(self, kind: str, text: str) -> None:
        if kind not in self._reported_errors:
            self._reported_errors.add(kind)
            log.warning("%s (further ones not logged)", text)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        try:
            self.conn.close()
        except OSError:
            pass

    def __repr__(self) -> str:
        return f"MavConnection({self.name})"


def _check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
    """pymavlink's ``MAVLink.check_signature`` (same rules: a stream is (link id, system,
    component); its timestamps must increase; a new stream may be at most a minute behind ours),
    except that the stream's timestamp is stored only once the signature has matched.
    pymavlink stores it first, so a single forged packet carrying the real sender's ids and a
    far-future timestamp makes every later genuine message of that sender a "replay"."""
    signing = self.signing
    link_id = msgbuf[-13]
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    stream_key = (link_id, srcSystem, srcComponent)
    last = signing.stream_timestamps.get(stream_key)
    if last is not None:
        if timestamp <= last:
            return False  # a replay (or out of order)
    elif timestamp + 6000 * 1000 < signing.timestamp:  # 10 us units: a minute behind
        return False
    digest = hashlib.new("sha256")
    digest.update(signing.secret_key)
    digest.update(msgbuf[:-6])
    if digest.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    signing.stream_timestamps[stream_key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True
