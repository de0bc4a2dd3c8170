"""`companion upload MISSION.yaml --to URL [--start] [--key FILE]`: a mission to the daemon.

1. Validate locally, with the same errors as `companion validate` (exit 2).
2. Find the daemon: the first HEARTBEAT from a MAV_TYPE_ONBOARD_CONTROLLER, component 191, on
   ``URL`` (any pymavlink connection string: ``udpin:0.0.0.0:14550`` where the daemon's ``gcs``
   link sends, ``udpout:companion.local:14551``, ``tcp:...``).
3. Upload it by MAVLink FTP with a progress bar, and check the CRC32 of what the daemon stored.
4. Wait for the daemon's verdict (STATUSTEXT ``NAME: ready ...`` or ``NAME: invalid: ...``).
5. With ``--start``: MAV_CMD_MISSION_START, then the daemon's progress (each vehicle's phase,
   COMMAND_ACK progress) until it reports the mission done (exit 0) or failed (exit 1).

With ``--key``, everything is signed (MAVLink 2); a daemon with a key ignores unsigned uploads.
Exit codes: 0 done; 1 refused or failed (the daemon's reason printed); 2 bad usage or input.
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from companion.mission import MissionError, load_mission  # noqa: E402

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
DAEMON_COMPONENT_ID = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: This client's MAVLink identity: a ground station (MAV_COMP_ID_MISSIONPLANNER).
CLIENT_SYSTEM_ID, CLIENT_COMPONENT_ID = 255, 190
FIND_TIMEOUT_S = 10.0
VERDICT_TIMEOUT_S = 60.0
FLIGHT_TIMEOUT_S = 600.0


class UploadFailed(Exception):
    """Refused or failed; the message is the reason, for the user."""


@dataclass
class TextAssembler:
    """Reassembles STATUSTEXT chunks (MAVLink 2 ``id`` / ``chunk_seq``) into whole texts."""

    parts: dict[int, list[str]] = field(default_factory=dict)

    def feed(self, msg) -> str | None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
        text_id = getattr(msg, "id", 0) or 0
        if text_id == 0:
            return text
        chunks = self.parts.setdefault(text_id, [])
        chunks.append(text)
        if len(text) < 50:  # the last chunk is the short one
            return "".join(self.parts.pop(text_id))
        return None


class DaemonSession:
    """One connection to the daemon's ground-station link."""

    def __init__(self, url: str, key: bytes | None, say: Callable[[str], None]) -> None:
        self.say = say
        self.conn = mavutil.mavlink_connection(
            url, source_system=CLIENT_SYSTEM_ID, source_component=CLIENT_COMPONENT_ID, dialect="ardupilotmega"
        )
        if key is not None:
            # Heartbeats are heard whatever their signature (to find the daemon and say "wrong
            # key?" rather than "nobody there"); everything else must verify.
            self.conn.setup_signing(
                key,
                sign_outgoing=True,
                allow_unsigned_callback=lambda _m, msg_id: msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT,
            )
        self.texts = TextAssembler()
        self.system_id: int | None = None
        # Every STATUSTEXT the daemon sends, also while pymavlink's FTP client owns the
        # connection (it discards what it does not need): the reasons for refusals.
        # Every STATUSTEXT and COMMAND_ACK from the daemon is caught by a message hook, also
        # while pymavlink's FTP client owns the connection (it discards what it does not need):
        # a verdict or a refusal that arrives during an upload is never lost.
        self.refusals: list[str] = []
        self._events: deque[tuple] = deque()
        self.conn.message_hooks.append(self._watch)

    def _watch(self, _conn, msg) -> None:
        mtype = msg.get_type()
        if (
            mtype not in ("STATUSTEXT", "COMMAND_ACK")
            or msg.get_srcComponent() != DAEMON_COMPONENT_ID
            or (self.system_id is not None and msg.get_srcSystem() != self.system_id)
        ):
            return
        if mtype == "COMMAND_ACK":
            # only acks to us: one meant for another ground station (a second starter's
            # TEMPORARILY_REJECTED) says nothing about our command
            if msg.target_system in (0, CLIENT_SYSTEM_ID) and msg.target_component in (
                0,
                CLIENT_COMPONENT_ID,
            ):
                self._events.append(("ack", msg))
            return
        text = self.texts.feed(msg)
        if text is not None:
            self._events.append(("text", text))
            if "refused" in text:
                self.refusals.append(text)

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def find_daemon(self, timeout: float = FIND_TIMEOUT_S) -> int:
        deadline = time.monotonic() + timeout
        next_beat = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_beat:  # a udpout daemon link learns our address from this
                self.heartbeat()
                next_beat = time.monotonic() + 1.0
            msg = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if (
                msg is not None
                and msg.get_srcComponent() == DAEMON_COMPONENT_ID
                and msg.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
            ):
                self.system_id = msg.get_srcSystem()
                return self.system_id
        raise UploadFailed(f"no companion daemon heard within {timeout:g} s (a HEARTBEAT from component 191)")

    def next_event(self, timeout: float):
        """The next STATUSTEXT (reassembled) or COMMAND_ACK from the daemon: ("text", str) or
        ("ack", msg), or None."""
        deadline = time.monotonic() + timeout
        while True:
            if self._events:
                return self._events.popleft()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.conn.recv_match(blocking=True, timeout=min(left, 0.1))  # drives the hook

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.system_id, DAEMON_COMPONENT_ID, command, 0, *p)


