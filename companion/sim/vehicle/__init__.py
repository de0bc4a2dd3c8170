"""One simulated vehicle: physics, navigation estimate, controller and the flavor-neutral
part of its flight stack (links, streams, parameters, commands common to PX4 and ArduPilot,
land detector, battery, GPS / home / origin).

* :mod:`.records`: VehicleConfig, TruthState, VehicleLink, the MAV_RESULT codes;
* :mod:`.core`: :class:`VehicleCore`, the state and the per-step update;
* :mod:`.inbound`: :class:`SimVehicle`, VehicleCore plus the inbound message handling.

Flavor subclasses (:mod:`companion.sim.px4`, :mod:`companion.sim.ardupilot`) supply the mode
machine, the flavor's commands, refusals and failsafes, and the HEARTBEAT / AUTOPILOT_VERSION
contents.

Frames: the vehicle's local NED origin is the point where its GPS got its first fix (it
stands on it at start), so every vehicle has its own origin; ``ground_z`` is 0 there.
All times are simulated seconds since the fleet started.
"""

from ..battery import Battery
from .core import VehicleCore, log
from .inbound import SimVehicle
from .records import (
    FORCE_MAGIC,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    TruthState,
    VehicleConfig,
    VehicleLink,
    param,
)

__all__ = [
    "Battery",
    "FORCE_MAGIC",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_DENIED",
    "MAV_RESULT_FAILED",
    "MAV_RESULT_TEMPORARILY_REJECTED",
    "MAV_RESULT_UNSUPPORTED",
    "SimVehicle",
    "TruthState",
    "VehicleConfig",
    "VehicleCore",
    "VehicleLink",
    "log",
    "param",
]
