"""The executor's run loop: requests from other threads, the deadline-scheduled tick (monitors,
phases, the mission's state, then every setpoint back to back) and the mission state machine."""

from __future__ import annotations

import math
import time
from contextlib import contextmanager

from companion.mavlink.vehicle import SetpointRefused

from ..states import FINAL_PHASES, MissionOutcome, MissionState, Phase, VehicleRun
from .base import START_LEAD_S, log
from .phases import PhaseSteps


class MissionExecutor(PhaseSteps):
    """Flies one planned mission (see :mod:`companion.daemon.executor`). Run :meth:`run` in its
    own thread."""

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
