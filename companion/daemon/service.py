"""The onboard daemon: a MAVLink component that plans missions and flies them.

It is MAV_TYPE_ONBOARD_CONTROLLER, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), with the
system id of its config (default 1), sending HEARTBEAT at 1 Hz on every link: each vehicle's,
and the ground-station link (``gcs``) where ground stations and ``companion upload`` reach it.
Every message in and out of every link goes to one ``.tlog`` per run, every state change and
decision to a JSON-lines event log beside it; important events also go out as STATUSTEXT on
the ground-station link, which also takes missions by MAVLink FTP and mission commands
(:mod:`companion.daemon.ground`).

A mission is validated against the config (every mission vehicle must be configured), planned
(SCvx, in the caller's thread), and flown by a :class:`MissionExecutor` in its own thread; an
unconverged or infeasible plan is reported and never flown. One mission flies at a time.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.flavors import FLAVORS, Flavor
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.vehicle import VehicleLink
from companion.mission.model import Mission
from companion.plan.planner import Plan, plan_mission

from .config import DAEMON_COMPONENT_ID, DaemonConfig
from .events import EventLog
from .executor import MissionExecutor, MissionState
from .ground import GroundLink
from .missions import MissionStore

log = logging.getLogger("companion.daemon")

HEARTBEAT_PERIOD_S = 1.0
#: A vehicle's first report waits this long after its first heartbeat for its landed state.
SURVEY_WAIT_S = 2.0
#: At shutdown, how long to keep streaming while the vehicles' hold modes come in.
SHUTDOWN_HOLD_S = 5.0
#: Events that also go out as STATUSTEXT, with their severity.
_STATUSTEXT_EVENTS = {
    "mission_received": mav.MAV_SEVERITY_INFO,
    "plan_ready": mav.MAV_SEVERITY_INFO,
    "plan_rejected": mav.MAV_SEVERITY_ERROR,
    "mission_start": mav.MAV_SEVERITY_NOTICE,
    "mission_complete": mav.MAV_SEVERITY_NOTICE,
    "fault": mav.MAV_SEVERITY_CRITICAL,
    "landing": mav.MAV_SEVERITY_WARNING,
    "mission_ended": mav.MAV_SEVERITY_INFO,
    "vehicle_phase": mav.MAV_SEVERITY_INFO,  # progress: each vehicle's phase
    "vehicle_back": mav.MAV_SEVERITY_WARNING,
    "vehicle_found": mav.MAV_SEVERITY_INFO,
    "vehicle_found_flying": mav.MAV_SEVERITY_CRITICAL,
}


class MissionRejected(Exception):
    """The mission cannot be flown (reason in the message); nothing was armed."""


@dataclass
class MissionRun:
    mission: Mission
    plan: Plan
    executor: MissionExecutor
    thread: threading.Thread


class Daemon:
    """See module docstring. Use as a context manager, or call :meth:`close`."""

    def __init__(self, config: DaemonConfig, run_name: str | None = None) -> None:
        self.config = config
        stamp = run_name or time.strftime("companion-%Y%m%d-%H%M%S")
        config.log_dir.mkdir(parents=True, exist_ok=True)
        self.tlog_path = config.log_dir / f"{stamp}.tlog"
        self.events_path = config.log_dir / f"{stamp}.events.jsonl"
        self.tlog = TlogWriter(self.tlog_path)
        self.events = EventLog(self.events_path)
        self.events.subscribe(self._statustext_for)
        self.flavors: dict[str, Flavor] = {v.name: FLAVORS[v.flavor] for v in config.vehicles}
        self.links: dict[str, VehicleLink] = {}
        self.ground: GroundLink | None = None
        self.current: MissionRun | None = None
        self._lock = threading.Lock()
        self._plan_lock = threading.Lock()
        self._stop = threading.Event()
        try:
            for v in config.vehicles:
                self.links[v.name] = VehicleLink(
                    v.name,
                    v.url,
                    source_system=config.system_id,
                    source_component=DAEMON_COMPONENT_ID,
                    system_id=v.system_id,
                    tlog=self.tlog,
                ).start()
            self.store = MissionStore(config.mission_dir)
            if config.gcs:
                self.ground = GroundLink(self, config.gcs, config.signing.key).start()
        except Exception:
            self.close()
            raise
        if config.signing.key is None:
            log.warning(
                "no signing key configured (signing.key_file): the ground-station link is unsigned, "
                "anyone who can reach it can upload and start missions"
            )
        self._found: dict[str, float] = {}  # vehicle -> when its first heartbeat was seen
        self._surveyed: set = set()
        self._heartbeat = threading.Thread(target=self._heartbeats, name="heartbeat", daemon=True)
        self._heartbeat.start()
        self.events.emit(
            "daemon_started",
            system_id=config.system_id,
            component_id=DAEMON_COMPONENT_ID,
            vehicles={v.name: {"url": v.url, "flavor": v.flavor} for v in config.vehicles},
            gcs=config.gcs,
            tlog=str(self.tlog_path),
        )

    # ------------------------------------------------------------------ MAVLink component
    def _connections(self):
        out = [link.connection for link in self.links.values()]
        return out + ([self.ground.connection] if self.ground is not None else [])

    def _heartbeats(self) -> None:
        next_beat = time.monotonic()
        while not self._stop.is_set():
            try:
                state = mav.MAV_STATE_ACTIVE if self.busy else mav.MAV_STATE_STANDBY
                for conn in self._connections():
                    conn.send(
                        conn.mav.heartbeat_encode(
                            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, state
                        )
                    )
            except Exception:  # the heartbeat must outlive any one bad send
                log.exception("heartbeat failed")
            try:
                self._survey(time.monotonic())
            except Exception:
                log.exception("vehicle survey failed")
            next_beat += HEARTBEAT_PERIOD_S
            self._stop.wait(max(0.0, next_beat - time.monotonic()))

    def _survey(self, now: float) -> None:
        """Report once what each vehicle is doing when the daemon first hears it. After a
        restart in flight this is how the operator learns that vehicles are airborne, in which
        mode, and that the daemon has not taken them over (see the executor's airborne rule)."""
        for name, link in self.links.items():
            if name in self._surveyed:
                continue
            tel = link.snapshot()
            if tel.heartbeats == 0:
                continue
            if name not in self._found:
                self._found[name] = now
                # ArduPilot streams nothing unasked: ask once for what the report needs.
                for message_id in (
                    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                ):
                    link.request_message(message_id)
                continue
            known = tel.landed_state != mav.MAV_LANDED_STATE_UNDEFINED
            if not known and now - self._found[name] < SURVEY_WAIT_S:
                continue
            self._surveyed.add(name)
            landed = mav.enums["MAV_LANDED_STATE"][tel.landed_state].name if known else "unknown"
            flying = tel.armed and tel.landed_state != mav.MAV_LANDED_STATE_ON_GROUND
            fields = dict(
                vehicle=name,
                system_id=tel.system_id,
                armed=tel.armed,
                mode=self.flavors[name].mode_name(tel.custom_mode),
                landed_state=landed,
                position=None if tel.position is None else [round(float(x), 2) for x in tel.position],
            )
            if flying:
                self.events.emit(
                    "vehicle_found_flying",
                    **fields,
                    action="not taken over: left to its pilot or failsafe; no mission starts "
                    "until it has landed and disarmed",
                )
            else:
                self.events.emit("vehicle_found", **fields)

    def _statustext_for(self, record) -> None:
        severity = _STATUSTEXT_EVENTS.get(record["event"])
        if severity is None or self.ground is None:
            return
        self.ground.statustext(_event_text(record), severity)

    # ------------------------------------------------------------------ missions
    @property
    def busy(self) -> bool:
        run = self.current
        return run is not None and not run.executor.finished.is_set()

    def plan(self, mission: Mission) -> Plan:
        """Check the mission against the config and plan it; raises MissionRejected."""
        missing = [v.name for v in mission.vehicles if v.name not in self.links]
        if missing:
            raise MissionRejected(
                f"mission {mission.name!r}: vehicle(s) {', '.join(missing)} not in the "
                f"daemon config ({self.config.source})"
            )
        moving = [
            f"{v.name}.{end}"
            for v in mission.vehicles
            for end in ("start", "goal")
            if any(getattr(v, end).velocity)
        ]
        if moving:
            # A vehicle waits at its start at rest and holds its goal at rest.
            raise MissionRejected(
                f"mission {mission.name!r}: the daemon flies missions that start and end at "
                f"rest; non-zero velocity at {', '.join(moving)}"
            )
        self.events.emit("mission_received", mission=mission.name, source=mission.source)
        with self._plan_lock:  # one plan at a time: planning takes a core, and flights need the other
            plan = plan_mission(mission)
        if not plan.feasible:
            reason = "; ".join(plan.reasons) or "not feasible"
            self.events.emit(
                "plan_rejected",
                mission=mission.name,
                reason=reason,
                converged=plan.converged,
                iterations=plan.iterations,
            )
            raise MissionRejected(f"mission {mission.name!r}: plan failed, nothing will fly: {reason}")
        self.events.emit(
            "plan_ready",
            mission=mission.name,
            final_time_s=plan.final_time,
            iterations=plan.iterations,
            plan_time_s=plan.plan_time_s,
        )
        return plan

    def fly(self, mission: Mission, plan: Plan | None = None) -> MissionRun:
        """Plan (if not given) and start flying; returns at once with the running mission."""
        with self._lock:
            run = self.current
            if self.busy and run is not None:
                raise MissionRejected(
                    f"mission {run.mission.name!r} is in flight: {mission.name!r} was not started"
                )
            plan = plan if plan is not None else self.plan(mission)
            links = {v.name: self.links[v.name] for v in mission.vehicles}
            flavors = {v.name: self.flavors[v.name] for v in mission.vehicles}
            executor = MissionExecutor(mission, plan, links, flavors, self.config, self.events)
            thread = threading.Thread(target=executor.run, name=f"mission-{mission.name}", daemon=True)
            self.current = MissionRun(mission, plan, executor, thread)
            thread.start()
            return self.current

    def wait(
        self,
        states=(MissionState.COMPLETE, MissionState.ABORTED, MissionState.FINISHED, MissionState.FAILED),
        timeout: float = 120.0,
    ) -> MissionState:
        """Block until the current mission reaches one of ``states`` (or the timeout)."""
        deadline = time.monotonic() + timeout
        run = self.current
        while run is not None and time.monotonic() < deadline:
            if run.executor.state in states:
                break
            time.sleep(0.02)
        return run.executor.state if run is not None else MissionState.FAILED

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        self._stop.set()
        if self.current is not None:
            executor = self.current.executor
            if not executor.finished.is_set() and any(r.streaming for r in executor.runs.values()):
                # Never just stop a stream: command every vehicle to hold, and keep the loop
                # going until the hold modes are in (bounded), so no autopilot falls into its
                # setpoint-loss failsafe (PX4 without RC: RTL).
                executor.abort("the daemon is stopping")
                deadline = time.monotonic() + SHUTDOWN_HOLD_S
                while time.monotonic() < deadline and any(r.streaming for r in executor.runs.values()):
                    time.sleep(0.05)
            executor.stop()
            self.current.thread.join(timeout=2.0)
        for link in self.links.values():
            link.close()
        if self.ground is not None:
            self.ground.close()
        # What was refused on the way in, so the counts reach the event log.
        refused = {
            name: {"telemetry": dict(link.refused), "link": dict(link.connection.stats.refused)}
            for name, link in self.links.items()
        }
        if self.ground is not None:
            refused["gcs"] = {
                "commands": dict(self.ground.refusals),
                "link": dict(self.ground.connection.stats.refused),
            }
        if any(v for counts in refused.values() for v in counts.values()):
            self.events.emit("input_refused", **refused)
        self.events.emit("daemon_stopped")
        self.events.close()
        self.tlog.close()

    def __enter__(self) -> Daemon:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _event_text(record) -> str:
    event = record["event"]
    name = record.get("mission", "")
    if event == "fault":
        who = f"{record['vehicle']}: " if record.get("vehicle") else ""
        return f"FAULT {who}{record.get('reason', '')} -> {record.get('action', '')}"
    if event == "plan_ready":
        return f"{name}: planned T={record['final_time_s']:.2f}s in {record['iterations']} it"
    if event == "plan_rejected":
        return f"{name}: plan failed: {record.get('reason', '')}"
    if event == "mission_ended":
        return f"{name}: ended {record.get('state')} {record.get('reason', '')}".strip()
    if event == "vehicle_phase":
        return f"{record['vehicle']}: {record['phase']}"
    if event == "landing":
        return f"landing: {record.get('reason', '')}"
    if event == "vehicle_back":
        what = "rebooted" if record.get("rebooted") else "link back"
        return f"{record['vehicle']}: {what}, {'armed' if record.get('armed') else 'disarmed'} {record.get('mode')}: not taken back"
    if event in ("vehicle_found", "vehicle_found_flying"):
        state = (
            "FLYING" if event == "vehicle_found_flying" else ("armed" if record.get("armed") else "disarmed")
        )
        return f"{record['vehicle']}: found {state} in {record.get('mode')}"
    return f"{name}: {event.replace('_', ' ')}"
