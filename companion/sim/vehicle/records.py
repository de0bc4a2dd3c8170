"""What describes a simulated vehicle from outside: its configuration, the truth snapshot
tests read, a link with its stream table, and the MAV_RESULT codes and COMMAND_LONG
parameter rule its command handlers share."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.link import UdpLink

from ..environment import NoiseSpec, WindSpec
from ..geo import GeoPoint
from ..physics import AirframeParams
from ..streams import StreamSchedule

MAV_RESULT_ACCEPTED = mav.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED = mav.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
MAV_RESULT_FAILED = mav.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks / allow in flight


def param(value: float, default: float) -> float:
    """A COMMAND_LONG parameter, with NaN meaning "use the default"."""
    return default if value is None or not math.isfinite(value) else float(value)


@dataclass
class VehicleConfig:
    """Everything a vehicle needs to exist; built by the fleet from a VehicleSpec."""

    index: int
    name: str
    system_id: int
    home: GeoPoint
    gps_delay: float = 0.0  # s of simulated time until the GPS has a fix
    yaw: float = 0.0  # rad, initial heading
    airframe: AirframeParams = field(default_factory=AirframeParams)
    wind: WindSpec = field(default_factory=WindSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    params: Mapping[str, float] = field(default_factory=dict)  # parameter overrides
    seed: int = 0
    manual_control: bool = False  # a pilot's RC link, sticks centred (VehicleSpec.manual_control)


@dataclass(frozen=True)
class TruthState:
    """A consistent snapshot of one vehicle, for tests and tools (not sent on the wire)."""

    time: float
    position: np.ndarray  # true local NED (this vehicle's own origin), m
    velocity: np.ndarray
    acceleration: np.ndarray
    roll: float
    pitch: float
    yaw: float
    thrust: float  # collective specific thrust, m/s^2
    on_ground: bool
    geo: GeoPoint  # true WGS-84 position (before a GPS fix: from the configured home)
    estimate_position: np.ndarray
    armed: bool
    mode: str
    landed: bool
    failsafe: str | None
    setpoint_position: np.ndarray
    setpoint_velocity: np.ndarray
    setpoint_acceleration: np.ndarray


class VehicleLink:
    """A UDP link of a vehicle with its own telemetry stream table."""

    def __init__(self, link: UdpLink, kind: str, streams: StreamSchedule) -> None:
        self.link = link
        self.kind = kind  # "api" (offboard / onboard link) or "gcs"
        self.streams = streams
