"""The executor's state and the small acts every layer uses: entering a phase, streaming a
setpoint source, the settled test, the autopilot's recent STATUSTEXTs; and its timing constants."""

from __future__ import annotations

import logging
import threading

import numpy as np

from companion.mavlink.flavors import Flavor
from companion.mavlink.setpoint import SetpointLimits
from companion.mavlink.vehicle import Telemetry, VehicleLink
from companion.mission.model import GRAVITY, Mission
from companion.plan.planner import Plan

from ..config import DaemonConfig
from ..events import EventLog
from ..states import MissionOutcome, MissionState, Phase, VehicleRun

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


class ExecutorBase:
    """The state of one mission's execution (see :mod:`companion.daemon.executor`)."""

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

    # ------------------------------------------------------------------ shared acts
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
