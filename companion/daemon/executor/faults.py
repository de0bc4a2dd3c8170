"""The executor's monitors and fault handling: a tick's checks of one vehicle (link, origin,
stale position, mode, tracking), and what a fault does: every vehicle holds, or lands."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.vehicle import Telemetry

from ..monitors import link_lost, mode_changed, origin_moved, tracking_distance, tracking_error
from ..moves import Hold
from ..states import FINAL_PHASES, GUIDED_PHASES, MissionState, Phase, VehicleRun
from .base import POSITION_STALE_FACTOR, POSITION_STALE_MIN_S, TRACKING_MAX_AGE_S, ExecutorBase


class FaultHandling(ExecutorBase):
    """Monitors, faults, hold and land for every vehicle of the mission."""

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
