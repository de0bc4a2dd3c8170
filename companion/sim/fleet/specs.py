"""What a fleet is asked to simulate: the default ports and home of PX4 SITL's multi-vehicle
convention, :class:`VehicleSpec`, and the specs for a loaded mission."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from companion.mavlink.impairment import Impairment

from ..environment import NoiseSpec, WindSpec
from ..geo import GeoPoint, offset
from ..physics import AirframeParams

#: PX4 SITL's default home (Zurich, Irchel park), used when no home is given.
DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)
API_PORT_BASE = 14540  # the vehicle sends its API/offboard link here (+ index)
API_LOCAL_PORT_BASE = 14580  # ... from this local port (+ index), as PX4 SITL does
GCS_PORT = 14550  # the ground-station link goes here (all vehicles)
GCS_LOCAL_PORT_BASE = 18570


@dataclass
class VehicleSpec:
    """What to simulate for one vehicle; unset fields take the fleet's defaults."""

    name: str | None = None
    flavor: str = "px4"
    home: GeoPoint | None = None  # where it stands at start = its local NED origin
    system_id: int | None = None  # default index + 1
    api_port: int | None = None  # UDP port it sends its API link to (default base + i)
    api_local_port: int | None = None  # local port of that link (None = fleet default)
    gcs_port: int | None = None  # None = fleet default; 0 = no GCS link
    gps_delay: float = 0.0  # s of simulated time before GPS fix / home / origin
    yaw_deg: float = 0.0
    params: dict[str, float] = field(default_factory=dict)
    airframe: AirframeParams | None = None
    wind: WindSpec | None = None
    noise: NoiseSpec | None = None
    impairment: Impairment | None = None  # applied to both directions of both links
    #: A pilot's RC link, connected, sticks centred (PX4): position and altitude modes can run,
    #: commanded or as the offboard-loss fallback. Without it (PX4 SITL without a joystick)
    #: both need manual control and are refused, and COM_OBL_RC_ACT 0-2 fall back to RTL.
    manual_control: bool = False


def mission_specs(mission: Any, flavor: str = "px4") -> tuple[GeoPoint, list[VehicleSpec]]:
    """(mission origin, one VehicleSpec per mission vehicle) for a loaded mission.

    ``mission`` is a :class:`companion.mission.Mission` (from ``load_mission``), read only
    through ``origin``, ``vehicles[i].name`` and ``vehicles[i].start.position``: the simulator
    does not import the mission package. Each vehicle stands ON THE GROUND below its start
    point: its home is the start's north/east offset from the origin, at the origin's
    altitude, so every vehicle has its own home and local NED origin, as real vehicles do.
    """
    origin = mission.origin
    specs = [
        VehicleSpec(
            name=v.name,
            flavor=flavor,
            home=offset(origin, north=float(v.start.position[0]), east=float(v.start.position[1])),
        )
        for v in mission.vehicles
    ]
    return origin, specs
