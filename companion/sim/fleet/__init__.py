"""A fleet of simulated vehicles served by ONE thread: fixed-step physics, telemetry and
all UDP links multiplexed with ``select`` (no busy waiting).

Ports and ids follow PX4 SITL's multi-vehicle convention. Vehicle ``i`` (0-based):

* system id ``i + 1``, autopilot component 1;
* API / offboard link: sends to ``127.0.0.1:14540+i`` (so MAVSDK's
  ``udpin://0.0.0.0:14540`` sees vehicle 0 with no configuration); bound locally to
  ``14580+i`` by the CLI (ephemeral by default in the Python API);
* ground-station link: sends to ``127.0.0.1:14550`` (all vehicles), bound to ``18570+i``.

Each link answers whoever last sent to it, so a client may also talk first from any port.

Time: simulated time advances by ``dt = 1 / physics_rate`` per step, with steps scheduled
on the wall clock at ``dt / speedup`` (real time by default). Telemetry schedules and all
timeouts (COM_OF_LOSS_T, GUID_TIMEOUT, ...) run on simulated time; link latency is wall time.

Faults: the loop never dies from vehicle code. A message whose handling raises is dropped,
a telemetry stream whose builder (or packing) raises is skipped that tick, a vehicle step
that raises is abandoned for that tick; each is counted in :class:`FleetStats` by kind and
logged once per kind (:mod:`companion.sim.isolation`), and every other message, stream and vehicle goes
on. The flavors refuse bad input before it gets that far, so the counters stay at zero
unless the simulator has a bug.

Layout: :mod:`.specs` (VehicleSpec, default ports, mission_specs), :mod:`.stats` (FleetStats),
:mod:`.build` (one vehicle and its links from a spec), :mod:`.loop` (FleetLoop: the select /
physics / telemetry loop and lockstep), :mod:`.fleet` (SimFleet: construction, access,
lifetime).
"""

from .build import FLAVORS, FleetDefaults, build_vehicle
from .fleet import SimFleet
from .loop import FleetLoop, _message_type, log
from .specs import (
    API_LOCAL_PORT_BASE,
    API_PORT_BASE,
    DEFAULT_HOME,
    GCS_LOCAL_PORT_BASE,
    GCS_PORT,
    VehicleSpec,
    mission_specs,
)
from .stats import FleetStats

__all__ = [
    "API_LOCAL_PORT_BASE",
    "API_PORT_BASE",
    "DEFAULT_HOME",
    "FLAVORS",
    "GCS_LOCAL_PORT_BASE",
    "GCS_PORT",
    "FleetDefaults",
    "FleetLoop",
    "FleetStats",
    "SimFleet",
    "VehicleSpec",
    "_message_type",
    "build_vehicle",
    "log",
    "mission_specs",
]
