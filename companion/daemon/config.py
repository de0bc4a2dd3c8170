"""The daemon's configuration file, ``companion.yaml``: schema, loading and validation.

Read with the mission loader's schema framework, so errors read the same:
``companion.yaml:7: vehicles[1].flavor: must be one of px4, ardupilot; got 'apm'``, all of them
at once. Relative paths (``mission_dir``, ``log_dir``, ``signing.key_file``) are taken from the
config file's folder, so the daemon behaves the same whatever its working directory.

Example::

    vehicles:
      - {name: alpha, url: "udpin:0.0.0.0:14540", flavor: px4}
      - {name: bravo, url: "udpin:0.0.0.0:14541", flavor: px4, system_id: 2}
    gcs: "udpout:127.0.0.1:14550"
    mission_dir: missions
    log_dir: logs
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mission.load import read_document
from companion.mission.schema_kit import (
    IDENTIFIER,
    NOT_BLANK,
    NOT_EMPTY_LIST,
    NUMBER,
    POSITIVE,
    Check,
    Choice,
    Field,
    Integer,
    ListOf,
    Record,
    Text,
)

FLAVOR_NAMES = ("px4", "ardupilot")

#: MAVLink system ids are 1..255 (0 is broadcast).
SYSTEM_ID = Check("in [1, 255]", lambda n: 1 <= n <= 255)
#: The component id DESIGN.md fixes for the daemon: MAV_COMP_ID_ONBOARD_COMPUTER.
DAEMON_COMPONENT_ID = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
NON_NEGATIVE_DRAG = Check("in [0, 5] 1/s", lambda x: 0 <= x <= 5)
SETPOINT_RATE = Check("in [5, 200] Hz", lambda r: 5 <= r <= 200)


@dataclass(frozen=True)
class VehicleConfig:
    name: str  # the mission's vehicle name
    url: str  # pymavlink connection string
    flavor: str  # "px4" | "ardupilot"
    system_id: int | None = None  # None: the first autopilot heartbeat's
    #: 1/s, the airframe's linear drag (identified from a flight log: drag acceleration / air
    #: speed). The plan is a point mass without drag; the daemon adds drag_per_s * v to the
    #: acceleration feed-forward so the autopilot does not lag by drag/position-gain at speed.
    drag_per_s: float = 0.0


@dataclass(frozen=True)
class SigningConfig:
    key_file: Path | None = None
    key: bytes | None = None  # the 32-byte MAVLink 2 secret key read from key_file


def read_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key from a file: 64 hexadecimal digits (whitespace ignored), or
    exactly 32 raw bytes. Raises ValueError saying what is wrong (never shows the key)."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise ValueError(f"cannot read the key file: {err.strerror or err}") from None
    text = data.decode("ascii", "replace").strip()
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    if len(data) == 32:
        return data
    raise ValueError(f"a key file holds 64 hex digits or 32 raw bytes; this one holds {len(data)} bytes")


@dataclass(frozen=True)
class DaemonConfig:
    vehicles: tuple[VehicleConfig, ...]
    gcs: str | None = None  # pymavlink URL for ground stations and `companion upload`
    mission_dir: Path = Path("missions")
    log_dir: Path = Path("logs")
    system_id: int = 1  # the daemon's own MAVLink system id (component is always 191)
    setpoint_rate_hz: float = 50.0
    tracking_limit_m: float = 2.0  # |position - setpoint| that counts as a tracking fault
    link_timeout_s: float = 0.5  # no message from a vehicle for this long: the link is lost
    # One-way delay the link may add. A position report is then up to twice this behind the
    # setpoint stream (setpoint out, position back), so tracking is judged against the
    # setpoints of that window, not the latest one alone.
    link_latency_s: float = 0.25
    hold_then_land_s: float = 10.0  # after a fault, hold this long, then land
    health_timeout_s: float = 60.0  # a vehicle not ready to arm by then: the mission fails
    takeoff_timeout_s: float = 60.0  # airborne and at the start point by then, or fail
    transfer_speed_m_s: float = 1.0  # peak speed flying from the takeoff point to the start
    arrival_tolerance_m: float = 0.2  # at start / at goal within this distance (and settled)
    signing: SigningConfig = SigningConfig()
    source: str = "<config>"

    def vehicle(self, name: str) -> VehicleConfig:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(name)


_DEFAULT = DaemonConfig(vehicles=())

VEHICLE = Record(
    (
        Field("name", Text(), required=True, check=IDENTIFIER, doc="the mission's vehicle name"),
        Field(
            "url",
            Text(),
            required=True,
            check=NOT_BLANK,
            doc="pymavlink connection: `udpin:0.0.0.0:14540`, `tcp:127.0.0.1:5760`, `/dev/ttyACM0,921600`",
        ),
        Field("flavor", Choice(FLAVOR_NAMES), required=True, doc="autopilot: px4 or ardupilot"),
        Field(
            "system_id",
            Integer(),
            check=SYSTEM_ID,
            doc="the autopilot's system id (default: the first heartbeat's)",
        ),
        Field("drag_per_s", NUMBER, check=NON_NEGATIVE_DRAG, doc="linear drag, 1/s, fed forward (default 0)"),
    ),
    make=VehicleConfig,
)

SIGNING = Record(
    (Field("key_file", Text(), check=NOT_BLANK, doc="file holding the 32-byte MAVLink 2 signing key"),),
)


SCHEMA = Record(
    (
        Field("vehicles", ListOf(VEHICLE), required=True, check=NOT_EMPTY_LIST, doc="the autopilots"),
        Field("gcs", Text(), check=NOT_BLANK, doc="pymavlink URL of the ground-station link"),
        Field("mission_dir", Text(), check=NOT_BLANK, doc="where missions are stored"),
        Field("log_dir", Text(), check=NOT_BLANK, doc="where .tlog and event logs go"),
        Field("system_id", Integer(), check=SYSTEM_ID, doc="the daemon's own system id"),
        Field("setpoint_rate_hz", NUMBER, check=SETPOINT_RATE, doc="setpoint stream rate"),
        Field("tracking_limit_m", NUMBER, check=POSITIVE, doc="tracking-error bound"),
        Field("link_timeout_s", NUMBER, check=POSITIVE, doc="silence that counts as a lost link"),
        Field(
            "link_latency_s",
            NUMBER,
            check=POSITIVE,
            doc="one-way link delay allowed for when judging tracking",
        ),
        Field("hold_then_land_s", NUMBER, check=POSITIVE, doc="hold time after a fault before landing"),
        Field(
            "health_timeout_s", NUMBER, check=POSITIVE, doc="time for every vehicle to become ready to arm"
        ),
        Field("takeoff_timeout_s", NUMBER, check=POSITIVE, doc="time to be airborne at the start point"),
        Field("transfer_speed_m_s", NUMBER, check=POSITIVE, doc="peak speed to the start point"),
        Field("arrival_tolerance_m", NUMBER, check=POSITIVE, doc="distance that counts as arrived"),
        Field("signing", SIGNING, doc="MAVLink 2 signing"),
    ),
)


def _resolve(base: Path, value: str | None, default: Path) -> Path:
    path = Path(value) if value is not None else default
    return path if path.is_absolute() else (base / path)


def _cross_checks(raw: dict[str, Any], report) -> None:
    """Problems across entries (run even when some entries are bad: those are skipped)."""
    seen: dict[str, int] = {}
    vehicles = raw.get("vehicles")
    for i, v in enumerate(vehicles if isinstance(vehicles, list) else []):
        if not isinstance(v, VehicleConfig):
            continue
        if v.name in seen:
            report(
                f"vehicles[{i}].name", f"duplicate vehicle name {v.name!r} (also vehicles[{seen[v.name]}])"
            )
        seen.setdefault(v.name, i)


def load_config(path: str | Path) -> DaemonConfig:
    """Read and validate ``companion.yaml``; raises MissionError (every problem, with lines)."""
    base = Path(path).resolve().parent
    keys: dict[str, bytes] = {}

    def checks(raw: dict[str, Any], report) -> None:
        _cross_checks(raw, report)
        signing = raw.get("signing")
        key = signing.get("key_file") if isinstance(signing, dict) else None
        if isinstance(key, str):  # read now, so a bad key file is reported at its line
            key_path = _resolve(base, key, Path(key))
            try:
                keys["key"] = read_signing_key(key_path)
            except ValueError as err:
                report("signing.key_file", f"{key_path}: {err}")

    raw = read_document(path, SCHEMA, "a daemon config", "vehicles", check=checks)
    source = str(path)
    signing = raw.get("signing") or {}
    key = signing.get("key_file")
    key_path = None if key is None else _resolve(base, key, Path(key))
    secret = keys.get("key")
    return DaemonConfig(
        vehicles=tuple(raw["vehicles"]),
        gcs=raw.get("gcs"),
        mission_dir=_resolve(base, raw.get("mission_dir"), _DEFAULT.mission_dir),
        log_dir=_resolve(base, raw.get("log_dir"), _DEFAULT.log_dir),
        system_id=raw.get("system_id", _DEFAULT.system_id),
        setpoint_rate_hz=float(raw.get("setpoint_rate_hz", _DEFAULT.setpoint_rate_hz)),
        tracking_limit_m=float(raw.get("tracking_limit_m", _DEFAULT.tracking_limit_m)),
        link_timeout_s=float(raw.get("link_timeout_s", _DEFAULT.link_timeout_s)),
        link_latency_s=float(raw.get("link_latency_s", _DEFAULT.link_latency_s)),
        hold_then_land_s=float(raw.get("hold_then_land_s", _DEFAULT.hold_then_land_s)),
        health_timeout_s=float(raw.get("health_timeout_s", _DEFAULT.health_timeout_s)),
        takeoff_timeout_s=float(raw.get("takeoff_timeout_s", _DEFAULT.takeoff_timeout_s)),
        transfer_speed_m_s=float(raw.get("transfer_speed_m_s", _DEFAULT.transfer_speed_m_s)),
        arrival_tolerance_m=float(raw.get("arrival_tolerance_m", _DEFAULT.arrival_tolerance_m)),
        signing=SigningConfig(key_path, secret),
        source=source,
    )
