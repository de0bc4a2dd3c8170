"""The daemon's ground-station link: mission upload (MAVLink FTP), mission commands, status.

Commands are COMMAND_LONG to component 191, each a standard MAV_CMD, so MAVProxy or any
ground station can drive the daemon:

================================  ==========================  ===================================
command                           params                      effect / COMMAND_ACK
================================  ==========================  ===================================
MAV_CMD_MISSION_START (300)       —                           fly the selected mission: IN_PROGRESS
                                                              with progress 0..100, then ACCEPTED
                                                              (at the goal, holding) or FAILED
MAV_CMD_DO_PAUSE_CONTINUE (193)   param1 = 0 (pause)          abort: every vehicle holds, lands
                                                              after hold_then_land_s
MAV_CMD_NAV_LAND (21)             —                           land every vehicle of the mission
MAV_CMD_DO_SET_MISSION_CURRENT    param1 = index in the        select a stored, planned mission
(224)                             sorted mission_dir listing
MAV_CMD_REQUEST_MESSAGE (512)     param1 = 253 (STATUSTEXT)   a STATUSTEXT with the daemon's status
================================  ==========================  ===================================

Refusals: TEMPORARILY_REJECTED while a mission flies (start, select), DENIED when there is
nothing to act on, UNSUPPORTED for anything else; the reason follows as STATUSTEXT.

Signing: with a key, everything sent is signed and every message but HEARTBEAT and
RADIO_STATUS must arrive correctly signed (pymavlink's check, which also rejects replays per
(link id, system, component) stream); refused ones are counted and logged, never acted on.

Bounds, so that no input can exhaust the companion: the FTP server's (file size, number of
files, sessions, see :mod:`companion.mavlink.ftp`); arrived missions are validated and planned
by one worker, one at a time, from a queue of at most ``MAX_QUEUED_INTAKES`` file names (a name
already queued is not queued twice; beyond, the upload is stored but not planned, and the
uploader is told). Commands whose parameter is not a whole finite number where one is needed
are refused (DENIED / UNSUPPORTED), never rounded. Refusals are counted per kind in
:attr:`GroundLink.refusals` and logged once per kind.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.connection import MavConnection
from companion.mavlink.ftp import FtpEndpoint, FtpServer
from companion.mission.limits import MAX_FILE_BYTES

from .config import DAEMON_COMPONENT_ID
from .executor import MissionState

if TYPE_CHECKING:  # the daemon's own module imports this one
    from companion.mavlink.tlog import TlogWriter
    from companion.mission.model import Mission
    from companion.plan.planner import Plan

    from .config import DaemonConfig
    from .events import EventLog
    from .missions import MissionStore
    from .service import MissionRun


class MissionControl(Protocol):
    """What the ground link needs of the daemon (:class:`companion.daemon.service.Daemon`)."""

    @property
    def config(self) -> DaemonConfig: ...

    @property
    def events(self) -> EventLog: ...

    @property
    def tlog(self) -> TlogWriter | None: ...

    @property
    def store(self) -> MissionStore: ...

    @property
    def current(self) -> MissionRun | None: ...

    @property
    def busy(self) -> bool: ...

    def plan(self, mission: Mission) -> Plan: ...

    def fly(self, mission: Mission, plan: Plan | None = None) -> MissionRun: ...


log = logging.getLogger("companion.daemon")

STATUSTEXT_CHUNK = 50
STATUSTEXT_MAX_BYTES = 255 * STATUSTEXT_CHUNK
#: Messages a ground station may send unsigned to a daemon that has a key.
UNSIGNED_ALLOWED = frozenset({mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_RADIO_STATUS})
#: Largest mission file accepted over FTP: the loader's own bound, so nothing arrives that it
#: would refuse for its size.
MAX_MISSION_BYTES = MAX_FILE_BYTES
#: Files and directories mission_dir may hold (so at most 128 * 256 KiB = 32 MiB of missions).
MAX_MISSION_ENTRIES = 128
#: An FTP session idle this long is closed and its upload discarded (PX4's MavlinkFTP: 10 s).
FTP_SESSION_TIMEOUT_S = 10.0
#: Arrived missions waiting to be planned, at most (each plan takes a fraction of a second to
#: seconds; one worker plans them in order).
MAX_QUEUED_INTAKES = 8
PROGRESS_PERIOD_S = 1.0
#: How often a refused (unsigned) sender is told why, at most.
REFUSAL_HINT_PERIOD_S = 2.0
#: At shutdown, how long to wait for a mission still being planned.
INTAKE_JOIN_S = 30.0


class GroundLink:
    """FTP, commands and STATUSTEXT on the daemon's ``gcs`` link (see module docstring)."""

    def __init__(self, daemon: MissionControl, url: str, key: bytes | None) -> None:
        self.daemon = daemon
        self.system_id = daemon.config.system_id
        self.connection = MavConnection(
            url,
            source_system=self.system_id,
            source_component=DAEMON_COMPONENT_ID,
            on_message=self._on_message,
            tlog=daemon.tlog,
            name="gcs",
        )
        self.signed = key is not None
        if key is not None:
            self.connection.enable_signing(key, lambda msg_id: msg_id in UNSIGNED_ALLOWED)
        self.connection.on_bad_data = self._on_bad_data
        self.ftp = FtpServer(
            daemon.config.mission_dir,
            max_file_bytes=MAX_MISSION_BYTES,
            max_entries=MAX_MISSION_ENTRIES,
            session_timeout_s=FTP_SESSION_TIMEOUT_S,
            write_allowed=self._write_refusal,
            on_file_written=self._on_mission_file,
        )
        self.ftp_endpoint = FtpEndpoint(self.ftp, self.connection, self.system_id, DAEMON_COMPONENT_ID)
        self._text_id = 0
        self._text_lock = threading.Lock()
        self._starter: tuple[int, int] | None = None
        self._last_hint = 0.0
        self._intake_queue: deque = deque()
        self._intake_ready = threading.Condition()
        self.refused = 0  # messages refused by signing
        #: Every refusal of ground input, by kind (signing, commands); see module docstring.
        self.refusals: Counter = Counter()
        self._stop = threading.Event()
        self._progress = threading.Thread(target=self._progress_loop, name="gcs-progress", daemon=True)
        self._intake_worker = threading.Thread(target=self._intake_loop, name="gcs-intake", daemon=True)

    def start(self) -> GroundLink:
        self.connection.start()
        self._progress.start()
        self._intake_worker.start()
        return self

    @property
    def alive(self) -> bool:
        """Every thread of the ground link is running."""
        return self.connection.alive and self._progress.is_alive() and self._intake_worker.is_alive()

    def close(self) -> None:
        self._stop.set()
        with self._intake_ready:
            self._intake_queue.clear()  # queued, not started: dropped (the files stay stored)
            self._intake_ready.notify_all()
        self.connection.close()
        self.ftp.close()  # an upload still open is discarded, never half-committed
        # A plan still running must finish: a thread killed inside the native solver at
        # interpreter exit aborts the whole process.
        if self._intake_worker.is_alive():
            self._intake_worker.join(timeout=INTAKE_JOIN_S)

    def _refuse(self, kind: str, detail: str = "") -> None:
        self.refusals[kind] += 1
        if self.refusals[kind] == 1:
            log.warning(
                "gcs: refused %s%s (counted per kind; further ones not logged)",
                kind,
                f": {detail}" if detail else "",
            )

    # ------------------------------------------------------------------ receiving
    def _on_bad_data(self, msg) -> None:
        reason = str(getattr(msg, "reason", ""))
        if "signature" not in reason.lower():
            return  # bad CRC, bad prefix, ...: counted per kind by the connection
        self.refused += 1
        self._refuse("unsigned or wrongly signed message", reason)
        if self.refused <= 3 or self.refused % 100 == 0:  # logged, not flooded
            self.daemon.events.emit("signing_refused", count=self.refused, reason=reason)
        now = time.monotonic()
        if now - self._last_hint > REFUSAL_HINT_PERIOD_S:
            self._last_hint = now
            self.statustext("refused: unsigned or wrongly signed (key?)", mav.MAV_SEVERITY_WARNING)

    def _on_message(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "FILE_TRANSFER_PROTOCOL":
            self.ftp_endpoint.handle(msg)
            self.ftp.service()
        elif (
            mtype in ("COMMAND_LONG", "COMMAND_INT")
            and msg.target_component in (0, DAEMON_COMPONENT_ID)
            and msg.target_system in (0, self.system_id)
        ):
            self._on_command(msg)

    # ------------------------------------------------------------------ missions by FTP
    def _upload_refusal(self) -> str | None:
        run = self.daemon.current
        if self.daemon.busy and run is not None:
            return f"mission {run.mission.name} is flying"
        return None

    def _write_refusal(self) -> str | None:
        """FTP writes are refused while a mission flies; the uploader is told why (the FTP NAK
        carries only FileProtected)."""
        reason = self._upload_refusal()
        now = time.monotonic()
        if reason and now - self._last_hint > REFUSAL_HINT_PERIOD_S:
            self._last_hint = now
            self.statustext(f"upload refused: {reason}", mav.MAV_SEVERITY_WARNING)
        return reason

    def _on_mission_file(self, path: Path) -> None:
        if path.suffix not in (".yaml", ".yml"):
            return
        with self._intake_ready:
            if path in self._intake_queue:
                return  # uploaded again while waiting: its planning reads the file as it is now
            if len(self._intake_queue) >= MAX_QUEUED_INTAKES:
                full = True
            else:
                full = False
                self._intake_queue.append(path)
                self._intake_ready.notify()
        if full:
            self._refuse("mission intake (queue full)", path.name)
            self.statustext(
                f"{path.name}: stored, not planned: {MAX_QUEUED_INTAKES} missions already "
                "waiting; upload it again later",
                mav.MAV_SEVERITY_WARNING,
            )

    def _intake_loop(self) -> None:
        while True:
            with self._intake_ready:
                while not self._intake_queue and not self._stop.is_set():
                    self._intake_ready.wait()
                if self._stop.is_set():
                    return
                # Off the queue before planning: an upload of the same name arriving meanwhile
                # is queued again and planned after (MissionStore keeps the newest verdict).
                path = self._intake_queue.popleft()
            try:
                self._intake(path)
            except Exception:  # this worker must outlive any one mission
                log.exception("intake of %s failed", path)

    def _intake(self, path: Path) -> None:
        self.statustext(f"{path.name}: received, planning")
        entry = self.daemon.store.intake(path, self.daemon.plan)
        if entry.state == "ready":
            plan = entry.plan
            assert plan is not None  # a ready entry holds its plan (MissionStore.intake)
            self.statustext(f"{entry.name}: ready T={plan.final_time:.2f}s {plan.iterations}it")
        else:
            self.statustext(f"{entry.name}: {entry.state}: {entry.reason}", mav.MAV_SEVERITY_ERROR)

    # ------------------------------------------------------------------ commands
    def _ack(self, msg, result: int, progress: int = 0) -> None:
        self.connection.send(
            self.connection.mav.command_ack_encode(
                msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command(self, msg) -> None:
        command = int(msg.command)
        daemon = self.daemon
        if command == mav.MAV_CMD_MISSION_START:
            entry = daemon.store.selected_entry()
            refusal = self._upload_refusal()
            if refusal and self._starter == (msg.get_srcSystem(), msg.get_srcComponent()):
                self._ack(msg, mav.MAV_RESULT_IN_PROGRESS, _percent(daemon.current))  # a re-sent start
            elif refusal:
                self._ack(msg, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                self.statustext(f"start refused: {refusal}", mav.MAV_SEVERITY_WARNING)
            elif entry is None or entry.state != "ready" or entry.mission is None:
                self._ack(msg, mav.MAV_RESULT_DENIED)
                self.statustext("start refused: no planned mission selected", mav.MAV_SEVERITY_WARNING)
            else:
                try:
                    daemon.fly(entry.mission, entry.plan)
                except Exception as err:  # MissionRejected (busy) or a config mismatch
                    self._ack(msg, mav.MAV_RESULT_DENIED)
                    self.statustext(f"start refused: {err}", mav.MAV_SEVERITY_WARNING)
                    return
                self._starter = (msg.get_srcSystem(), msg.get_srcComponent())
                self._ack(msg, mav.MAV_RESULT_IN_PROGRESS, 0)
        elif command == mav.MAV_CMD_DO_PAUSE_CONTINUE and _integer(msg.param1) == 0:
            run = daemon.current
            if run is None or run.executor.finished.is_set():
                self._ack(msg, mav.MAV_RESULT_DENIED)
            else:
                run.executor.abort("abort commanded by the ground station")
                self._ack(msg, mav.MAV_RESULT_ACCEPTED)
        elif command == mav.MAV_CMD_NAV_LAND:
            run = daemon.current
            if run is None or run.executor.finished.is_set():
                self._ack(msg, mav.MAV_RESULT_DENIED)
            else:
                run.executor.land()
                self._ack(msg, mav.MAV_RESULT_ACCEPTED)
        elif command == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
            if self._upload_refusal():
                self._ack(msg, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            try:
                index = _integer(msg.param1)
                if index is None:
                    self._refuse("invalid command parameter", f"DO_SET_MISSION_CURRENT param1 {msg.param1!r}")
                    raise LookupError(f"param1 {msg.param1!r} is not a mission index")
                entry = daemon.store.select(index)
            except LookupError as err:
                self._ack(msg, mav.MAV_RESULT_DENIED)
                self.statustext(f"select refused: {err}", mav.MAV_SEVERITY_WARNING)
            else:
                self._ack(msg, mav.MAV_RESULT_ACCEPTED)
                self.statustext(f"selected {entry.name}")
        elif command == mav.MAV_CMD_REQUEST_MESSAGE and _integer(msg.param1) == mav.MAVLINK_MSG_ID_STATUSTEXT:
            self._ack(msg, mav.MAV_RESULT_ACCEPTED)
            self.statustext(self.status_line())
        else:
            # Anything else, including a known command with a parameter it does not take (a
            # DO_PAUSE_CONTINUE whose param1 is NaN is neither pause nor continue).
            self._refuse("unsupported command", f"{msg.get_type()} {command} param1 {msg.param1!r}")
            self._ack(msg, mav.MAV_RESULT_UNSUPPORTED)

    def status_line(self) -> str:
        run = self.daemon.current
        selected = self.daemon.store.selected
        if run is None:
            return f"status: idle, selected {selected or 'none'}"
        ex = run.executor
        phases = " ".join(f"{n}={r.phase.value}" for n, r in ex.runs.items())
        return f"status: {run.mission.name} {ex.state.value} {phases}"

    # ------------------------------------------------------------------ progress of a start
    def _progress_loop(self) -> None:
        reported_final = None
        while not self._stop.wait(PROGRESS_PERIOD_S):
            try:
                reported_final = self._progress_once(reported_final)
            except Exception:  # this loop must outlive any one failure
                log.exception("progress report failed")

    def _progress_once(self, reported_final):
        """One progress report of the mission started from the ground; returns the run whose
        final result has been reported (so it is reported once)."""
        self.ftp.service()  # abandoned uploads time out even when no FTP traffic comes
        run, starter = self.daemon.current, self._starter
        if run is None or starter is None or reported_final is run:
            return reported_final
        ex = run.executor
        if ex.outcome.completed_unix is not None and not ex.outcome.reason:
            result, progress = mav.MAV_RESULT_ACCEPTED, 100
        elif (
            ex.state
            in (MissionState.ABORTED, MissionState.FAILED, MissionState.LANDING, MissionState.FINISHED)
            or ex.outcome.reason
        ):
            result, progress = mav.MAV_RESULT_FAILED, 0
        else:
            result, progress = mav.MAV_RESULT_IN_PROGRESS, _percent(run)
        self.connection.send(
            self.connection.mav.command_ack_encode(mav.MAV_CMD_MISSION_START, result, progress, 0, *starter)
        )
        return run if result != mav.MAV_RESULT_IN_PROGRESS else reported_final

    # ------------------------------------------------------------------ STATUSTEXT
    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        """One STATUSTEXT, split into 50-character chunks with MAVLink 2's id / chunk_seq when
        longer (receivers reassemble them)."""
        data = text.encode("ascii", "replace")[:STATUSTEXT_MAX_BYTES]  # chunk_seq is one byte
        if len(data) <= STATUSTEXT_CHUNK:
            self.connection.send(self.connection.mav.statustext_encode(severity, data))
            return
        with self._text_lock:
            self._text_id = self._text_id % 65535 + 1
            text_id = self._text_id
        chunks = [data[i : i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")  # a short (empty) last chunk marks the end
        for seq, chunk in enumerate(chunks):
            self.connection.send(self.connection.mav.statustext_encode(severity, chunk, text_id, seq))


def _integer(value: float):
    """A float command parameter as an int, or None if it is not a whole finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    if not number == number or number in (float("inf"), float("-inf")) or number != int(number):
        return None
    return int(number)


def _percent(run) -> int:
    if run is None:
        return 0
    ex = run.executor
    if ex.state is MissionState.PREPARING:
        at_start = sum(r.phase.value == "at_start" for r in ex.runs.values())
        return int(10 * at_start / max(len(ex.runs), 1))
    t0 = ex.outcome.t0_mono
    if t0 is None:
        return 10
    return int(min(99, 10 + 89 * max(0.0, time.monotonic() - t0) / max(run.plan.final_time, 1e-3)))
