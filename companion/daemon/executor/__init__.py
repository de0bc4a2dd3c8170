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

Layout, each layer a subclass of the one before: :mod:`.base` (state, shared acts, timing
constants), :mod:`.faults` (monitors, faults, hold, land), :mod:`.phases` (one handler per
vehicle phase), :mod:`.loop` (:class:`MissionExecutor`: requests, the tick loop, the mission's
state machine, setpoints).
"""

from ..states import FINAL_PHASES, GUIDED_PHASES, MissionOutcome, MissionState, Phase, VehicleRun
from .base import (
    ARRIVAL_GRACE_S,
    BACK_REPORT_WAIT_S,
    LANDING_TIMEOUT_S,
    MODE_TIMEOUT_S,
    POSITION_STALE_FACTOR,
    POSITION_STALE_MIN_S,
    PRE_STREAM_S,
    SETTLED_SPEED_M_S,
    START_LEAD_S,
    TAKEOFF_TOLERANCE_M,
    TRACKING_MAX_AGE_S,
    ExecutorBase,
    log,
)
from .faults import FaultHandling
from .loop import MissionExecutor
from .phases import PhaseSteps

__all__ = [
    "ARRIVAL_GRACE_S",
    "BACK_REPORT_WAIT_S",
    "FINAL_PHASES",
    "GUIDED_PHASES",
    "LANDING_TIMEOUT_S",
    "MODE_TIMEOUT_S",
    "POSITION_STALE_FACTOR",
    "POSITION_STALE_MIN_S",
    "PRE_STREAM_S",
    "SETTLED_SPEED_M_S",
    "START_LEAD_S",
    "TAKEOFF_TOLERANCE_M",
    "TRACKING_MAX_AGE_S",
    "ExecutorBase",
    "FaultHandling",
    "MissionExecutor",
    "MissionOutcome",
    "MissionState",
    "Phase",
    "PhaseSteps",
    "VehicleRun",
    "log",
]
