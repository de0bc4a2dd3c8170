"""A MAVLink 2 connection to any endpoint pymavlink accepts, with a reader thread.

The daemon talks to autopilots over whatever the hardware offers: ``udpin:0.0.0.0:14540``
(PX4 SITL's API port), ``tcp:127.0.0.1:5760`` (ArduPilot SITL), ``/dev/ttyACM0,921600`` (a
serial link). :class:`MavConnection` opens it with ``pymavlink.mavutil`` (ardupilotmega
dialect, MAVLink 2) and adds what flight software needs around it:

* one reader thread that hands every decoded message to a callback; an exception in the
  callback is counted and logged once per message type, and the reader goes on — one bad
  message never stops a link;
* every message in and out recorded to a shared ``.tlog``, one record per message (a datagram
  carrying several packets is split, so ``mavutil`` reads the log back message by message);
* a send lock, so several threads may send;
* counters (:class:`ConnectionStats`).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Optional

os.environ.setdefault("MAVLINK20", "1")  # mavutil reads this when it loads the dialect

from pymavlink import mavutil  # noqa: E402

from .tlog import TlogWriter  # noqa: E402

log = logging.getLogger("companion.mavlink")

MessageHandler = Callable[[object], None]


@dataclass
class ConnectionStats:
    messages_in: int = 0
    messages_out: int = 0
    bad_data: int = 0  # undecodable bytes, bad CRC, bad signature
    handler_errors: Counter = field(default_factory=Counter)  # by message type
    reader_errors: int = 0  # exceptions from the transport / parser
    last_message: float = 0.0  # time.monotonic() of the last good message


class MavConnection:
    """One MAVLink link opened from a pymavlink URL (see module docstring)."""

    def __init__(self, url: str, *, source_system: int, source_component: int,
                 on_message: MessageHandler, tlog: Optional[TlogWriter] = None,
                 name: str = "") -> None:
        self.url = url
        self.name = name or url
        self.stats = ConnectionStats()
        self._on_message = on_message
        #: Called with each BAD_DATA pseudo-message (bad CRC, refused signature), if set.
        self.on_bad_data: Optional[MessageHandler] = None
        self._tlog = tlog
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._reported_errors: set = set()
        self.conn = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=source_component,
            dialect="ardupilotmega", robust_parsing=True, autoreconnect=False)
        # No autoreconnect: pymavlink reconnects a TCP link inside send(), blocking the caller
        # (the executor, streaming every vehicle) for seconds. A dropped link is a lost link.
        self.conn.mav.set_send_callback(self._sent)
        self._thread = threading.Thread(target=self._reader, name=f"mav-{self.name}", daemon=True)

    @property
    def mav(self):
        """pymavlink's ``MAVLink`` object (encoders ``*_encode``, signing state)."""
        return self.conn.mav

    def start(self) -> "MavConnection":
        self._thread.start()
        return self

    # ------------------------------------------------------------------ signing
    def enable_signing(self, key: bytes, allow_unsigned: Callable[[int], bool]) -> None:
        """MAVLink 2 signing with pymavlink's own implementation: everything sent is signed;
        a received message whose signature is missing or wrong is dropped unless
        ``allow_unsigned(message_id)`` says it may pass unsigned; replays (a timestamp not
        newer than the last one of its (link id, system, component) stream) fail the
        signature check. Counters: :attr:`signing_stats`."""
        if len(key) != 32:
            raise ValueError("MAVLink 2 signing keys are 32 bytes")
        self.conn.setup_signing(key, sign_outgoing=True,
                                allow_unsigned_callback=lambda _mav, msg_id: bool(allow_unsigned(msg_id)))

    @property
    def signing_stats(self) -> dict:
        s = self.conn.mav.signing
        return {"good": s.goodsig_count, "bad": s.badsig_count, "unsigned_accepted": s.unsigned_count,
                "rejected": s.reject_count}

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
        if self._tlog is not None:
            self._tlog.write(bytes(msg.get_msgbuf()))

    # ------------------------------------------------------------------ receiving
    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception as err:  # transport or parser trouble: count, go on
                if self._stop.is_set():
                    return
                self.stats.reader_errors += 1
                self._report_once("reader", f"{self.name}: receive error: {err!r}")
                time.sleep(0.05)
                continue
            if msg is None:
                continue
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.stats.bad_data += 1
                if self.on_bad_data is not None:  # e.g. to count refused signatures
                    try:
                        self.on_bad_data(msg)
                    except Exception:
                        self._report_once("bad_data_handler", f"{self.name}: bad-data handler failed")
                continue
            self.stats.messages_in += 1
            self.stats.last_message = time.monotonic()
            if self._tlog is not None:
                self._tlog.write(bytes(msg.get_msgbuf()))
            try:
                self._on_message(msg)
            except Exception:
                self.stats.handler_errors[mtype] += 1
                if mtype not in self._reported_errors:
                    self._reported_errors.add(mtype)
                    log.exception("%s: error handling %s (counted; further ones not logged)",
                                  self.name, mtype)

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
