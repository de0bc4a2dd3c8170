"""The executor's states: each vehicle's :class:`Phase` and memory (:class:`VehicleRun`), the
mission's :class:`MissionState` and :class:`MissionOutcome`. Data only; the transitions are in
:mod:`companion.daemon.executor`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from companion.mavlink.flavors import Flavor
from companion.mavlink.setpoint import SetpointLimits
from companion.mavlink.vehicle import PendingCommand, VehicleLink
from companion.mission.model import GeoPoint
from companion.plan.trajectory import VehicleTrajectory

from .moves import Hold, StraightMove


class Phase(str, Enum):
    WAITING = "waiting"
    ENTERING_GUIDED = "entering_guided"
    ARMING = "arming"
    TAKING_OFF = "taking_off"
    PRE_STREAMING = "pre_streaming"
    ENTERING_OFFBOARD = "entering_offboard"
    TO_START = "to_start"
    AT_START = "at_start"
    FLYING = "flying"
    AT_GOAL = "at_goal"
    HOLDING = "holding"
    LANDING = "landing"
    LANDED = "landed"
    GROUNDED = "grounded"  # never took off (mission failed before its arming)
    LOST = "lost"  # link lost: left to the autopilot's own failsafe
    PILOT = "pilot"  # a pilot (or the autopilot) took over: hands off


#: Phases in which the daemon's setpoints are what the vehicle follows.
GUIDED_PHASES = {Phase.TO_START, Phase.AT_START, Phase.FLYING, Phase.AT_GOAL}
#: Phases after which nothing more is done for a vehicle.
FINAL_PHASES = {Phase.LANDED, Phase.GROUNDED, Phase.LOST, Phase.PILOT}


class MissionState(str, Enum):
    PREPARING = "preparing"
    FLYING = "flying"
    COMPLETE = "complete"  # every vehicle at its goal, holding
    ABORTED = "aborted"  # a fault: every vehicle holding, then landing
    LANDING = "landing"
    FINISHED = "finished"  # every vehicle landed (or out of reach)
    FAILED = "failed"  # ended before any vehicle armed: nothing flew


@dataclass
class VehicleRun:
    """One vehicle's part in a mission and its state machine's memory."""

    name: str
    link: VehicleLink
    flavor: Flavor
    limits: SetpointLimits
    plan: VehicleTrajectory  # mission frame
    drag_per_s: float = 0.0  # fed forward: acceleration setpoint + drag * velocity
    phase: Phase = Phase.WAITING
    since: float = 0.0  # monotonic time the phase began
    plan_local: VehicleTrajectory | None = None  # vehicle frame, once the origin is known
    origin: GeoPoint | None = None
    source: Hold | StraightMove | None = None  # what is streamed outside FLYING
    source_t0: float = 0.0
    streaming: bool = False
    setpoint: np.ndarray | None = None  # position of the last setpoint computed
    recent: deque = field(default_factory=deque)  # (time, position) of the setpoints sent lately
    pending: PendingCommand | None = None
    takeoff_target_z: float = math.nan
    requested_at: float = 0.0  # last time streams / one-shot messages were requested
    fault: str | None = None
    max_tracking_error: float = 0.0
    ready: bool = False  # WAITING: every readiness condition holds on this tick
    mode_seen: bool = False  # HOLDING / LANDING: the commanded mode has been seen
    lost_boot_ms: int | None = None  # LOST: the autopilot's boot time in its last position
    back_at: float | None = None  # LOST: when its link came back (it is not taken back)
    back_reported: bool = False

    @property
    def start_local(self) -> np.ndarray:
        assert self.plan_local is not None, "no vehicle-frame plan before the origin is known"
        return self.plan_local.position[0]

    @property
    def goal_local(self) -> np.ndarray:
        assert self.plan_local is not None, "no vehicle-frame plan before the origin is known"
        return self.plan_local.position[-1]


@dataclass
class MissionOutcome:
    state: MissionState
    reason: str = ""
    t0_mono: float | None = None
    t0_unix: float | None = None
    completed_unix: float | None = None
    phases: dict[str, str] = field(default_factory=dict)
    max_tracking_error_m: float = 0.0
    ticks: int = 0
    late_ticks: int = 0
