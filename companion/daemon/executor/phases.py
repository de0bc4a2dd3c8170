"""The executor's vehicle phase handlers: what each :class:`Phase` does on a tick, from WAITING
(readiness, the plan anchored on the vehicle's origin) to LANDING and LOST."""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.flavors import ONE_SHOT, STREAMS
from companion.mavlink.vehicle import Telemetry
from companion.mission.model import GeoPoint
from companion.plan.trajectory import in_vehicle_frame

from ..monitors import origin_moved
from ..moves import Hold, StraightMove
from ..readiness import airborne_problem, not_ready, takeoff_problem
from ..states import MissionState, Phase, VehicleRun
from .base import (
    ARRIVAL_GRACE_S,
    BACK_REPORT_WAIT_S,
    LANDING_TIMEOUT_S,
    MODE_TIMEOUT_S,
    PRE_STREAM_S,
    TAKEOFF_TOLERANCE_M,
)
from .faults import FaultHandling


class PhaseSteps(FaultHandling):
    """One handler per vehicle phase, dispatched by :meth:`_step`."""

    #: What each phase does on a tick (set after the class, from its methods).
    _PHASE_STEPS: ClassVar[dict[Phase, Callable[[PhaseSteps, VehicleRun, Telemetry, float], None]]]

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
            problem = self._anchor_plan(run, tel)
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

    def _anchor_plan(self, run: VehicleRun, tel: Telemetry) -> str | None:
        """Anchor ``run``'s plan on the vehicle's GPS origin, now that nothing is missing;
        return what keeps the vehicle from flying it (another vehicle on the same autopilot,
        a start the takeoff cannot reach), or None."""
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
        if twins:
            return (
                f"is the same autopilot (system {tel.system_id}) as {', '.join(twins)}: give each "
                "vehicle its own link or system_id"
            )
        return takeoff_problem(tel, run.start_local, run.plan.position[0], run.origin, self.mission)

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


#: What each phase does on a tick (the final phases GROUNDED, LANDED, PILOT: nothing).
PhaseSteps._PHASE_STEPS = {
    Phase.WAITING: PhaseSteps._wait_ready,
    Phase.ENTERING_GUIDED: PhaseSteps._step_entering_guided,
    Phase.ARMING: PhaseSteps._step_arming,
    Phase.TAKING_OFF: PhaseSteps._step_taking_off,
    Phase.PRE_STREAMING: PhaseSteps._step_pre_streaming,
    Phase.ENTERING_OFFBOARD: PhaseSteps._step_entering_offboard,
    Phase.TO_START: PhaseSteps._step_to_start,
    Phase.FLYING: PhaseSteps._step_flying,
    Phase.HOLDING: PhaseSteps._step_holding,
    Phase.LANDING: PhaseSteps._step_landing,
    Phase.LOST: PhaseSteps._step_lost,
}