def _progress_bar(done: int, total: int) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    print(
        f"\r  upload [{'#' * filled}{'.' * (width - filled)}] {done}/{total} bytes",
        end="",
        file=sys.stderr,
        flush=True,
    )
    if done >= total:
        print(file=sys.stderr)


def upload_mission(
    path: Path,
    url: str,
    start: bool,
    key: bytes | None,
    say: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
) -> None:
    """Steps 2-5 of the module docstring; raises UploadFailed with the reason."""
    from companion.mavlink.ftp_client import FtpError, upload

    session = DaemonSession(url, key, say)
    try:
        system_id = session.find_daemon()
        say(f"daemon: system {system_id}, component {DAEMON_COMPONENT_ID}")
        name = path.name
        try:
            crc = upload(session.conn, path, name, system_id, DAEMON_COMPONENT_ID, progress=_progress_bar)
        except FtpError as err:
            why = f" (daemon: {session.refusals[-1]})" if session.refusals else ""
            if err.reason == "RemoteReplyTimeout" or any("signed" in r for r in session.refusals):
                why += (
                    "; the daemon may require signing: give its key with --key"
                    if key is None
                    else "; is --key the daemon's key?"
                )
            raise UploadFailed(f"upload refused: {err}{why}") from None
        say(f"stored {name}, CRC32 {crc:08x} verified")
        _wait_verdict(session, name)
        if start:
            _start_and_follow(session)
    finally:
        session.close()


def _wait_verdict(session: DaemonSession, name: str) -> None:
    deadline = time.monotonic() + VERDICT_TIMEOUT_S
    while time.monotonic() < deadline:
        event = session.next_event(deadline - time.monotonic())
        if event is None:
            break
        kind, value = event
        if kind != "text" or not value.startswith(f"{name}: "):
            continue
        verdict = value[len(name) + 2 :]
        session.say(f"daemon: {value}")
        if verdict.startswith("ready"):
            return
        if verdict.startswith(("invalid", "rejected")):
            raise UploadFailed(f"the daemon refused {name}: {verdict}")
    raise UploadFailed(f"no verdict on {name} from the daemon within {VERDICT_TIMEOUT_S:g} s")


def _start_and_follow(session: DaemonSession) -> None:
    session.command(mav.MAV_CMD_MISSION_START)
    last_text = ""
    acked = False
    sent_at = time.monotonic()
    deadline = sent_at + FLIGHT_TIMEOUT_S
    while time.monotonic() < deadline:
        event = session.next_event(1.0)
        if event is None:
            if not acked and time.monotonic() - sent_at > 1.0:  # lost: ask again
                session.command(mav.MAV_CMD_MISSION_START)
                sent_at = time.monotonic()
            continue
        kind, value = event
        if kind == "text":
            last_text = value
            session.say(f"daemon: {value}")
            continue
        if value.command != mav.MAV_CMD_MISSION_START:
            continue
        acked = True
        if value.result == mav.MAV_RESULT_IN_PROGRESS:
            print(f"\r  mission progress {value.progress:3d} %", end="", file=sys.stderr, flush=True)
        elif value.result == mav.MAV_RESULT_ACCEPTED:
            print(file=sys.stderr)
            session.say("mission done: every vehicle at its goal, holding")
            return
        else:
            # the daemon's reason comes as STATUSTEXT just before or after a refusal
            follow = session.next_event(0.5)
            if follow is not None and follow[0] == "text":
                last_text = follow[1]
            result = mav.enums["MAV_RESULT"][value.result].name
            raise UploadFailed(f"mission failed ({result}): {last_text}")
    raise UploadFailed(f"no end of mission reported within {FLIGHT_TIMEOUT_S:g} s")


def main(argv: list[str] | None = None) -> int:
    import argparse

    from companion.daemon.config import read_signing_key

    parser = argparse.ArgumentParser(prog="companion upload", description=__doc__.splitlines()[0])
    parser.add_argument("mission", type=Path, help="mission YAML file")
    parser.add_argument("--to", required=True, metavar="URL", help="pymavlink URL of the daemon's gcs link")
    parser.add_argument("--start", action="store_true", help="start it and follow it until done or failed")
    parser.add_argument("--key", type=Path, metavar="FILE", help="MAVLink 2 signing key (64 hex digits)")
    args = parser.parse_args(argv)
    try:
        load_mission(args.mission)
    except MissionError as err:
        print(err, file=sys.stderr)
        return EXIT_BAD_INPUT
    key = None
    if args.key is not None:
        try:
            key = read_signing_key(args.key)
        except ValueError as err:
            print(f"{args.key}: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        upload_mission(args.mission, args.to, args.start, key)
    except UploadFailed as err:
        print(f"companion upload: {err}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as err:
        print(f"companion upload: cannot open {args.to}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK
