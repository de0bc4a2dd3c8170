"""Building one simulated vehicle from its :class:`~.specs.VehicleSpec` and the fleet's
defaults: its configuration, its flavor, and its API and ground-station links."""

from __future__ import annotations

import math
import random
from collections.abc import Container
from dataclasses import dataclass
from pathlib import Path

from companion.mavlink.impairment import Impairment
from companion.mavlink.link import UdpLink
from companion.mavlink.tlog import TlogWriter

from ..ardupilot import ArduPilotVehicle
from ..environment import NoiseSpec, WindSpec
from ..geo import GeoPoint, offset
from ..physics import AirframeParams
from ..px4 import Px4Vehicle
from ..vehicle import SimVehicle, VehicleConfig, VehicleLink
from .specs import VehicleSpec

FLAVORS = {"px4": Px4Vehicle, "ardupilot": ArduPilotVehicle}


@dataclass(frozen=True)
class FleetDefaults:
    """What a VehicleSpec leaves unset is taken from here (SimFleet's keyword arguments)."""

    api_port_base: int
    api_local_port_base: int | None
    gcs_port: int | None
    gcs_local_port_base: int | None
    remote_host: str
    bind_host: str
    wind: WindSpec
    noise: NoiseSpec
    impairment: Impairment
    spacing: float
    default_home: GeoPoint
    tlog_dir: str | Path | None
    seed: int
    follow_sender: str


def build_vehicle(
    i: int,
    spec: VehicleSpec,
    d: FleetDefaults,
    links: list[tuple[SimVehicle, VehicleLink]],
    tlogs: list[TlogWriter],
    names: Container[str],
) -> SimVehicle:
    """Vehicle ``i`` of the fleet; each link (and tlog) is appended to ``links`` (``tlogs``)
    as soon as it is open, so the caller can close it if a later one fails. ``names`` are
    the names already taken."""
    flavor = spec.flavor.lower()
    if flavor not in FLAVORS:
        raise ValueError(f"unknown flavor {spec.flavor!r} (px4 or ardupilot)")
    name = spec.name or f"vehicle{i}"
    if name in names:
        raise ValueError(f"duplicate vehicle name {name!r}")
    home = spec.home or offset(d.default_home, north=0.0, east=i * d.spacing)
    cfg = VehicleConfig(
        index=i,
        name=name,
        system_id=spec.system_id or i + 1,
        home=home,
        gps_delay=spec.gps_delay,
        yaw=math.radians(spec.yaw_deg),
        airframe=spec.airframe or AirframeParams(),
        wind=spec.wind or d.wind,
        noise=spec.noise or d.noise,
        params=dict(spec.params),
        seed=d.seed * 1000 + i,
        manual_control=spec.manual_control,
    )
    vehicle = FLAVORS[flavor](cfg)
    imp = spec.impairment or d.impairment
    rng = random.Random(d.seed * 7919 + i)

    def make_link(kind: str, remote_port: int, local_port: int) -> None:
        _open_link(
            vehicle, kind, (d.remote_host, remote_port), (d.bind_host, local_port), d, imp, rng, links, tlogs
        )

    api_port = spec.api_port if spec.api_port is not None else d.api_port_base + i
    api_local = (
        spec.api_local_port
        if spec.api_local_port is not None
        else (d.api_local_port_base + i if d.api_local_port_base else 0)
    )
    make_link("api", api_port, api_local)
    g_port = spec.gcs_port if spec.gcs_port is not None else d.gcs_port
    if g_port:
        g_local = d.gcs_local_port_base + i if d.gcs_local_port_base else 0
        make_link("gcs", g_port, g_local)
    return vehicle


def _open_link(
    vehicle: SimVehicle,
    kind: str,
    remote: tuple[str, int],
    local: tuple[str, int],
    d: FleetDefaults,
    imp: Impairment,
    rng: random.Random,
    links: list[tuple[SimVehicle, VehicleLink]],
    tlogs: list[TlogWriter],
) -> None:
    """Open ``vehicle``'s ``kind`` link ("api" or "gcs"), with its tlog if the fleet keeps them."""
    tlog = None
    if d.tlog_dir is not None:
        tlog = TlogWriter(Path(d.tlog_dir) / f"{vehicle.name}_{kind}.tlog")
        tlogs.append(tlog)
    # Packets of one tick share a datagram (as PX4 does on UDP): fewer syscalls.
    link = UdpLink(
        local,
        remote,
        source_system=vehicle.system_id,
        source_component=vehicle.COMPONENT_ID,
        outbound=imp,
        inbound=imp,
        tlog=tlog,
        rng=random.Random(rng.random()),
        name=f"{vehicle.name}/{kind}",
        batch_bytes=1200,
        follow_sender=d.follow_sender,
    )
    links.append((vehicle, vehicle.add_link(link, kind)))
