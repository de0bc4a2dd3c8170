"""The mission executor: one explicit state machine per vehicle, one for the mission, one loop.

Every tick of a deadline schedule (tick k at ``base + k / rate``, never ``sleep(1/rate)``
drift) the executor reads each vehicle's telemetry snapshot, runs the monitors, advances each
vehicle's :class:`Phase`, advances the mission's :class:`MissionState`, and then sends every
streaming vehicle its setpoint back to back, so the vehicles of one mission get theirs within
microseconds of each other. Commands (mode, arm, takeoff) are non-blocking
(:class:`~companion.mavlink.vehicle.PendingCommand`), so one slow autopilot never stalls the
others.

Vehicle phases, in order (flavor differences come from :mod:`companion.mavlink.flavors`)::

    WAITING (heartbeat, GPS_GLOBAL_ORIGIN, position, pre-arm checks)
    -> [ArduPilot: ENTERING_GUIDED] -> ARMING -> TAKING_OFF (climb measured from the vehicle's
    own estimate) -> [PX4: PRE_STREAMING (hold setpoints) -> ENTERING_OFFBOARD]
    -> TO_START (minimum-jerk move) -> AT_START
    == every vehicle AT_START: one shared start time t0 ==
    -> FLYING (plan sampled at t - t0) -> AT_GOAL -> HOLDING (the autopilot's hold mode,
    commanded) -> [on command, or hold_then_land_s after a fault] LANDING -> LANDED

A vehicle already flying when the mission begins (a daemon restarted in flight, a pilot) is
not taken over: the mission is refused and the vehicle left to its pilot or failsafe.

Faults (link lost, a mode change the daemon did not make, tracking error over the bound, a
refused setpoint, a timeout) on any vehicle: every vehicle of the mission holds — commanded,
never left to the autopilot's setpoint-loss failsafe — and lands after ``hold_then_land_s``.
A lost vehicle cannot be commanded (it is left to its own failsafe); a vehicle whose pilot
took over is left to the pilot.

Frames: the plan is in the mission frame; each vehicle flies it shifted into its own local NED
frame (origin GPS_GLOBAL_ORIGIN), see :func:`companion.plan.trajectory.in_vehicle_frame`.
The acceleration streamed is kinematic, ``a + g``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from typing import ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.flavors import ONE_SHOT, STREAMS, Flavor
from companion.mavlink.setpoint import SetpointLimits
from companion.mavlink.vehicle import SetpointRefused, Telemetry, VehicleLink
from companion.mission.model import GRAVITY, GeoPoint, Mission
from companion.plan.planner import Plan
from companion.plan.trajectory import in_vehicle_frame

from .config import DaemonConfig
from .events import EventLog
from .monitors import link_lost, mode_changed, origin_moved, tracking_distance, tracking_error
from .moves import Hold, StraightMove
from .readiness import airborne_problem, not_ready, takeoff_problem
from .states import FINAL_PHASES, GUIDED_PHASES, MissionOutcome, MissionState, Phase, VehicleRun

log = logging.getLogger("companion.daemon")

#: Pre-stream this long before asking PX4 for OFFBOARD (PX4 wants a recent setpoint; older
#: releases wanted > 2 Hz over the last second).
PRE_STREAM_S = 1.0
#: Mode and takeoff requests that are not confirmed in this time are a fault.
MODE_TIMEOUT_S = 8.0
#: Speed below which a vehicle counts as settled at its start or goal.
SETTLED_SPEED_M_S = 0.3
#: The shared start is this far after the tick on which every vehicle is at its start.
START_LEAD_S = 0.2
#: A vehicle must reach its goal within this long after its plan ends.
ARRIVAL_GRACE_S = 15.0
#: Telemetry older than this is not judged by the tracking monitor (LOCAL_POSITION_NED
#: streams at 30 Hz; a few lost messages are normal).
TRACKING_MAX_AGE_S = 0.25
#: No position for this many link timeouts (and at least POSITION_STALE_MIN_S) is a fault.
POSITION_STALE_FACTOR = 2.0
POSITION_STALE_MIN_S = 1.0
#: A landing not confirmed (on the ground or disarmed) by then is left to the pilot.
LANDING_TIMEOUT_S = 120.0
#: A lost vehicle whose link is back is reported at its first position, or after this long.
BACK_REPORT_WAIT_S = 2.0
#: Takeoff counts as done within this much of the target height.
TAKEOFF_TOLERANCE_M = 0.5


class MissionExecutor:
    """Flies one planned mission (see module docstring). Run :meth:`run` in its own thread."""

    #: What each phase does on a tick (set after the class, from its methods).
    _PHASE_STEPS: ClassVar[dict[Phase, Callable[[MissionExecutor, VehicleRun, Telemetry, float], None]]]

    def __init__(
        self,
        mission: Mission,
        plan: Plan,
        links: dict[str, VehicleLink],
        flavors: dict[str, Flavor],
        config: DaemonConfig,
        events: EventLog,
    ) -> None:
        if not plan.feasible:
            # The planner's verdict is final: an unconverged or infeasible plan is never flown.
            raise ValueError(
                f"mission {mission.name!r}: the plan is not feasible, it will not be flown: "
                + "; ".join(plan.reasons)
            )
        self.mission = mission
        self.plan = plan
        self.config = config
        self.events = events
        self.period = 1.0 / config.setpoint_rate_hz
        self.runs: dict[str, VehicleRun] = {}
        for v in mission.vehicles:
            drag = {c.name: c.drag_per_s for c in config.vehicles}.get(v.name, 0.0)
            # The guard bounds what is sent: the planned thrust plus the drag fed forward at
            # the highest speed (the autopilot needs that much thrust to fly the plan).
            limits = SetpointLimits(
                v.limits.max_speed, v.limits.max_thrust_accel + drag * v.limits.max_speed, GRAVITY
            )
            self.runs[v.name] = VehicleRun(
                v.name, links[v.name], flavors[v.name], limits, plan.trajectories[v.name], drag_per_s=drag
            )
        self.transfer_speed = min(
            config.transfer_speed_m_s, 0.5 * min(v.limits.max_speed for v in mission.vehicles)
        )
        self.state = MissionState.PREPARING
        self.outcome = MissionOutcome(MissionState.PREPARING)
        self._started = 0.0
        self._t0: float | None = None
        self._fault_time: float | None = None
        self._stop = threading.Event()
        self.internal_errors = 0
        self._requests: list[tuple] = []
        self._request_lock = threading.Lock()
        self.finished = threading.Event()

    # ------------------------------------------------------------------ requests (any thread)
    def abort(self, reason: str = "abort requested") -> None:
        with self._request_lock:
            self._requests.append(("abort", reason))

    def land(self) -> None:
        with self._request_lock:
            self._requests.append(("land", ""))

    def stop(self) -> None:
        """Stop the loop (daemon shutdown). Vehicles keep whatever mode they are in."""
        self._stop.set()

    # ------------------------------------------------------------------ the loop
    def run(self) -> MissionOutcome:
        now = time.monotonic()
        self._started = now
        for run in self.runs.values():
            self._enter(run, Phase.WAITING, now)
        self.events.emit(
            "mission_executing",
            mission=self.mission.name,
            vehicles=list(self.runs),
            rate_hz=self.config.setpoint_rate_hz,
        )
        base, k = time.monotonic(), 0
        try:
            while not self._stop.is_set() and self.state not in (MissionState.FINISHED, MissionState.FAILED):
                tick = base + k * self.period
                delay = tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                late = time.monotonic() - tick
                if late > self.period:  # overran: skip the missed ticks, keep the grid
                    self.outcome.late_ticks += 1
                    k = int(math.floor((time.monotonic() - base) / self.period))
                    tick = base + k * self.period
                self._tick(tick)
                self.outcome.ticks += 1
                k += 1
        finally:
            self.outcome.state = self.state
            self.outcome.phases = {n: r.phase.value for n, r in self.runs.items()}
            self.outcome.max_tracking_error_m = max(
                (r.max_tracking_error for r in self.runs.values()), default=0.0
            )
            self.events.emit(
                "mission_ended",
                mission=self.mission.name,
                state=self.state.value,
                reason=self.outcome.reason,
                phases=self.outcome.phases,
            )
            self.finished.set()
        return self.outcome

    def _tick(self, now: float) -> None:
        with self._request_lock:
            requests, self._requests = self._requests, []
        for kind, reason in requests:
            with self._isolated(None, now):
                if kind == "abort":
                    self._fault(None, reason, now)
                elif kind == "land":
                    self._land_all(now, "land requested")
        for run in self.runs.values():
            with self._isolated(run, now):
                run.link.service()
                tel = run.link.snapshot()
                self._monitor(run, tel, now)
                self._step(run, tel, now)
        with self._isolated(None, now):
            self._step_mission(now)
        # Setpoints last and back to back: one shared instant for the whole fleet.
        for run in self.runs.values():
            if run.streaming:
                with self._isolated(run, now):
                    self._send_setpoint(run, now)

    @contextmanager
    def _isolated(self, run: VehicleRun | None, now: float):
        """A bug must not stop the loop (and with it every vehicle's stream): the first
        unexpected error is a fault — every vehicle holds — and later ones are counted."""
        try:
            yield
        except Exception as err:  # noqa: BLE001 - deliberately broad: the loop must go on
            self.internal_errors += 1
            if self.internal_errors == 1:
                log.exception("executor error")
                try:
                    self._fault(run, f"internal error: {err!r}", now)
                except Exception:  # even the fault path failing must not end the loop
                    log.exception("executor error while handling an error")

    # ------------------------------------------------------------------ phases
    def _enter(self, run: VehicleRun, phase: Phase, now: float, **info) -> None:
        previous = run.phase
        # A command of the phase left behind must not be retried into the next one (a late
        # NAV_TAKEOFF after an abort would take off a vehicle nobody commands).
        run.link.cancel_pending()
        run.phase, run.since, run.pending = phase, now, None
        run.mode_seen = False
        self.events.emit(
            "vehicle_phase", vehicle=run.name, phase=phase.value, previous=previous.value, **info
        )

    def _stream(self, run: VehicleRun, source, now: float) -> None:
        run.source, run.source_t0, run.streaming = source, now, True

    def _step(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        handler = self._PHASE_STEPS.get(run.phase)
        if handler is not None:  # final phases other than LOST have nothing to do
            handler(self, run, tel, now)

    def _step_entering_guided(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if self._mode_reached(run, tel, run.flavor.offboard, now):
            self._after_guided(run, tel, now)

    def _step_arming(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if tel.armed:
            assert tel.position is not None  # seen before arming (not_ready), and never unset
            climb = tel.position[2] - run.start_local[2]  # NED: up is -z
            run.takeoff_target_z = float(run.start_local[2])
            try:
                params = run.flavor.takeoff_params(tel, climb)
            except ValueError as err:
                self._fault(run, f"cannot take off: {err}", now)
                return
            self._enter(run, Phase.TAKING_OFF, now, climb_m=round(float(climb), 3), param7=params[6])
            run.pending = run.link.command(mav.MAV_CMD_NAV_TAKEOFF, params)
        elif run.pending is not None and run.pending.done and not run.pending.accepted:
            self._fault(run, f"arming refused ({run.pending.describe()}){self._texts(run)}", now)
        elif run.pending is not None and run.pending.timed_out or now - run.since > MODE_TIMEOUT_S:
            self._fault(run, f"arming not confirmed in {MODE_TIMEOUT_S:g} s{self._texts(run)}", now)

    def _step_taking_off(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if run.pending is not None and run.pending.done and not run.pending.accepted:
            self._fault(run, f"takeoff refused ({run.pending.describe()}){self._texts(run)}", now)
        elif (
            tel.position is not None
            and tel.position[2] <= run.takeoff_target_z + TAKEOFF_TOLERANCE_M
            and tel.landed_state != mav.MAV_LANDED_STATE_ON_GROUND
        ):
            if run.flavor.offboard_before_arming:
                self._to_start(run, tel, now)
            else:
                self._enter(run, Phase.PRE_STREAMING, now)
                self._stream(run, Hold(tel.position.copy()), now)
        elif now - run.since > self.config.takeoff_timeout_s:
            self._fault(run, f"takeoff not complete after {self.config.takeoff_timeout_s:g} s", now)

    def _step_pre_streaming(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if now - run.since >= PRE_STREAM_S:
            self._enter(run, Phase.ENTERING_OFFBOARD, now)
            run.pending = run.link.set_mode(run.flavor.offboard.set_mode_params)

    def _step_entering_offboard(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if self._mode_reached(run, tel, run.flavor.offboard, now):
            self._to_start(run, tel, now)

    def _step_to_start(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        assert isinstance(run.source, StraightMove)  # _to_start streams the move
        if now - run.source_t0 >= run.source.duration and self._settled_at(tel, run.start_local):
            self._enter(run, Phase.AT_START, now)
            self._stream(run, Hold(run.start_local.copy()), now)
        elif now - run.since > self.config.takeoff_timeout_s + run.source.duration:
            self._fault(run, "did not reach its start point", now)

    def _step_flying(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        assert self._t0 is not None and run.plan_local is not None  # set before FLYING
        t = now - self._t0
        if t >= run.plan_local.final_time and self._settled_at(tel, run.goal_local):
            self._enter(run, Phase.AT_GOAL, now, flight_time_s=round(t, 3))
            self._stream(run, Hold(run.goal_local.copy()), now)
        elif t > run.plan_local.final_time + ARRIVAL_GRACE_S:
            self._fault(run, f"did not reach its goal {ARRIVAL_GRACE_S:g} s after its plan ended", now)

    def _step_holding(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        self._keep_mode(run, tel, run.flavor.hold, now)

    def _step_landing(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if not tel.armed or tel.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
            run.streaming = False
            self._enter(run, Phase.LANDED, now)
        elif now - run.since > LANDING_TIMEOUT_S:
            run.streaming = False
            self._enter(
                run,
                Phase.PILOT,
                now,
                reason=f"landing not confirmed after {LANDING_TIMEOUT_S:g} s: "
                "left to the pilot and the autopilot",
            )
        else:
            self._keep_mode(run, tel, run.flavor.land, now)

    def _step_lost(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        # Left to its failsafe; the mission already reacted. If the link comes back, say what
        # came back, but never take it back into a mission that went on without it.
        if run.back_at is None and now - tel.last_message <= self.config.link_timeout_s:
            run.back_at = now
        if (
            run.back_at is not None
            and not run.back_reported
            and (tel.position_time > run.back_at or now - run.back_at > BACK_REPORT_WAIT_S)
        ):
            # A position's boot time tells a reboot from a link that was only cut.
            run.back_reported = True
            fresh = tel.position_time > run.back_at
            rebooted = fresh and run.lost_boot_ms is not None and tel.position_boot_ms < run.lost_boot_ms
            self.events.emit(
                "vehicle_back",
                vehicle=run.name,
                after_s=round(run.back_at - run.since, 2),
                rebooted=rebooted,
                armed=tel.armed,
                mode=run.flavor.mode_name(tel.custom_mode),
                boot_s=tel.position_boot_ms / 1e3 if fresh else None,
                action="not taken back: left to its pilot or failsafe",
            )

    def _wait_ready(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if tel.system_id is not None and now - run.requested_at > 2.0:
            # Ask for what we need (ArduPilot sends nothing unasked), and again every 2 s
            # until it comes: commands on a lossy link may be lost.
            run.requested_at = now
            for message_id, rate in STREAMS.items():
                run.link.request_message_interval(message_id, rate)
            for message_id in ONE_SHOT:
                if message_id != mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN or tel.origin is None:
                    run.link.request_message(message_id)
        airborne = airborne_problem(tel, run.flavor)
        if airborne:
            self._fault(run, airborne, now)
            return
        missing = not_ready(tel, now)
        if run.plan_local is not None and origin_moved(run.origin, tel.origin):
            self.events.emit("vehicle_origin_changed", vehicle=run.name, origin=tel.origin)
            run.plan_local = None  # not armed yet: re-anchor the plan on the new origin
        if not missing and run.plan_local is None:
            assert tel.origin is not None  # not_ready() said nothing is missing
            run.origin = GeoPoint(*tel.origin)
            run.plan_local = in_vehicle_frame(run.plan, self.mission.origin, run.origin)
            self.events.emit(
                "vehicle_origin",
                vehicle=run.name,
                system_id=tel.system_id,
                origin={"lat": run.origin.lat, "lon": run.origin.lon, "alt": run.origin.alt},
                position=tel.position,
                start_local=run.start_local,
            )
            twins = [r.name for r in self.runs.values() if r is not run and r.link.system_id == tel.system_id]
            problem = (
                (
                    f"is the same autopilot (system {tel.system_id}) as {', '.join(twins)}: give each "
                    "vehicle its own link or system_id"
                )
                if twins
                else takeoff_problem(tel, run.start_local, run.plan.position[0], run.origin, self.mission)
            )
            if problem:
                self._fault(run, problem, now)
                return
        run.ready = not missing and run.plan_local is not None
        if missing:
            if now - self._started > self.config.health_timeout_s:
                self._fault(run, f"not ready to fly after {self.config.health_timeout_s:g} s: {missing}", now)
            return
        # Every vehicle ready now (not once, earlier) before any arms.
        if (
            run.phase is Phase.WAITING
            and all(r.ready or r.phase is not Phase.WAITING for r in self.runs.values())
            and self.state is MissionState.PREPARING
        ):
            # Every vehicle ready before any arms: a vehicle that never becomes healthy
            # keeps the whole mission on the ground.
            if run.flavor.offboard_before_arming:
                self._enter(run, Phase.ENTERING_GUIDED, now)
                run.pending = run.link.set_mode(run.flavor.offboard.set_mode_params)
            else:
                self._after_guided(run, tel, now)

    def _after_guided(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        airborne = airborne_problem(tel, run.flavor)  # taken off while entering GUIDED
        if airborne:
            self._fault(run, airborne, now)
            return
        self._enter(run, Phase.ARMING, now)
        run.pending = run.link.arm()

    def _to_start(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        assert tel.position is not None  # seen before arming (not_ready), and never unset
        move = StraightMove.with_peak_speed(tel.position.copy(), run.start_local, self.transfer_speed)
        self._enter(run, Phase.TO_START, now, duration_s=round(move.duration, 3))
        self._stream(run, move, now)

    def _mode_reached(self, run: VehicleRun, tel: Telemetry, mode, now: float) -> bool:
        if tel.custom_mode == mode.custom_mode:
            return True
        if now - run.since > MODE_TIMEOUT_S:
            why = run.pending.describe() if run.pending is not None else "no answer"
            self._fault(
                run, f"mode {mode.name} not entered in {MODE_TIMEOUT_S:g} s ({why}){self._texts(run)}", now
            )
        elif (
            run.pending is None
            or run.pending.timed_out
            or (run.pending.done and now - run.pending.sent_at > 1.0)
        ):
            run.pending = run.link.set_mode(mode.set_mode_params)  # ask again
        return False

    def _keep_mode(self, run: VehicleRun, tel: Telemetry, mode, now: float) -> None:
        """Get the vehicle into ``mode`` and keep a hold setpoint streaming until it is there
        (a PX4 in OFFBOARD must never see the stream stop before it has left OFFBOARD)."""
        if tel.custom_mode == mode.custom_mode:
            if not run.mode_seen:
                run.mode_seen = True
                run.streaming = False
                self.events.emit("vehicle_mode", vehicle=run.name, mode=mode.name)
            return
        if run.mode_seen:
            # It was in the mode we commanded and left it: a pilot or the autopilot's own
            # failsafe (RTL, battery, geofence) took over. Never fight it.
            run.streaming = False
            self._enter(
                run,
                Phase.PILOT,
                now,
                reason=f"left {mode.name} for {run.flavor.mode_name(tel.custom_mode)}: "
                "pilot or autopilot took over",
            )
            return
        if (
            run.pending is None
            or run.pending.timed_out
            or (run.pending.done and now - run.pending.sent_at > 1.0)
        ):
            run.pending = run.link.set_mode(mode.set_mode_params)

    def _settled_at(self, tel: Telemetry, point: np.ndarray) -> bool:
        tolerance = self.config.arrival_tolerance_m
        return (
            tel.position is not None
            and tel.velocity is not None  # set with the position
            and float(np.linalg.norm(tel.position - point)) <= tolerance
            and float(np.linalg.norm(tel.velocity)) <= SETTLED_SPEED_M_S
        )

    def _texts(self, run: VehicleRun) -> str:
        texts = run.link.statustexts_since(run.since - 1.0)
        return f"; autopilot said: {' | '.join(texts[-3:])}" if texts else ""

    # ------------------------------------------------------------------ monitors and faults
    def _monitor(self, run: VehicleRun, tel: Telemetry, now: float) -> None:
        if run.phase in FINAL_PHASES or run.phase is Phase.WAITING:
            return
        lost = link_lost(now, max(tel.last_message, run.since), self.config.link_timeout_s)
        if lost:
            run.streaming = False
            run.lost_boot_ms = tel.position_boot_ms if tel.position is not None else None
            self._enter(run, Phase.LOST, now, reason=lost)
            self._fault(run, lost, now)
            return
        moved = origin_moved(run.origin, tel.origin)
        if moved and run.phase not in (Phase.HOLDING, Phase.LANDING):
            self._fault(run, moved, now)  # the plan's anchor moved: flying on would fly elsewhere
            return
        # Positions stopped while other messages still come (a stream reset, an estimator that
        # stopped publishing): flying blind. Longer than the link timeout, so a dead link is
        # reported as the lost link it is.
        blind_after = max(POSITION_STALE_FACTOR * self.config.link_timeout_s, POSITION_STALE_MIN_S)
        if run.phase in GUIDED_PHASES and now - tel.position_time > blind_after:
            self._fault(run, f"no LOCAL_POSITION_NED for {now - tel.position_time:.2f} s: flying blind", now)
            return
        if run.phase in GUIDED_PHASES:
            changed = mode_changed(
                run.flavor.mode_name(tel.custom_mode),
                run.flavor.offboard.name,
                tel.custom_mode,
                run.flavor.offboard.custom_mode,
            )
            if changed:
                run.streaming = False
                self._enter(run, Phase.PILOT, now, reason=changed)
                self._fault(run, changed, now)
                return
            # Only fresh telemetry is judged: a stale position against a moving setpoint is a
            # link problem (reported by link_lost), not a tracking error.
            fresh = now - tel.position_time <= min(TRACKING_MAX_AGE_S, self.config.link_timeout_s / 2)
            if run.recent and tel.position is not None and fresh:
                # The position arrives up to a round trip after the setpoint it answers: judge
                # it against the nearest setpoint of that window, not the latest alone.
                recent = np.array([p for _, p in run.recent])
                if run.phase is Phase.FLYING:
                    run.max_tracking_error = max(
                        run.max_tracking_error, tracking_distance(tel.position, recent)
                    )
                far = tracking_error(tel.position, recent, self.config.tracking_limit_m)
                if far:
                    self._fault(run, far, now)

    def _fault(self, run: VehicleRun | None, reason: str, now: float) -> None:
        who = f"{run.name}: " if run is not None else ""
        if run is not None and run.fault is None:
            run.fault = reason
        if self.state in (
            MissionState.ABORTED,
            MissionState.LANDING,
            MissionState.FINISHED,
            MissionState.FAILED,
        ):
            self.events.emit(
                "fault", vehicle=run.name if run else None, reason=reason, action="already holding"
            )
            return
        anyone_flying = any(
            r.phase not in (Phase.WAITING, Phase.ENTERING_GUIDED, Phase.GROUNDED) for r in self.runs.values()
        )
        self.outcome.reason = who + reason
        if not anyone_flying:
            self.state = MissionState.FAILED
            self.events.emit(
                "fault",
                vehicle=run.name if run else None,
                reason=reason,
                action="mission failed, nothing armed",
            )
            for r in self.runs.values():
                if r.phase not in FINAL_PHASES:
                    self._enter(r, Phase.GROUNDED, now)
            return
        self.state = MissionState.ABORTED
        self._fault_time = now
        self.events.emit(
            "fault", vehicle=run.name if run else None, reason=reason, action="all vehicles hold"
        )
        for r in self.runs.values():
            self._hold(r, now)

    def _hold(self, run: VehicleRun, now: float) -> None:
        if run.phase in FINAL_PHASES or run.phase in (Phase.HOLDING, Phase.LANDING):
            return
        if run.phase in (Phase.WAITING, Phase.ENTERING_GUIDED):
            self._enter(run, Phase.GROUNDED, now)
            return
        tel = run.link.snapshot()
        if run.phase is Phase.ARMING or (
            tel.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and not run.streaming
        ):
            self._enter(run, Phase.LANDING, now)  # armed on the ground: land = disarm
            return
        here = tel.position.copy() if tel.position is not None else run.setpoint
        self._enter(run, Phase.HOLDING, now)
        if here is not None and (run.streaming or run.phase in GUIDED_PHASES):
            self._stream(run, Hold(here), now)  # hold by setpoint until the hold mode is in
        run.pending = run.link.set_mode(run.flavor.hold.set_mode_params)

    def _land_all(self, now: float, why: str) -> None:
        if self.state in (MissionState.FINISHED, MissionState.FAILED):
            return
        if self.state in (MissionState.PREPARING, MissionState.FLYING) and not self.outcome.reason:
            self.outcome.reason = f"landed before completion ({why})"
        self.events.emit("landing", reason=why)
        self.state = MissionState.LANDING
        for r in self.runs.values():
            if r.phase in FINAL_PHASES or r.phase is Phase.LANDING:
                continue
            if r.phase in (Phase.WAITING, Phase.ENTERING_GUIDED):
                self._enter(r, Phase.GROUNDED, now)
                continue
            streaming = r.streaming
            self._enter(r, Phase.LANDING, now)
            if streaming:  # until LAND is in, hold where it is (never the previous source)
                tel = r.link.snapshot()
                here = tel.position.copy() if tel.position is not None else r.setpoint
                if here is not None:
                    self._stream(r, Hold(here), now)
                else:
                    r.streaming = False
            r.pending = r.link.set_mode(r.flavor.land.set_mode_params)

    # ------------------------------------------------------------------ the mission
    def _step_mission(self, now: float) -> None:
        runs = list(self.runs.values())
        if self.state is MissionState.PREPARING:
            if all(r.phase is Phase.AT_START for r in runs):
                # One shared start time for every vehicle, on the tick grid.
                self._t0 = now + math.ceil(START_LEAD_S / self.period) * self.period
                self.outcome.t0_mono = self._t0
                self.outcome.t0_unix = time.time() + (self._t0 - time.monotonic())
                self.state = MissionState.FLYING
                self.events.emit(
                    "mission_start",
                    mission=self.mission.name,
                    t0_mono=self._t0,
                    t0_unix=self.outcome.t0_unix,
                    final_time_s=self.plan.final_time,
                )
                for r in runs:
                    self._enter(r, Phase.FLYING, now)
                    r.streaming = True
        elif self.state is MissionState.FLYING:
            if all(r.phase is Phase.AT_GOAL for r in runs):
                assert self._t0 is not None  # set with MissionState.FLYING
                self.state = MissionState.COMPLETE
                self.outcome.completed_unix = time.time()
                self.events.emit(
                    "mission_complete",
                    mission=self.mission.name,
                    flight_time_s=now - self._t0,
                    max_tracking_error_m=max(r.max_tracking_error for r in runs),
                )
                for r in runs:
                    self._hold(r, now)
        elif self.state is MissionState.ABORTED:
            if self._fault_time is not None and now - self._fault_time >= self.config.hold_then_land_s:
                self._land_all(now, f"holding for {self.config.hold_then_land_s:g} s after the fault")
        if self.state is MissionState.LANDING and all(r.phase in FINAL_PHASES for r in runs):
            self.state = MissionState.FINISHED

    # ------------------------------------------------------------------ setpoints
    def _send_setpoint(self, run: VehicleRun, now: float) -> None:
        if run.phase is Phase.FLYING:
            assert self._t0 is not None and run.plan_local is not None  # set before FLYING
            s = run.plan_local.sample(now - self._t0)
            p, v, a = s.position[0], s.velocity[0], s.accel_setpoint[0]  # a + g: kinematic
            # The autopilot's controller has no drag model: feed the drag forward, or it lags
            # until its velocity integrator catches up (PX4 SIH: ~1.5 m at 5 m/s).
            a = a + run.drag_per_s * v
        else:
            assert run.source is not None  # _stream() set it with streaming
            p, v, a = run.source.at(now - run.source_t0)
        run.setpoint = p
        run.recent.append((now, p))
        window = 2.0 * self.config.link_latency_s
        while run.recent and run.recent[0][0] < now - window:
            run.recent.popleft()
        try:
            run.link.send_setpoint(p, v, a, run.limits)
        except SetpointRefused as err:
            run.streaming = False
            self._fault(run, str(err), now)


#: What each phase does on a tick (the final phases GROUNDED, LANDED, PILOT: nothing).
MissionExecutor._PHASE_STEPS = {
    Phase.WAITING: MissionExecutor._wait_ready,
    Phase.ENTERING_GUIDED: MissionExecutor._step_entering_guided,
    Phase.ARMING: MissionExecutor._step_arming,
    Phase.TAKING_OFF: MissionExecutor._step_taking_off,
    Phase.PRE_STREAMING: MissionExecutor._step_pre_streaming,
    Phase.ENTERING_OFFBOARD: MissionExecutor._step_entering_offboard,
    Phase.TO_START: MissionExecutor._step_to_start,
    Phase.FLYING: MissionExecutor._step_flying,
    Phase.HOLDING: MissionExecutor._step_holding,
    Phase.LANDING: MissionExecutor._step_landing,
    Phase.LOST: MissionExecutor._step_lost,
}
