"""Built-in MAVLink vehicle simulator: quadcopters that behave like PX4 or ArduPilot on the
wire. It is a separate vehicle: nothing here imports the planner, the plan or the daemon.

Python API::

    from companion.sim import SimFleet, VehicleSpec

    with SimFleet([VehicleSpec(flavor="px4"), VehicleSpec(flavor="ardupilot")],
                  api_port_base=24540) as fleet:
        ...                       # clients on udpin://127.0.0.1:24540 and :24541
        fleet.truth(0).position   # true local NED position of vehicle 0

Command line: ``companion sim`` (see :mod:`companion.sim.cli` and docs/sim.md).
"""

from .environment import NoiseSpec, WindSpec
from .fleet import (
    API_LOCAL_PORT_BASE,
    API_PORT_BASE,
    DEFAULT_HOME,
    GCS_LOCAL_PORT_BASE,
    GCS_PORT,
    FleetStats,
    SimFleet,
    VehicleSpec,
)
from .geo import GeoPoint
from .physics import AirframeParams
from .vehicle import SimVehicle, TruthState

__all__ = [
    "SimFleet",
    "VehicleSpec",
    "FleetStats",
    "TruthState",
    "SimVehicle",
    "GeoPoint",
    "AirframeParams",
    "WindSpec",
    "NoiseSpec",
    "DEFAULT_HOME",
    "API_PORT_BASE",
    "API_LOCAL_PORT_BASE",
    "GCS_PORT",
    "GCS_LOCAL_PORT_BASE",
]
