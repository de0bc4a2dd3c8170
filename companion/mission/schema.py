"""THE mission schema (DESIGN.md section 3): the declarative table ``SCHEMA`` of every field of
a mission file, with the single-value checks of its physical ranges.

``docs/mission_format.md`` is written by hand to match ``SCHEMA``; :func:`schema_rows` flattens
the table so a test keeps them in step. The limits the checks use are in
:mod:`companion.mission.limits`; the framework that reads the table is
:mod:`companion.mission.schema_kit`; the checks across fields are
:mod:`companion.mission.checks` and :mod:`companion.mission.resources`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from companion.scvx.settings import TRUST_REGION_NORMS

from .limits import (
    MAX_ALT_M,
    MAX_DISTANCE_M,
    MAX_FLIGHT_TIME_S,
    MAX_ITERATIONS,
    MAX_LINKS,
    MAX_NAME_CHARS,
    MAX_NODES,
    MAX_OBSTACLES,
    MAX_RADIUS_FACTOR,
    MAX_RADIUS_SCALED,
    MAX_ROD_M,
    MAX_SEPARATION_M,
    MAX_SPEED_MPS,
    MAX_THRUST_ACCEL,
    MAX_TILT_DEG,
    MAX_TOLERANCE,
    MAX_VEHICLES,
    MAX_WEIGHT,
    MIN_ALT_M,
    MIN_FLIGHT_TIME_S,
    MIN_RADIUS_M,
    MIN_RADIUS_SCALED,
    MIN_ROD_M,
    MIN_SEPARATION_M,
    MIN_SPEED_MPS,
    MIN_TILT_DEG,
    MIN_TOLERANCE,
    MIN_WEIGHT,
)
from .model import (
    GRAVITY,
    BoundaryState,
    Cylinder,
    GeoPoint,
    Link,
    PlannerSettings,
    ScvxSettings,
)
from .reader import ABSENT, join, show
from .schema_kit import (
    IDENTIFIER,
    NOT_BLANK,
    NOT_EMPTY_LIST,
    NUMBER,
    Check,
    Choice,
    Field,
    Integer,
    ListOf,
    NumberOrWord,
    Record,
    Seq,
    Text,
    all_of,
    in_closed,
    in_range,
    norm_at_most,
    not_below,
    strictly_increasing,
)
from .yaml12 import quote

# ---------------------------------------------------------------------------------------------
# Single-value checks of the physical ranges (limits.py gives the numbers and their reasons)
# ---------------------------------------------------------------------------------------------

ABOVE_GRAVITY = Check(
    f"> g = {GRAVITY} m/s^2",
    lambda x: x > GRAVITY,
    lambda x: f"{show(x)} must exceed g = {GRAVITY} m/s^2 (specific thrust must be able to hover)",
)
THRUST = all_of(
    ABOVE_GRAVITY,
    Check(
        f"<= {MAX_THRUST_ACCEL:g} m/s^2",
        lambda x: x <= MAX_THRUST_ACCEL,
        lambda x: f"{show(x)} must be <= {MAX_THRUST_ACCEL:g} m/s^2 (about 10 g, beyond any quadcopter)",
    ),
)
SPEED = in_range(MIN_SPEED_MPS, MAX_SPEED_MPS, "m/s", "from 1 cm/s to 100 m/s, a quadcopter's range")
_FAR = f"the mission frame is a flat tangent plane: keep within {MAX_DISTANCE_M / 1000:g} km of the origin"
POSITION = norm_at_most(
    MAX_DISTANCE_M, "m", "distance from the origin", "its distance from the mission origin", _FAR
)
CENTER = norm_at_most(
    MAX_DISTANCE_M, "m", "distance from the origin", "its distance from the mission origin", _FAR
)
VELOCITY = norm_at_most(MAX_SPEED_MPS, "m/s", "speed", "the speed", "no quadcopter flies faster")
RADIUS = in_range(MIN_RADIUS_M, MAX_DISTANCE_M, "m", "a centimetre is below any tracking accuracy")
MARGIN = in_range(0, MAX_DISTANCE_M, "m", _FAR)
ROD_LENGTH = in_range(MIN_ROD_M, MAX_ROD_M, "m", "a rod two quadcopters can carry")
SEPARATION = in_range(MIN_SEPARATION_M, MAX_SEPARATION_M, "m")
ALTITUDE = in_range(MIN_ALT_M, MAX_ALT_M, "m", "from below the Dead Sea shore to above Everest")
FLIGHT_TIME = in_range(
    MIN_FLIGHT_TIME_S,
    MAX_FLIGHT_TIME_S,
    "s",
    f"a flight of {MAX_FLIGHT_TIME_S:g} s is longer than any battery lasts; "
    f"below {MIN_FLIGHT_TIME_S:g} s the planner's time scale underflows",
)
NODES = in_range(3, MAX_NODES, "", f"at least 3; above {MAX_NODES} the subproblem no longer fits in ~2 GiB")
ITERATIONS = in_range(1, MAX_ITERATIONS, "", "bounds the planning time")
RADIUS_SCALED = in_range(
    MIN_RADIUS_SCALED,
    MAX_RADIUS_SCALED,
    "",
    "scaled units, order one; outside, the radius update over- or underflows",
)
TOLERANCE = in_range(MIN_TOLERANCE, MAX_TOLERANCE)
WEIGHT = in_range(MIN_WEIGHT, MAX_WEIGHT, "", "lambda ~ 10 is an exact penalty for this scaling")
RADIUS_FACTOR = in_range(1, MAX_RADIUS_FACTOR, lo_open=True)
ACCEPTANCE_RATIO = Check("in [0, 1)", lambda x: 0 <= x < 1)
SLOPE_DEG = Check("in (0, 90]", lambda x: 0 < x <= 90)
TILT_DEG = in_range(
    MIN_TILT_DEG, MAX_TILT_DEG, "deg", "below 1 deg there is no horizontal thrust; 89 deg is no bound at all"
)
NAME_LENGTH = Check(
    f"at most {MAX_NAME_CHARS} characters",
    lambda s: len(s) <= MAX_NAME_CHARS,
    lambda s: f"{quote(s)} is longer than {MAX_NAME_CHARS} characters",
)
MISSION_NAME = all_of(NOT_BLANK, NAME_LENGTH)
VEHICLE_NAME = all_of(NAME_LENGTH, IDENTIFIER)
INCREASING_PAIR = Check(
    "[low, high] with low < high",
    lambda p: p[0] < p[1],
    lambda p: f"{show(p)}: the first value must be below the second",
)
HEIGHTS = Check(
    f"each in [-{MAX_DISTANCE_M:g}, {MAX_DISTANCE_M:g}] m",
    lambda p: all(abs(z) <= MAX_DISTANCE_M for z in p),
    lambda p: f"{show(p)}: heights must be in [-{MAX_DISTANCE_M:g}, {MAX_DISTANCE_M:g}] m ({_FAR})",
)
DISTINCT_PAIR = Check(
    "two different names",
    lambda p: p[0] != p[1],
    lambda p: f"a rod must join two different vehicles, got {quote(p[0])} twice",
)

# ---------------------------------------------------------------------------------------------
# THE SCHEMA (DESIGN.md section 3). docs/mission_format.md documents exactly this table.
# ---------------------------------------------------------------------------------------------

VEC3 = Seq(NUMBER, 3, "north, east, down")
ZERO3 = (0.0, 0.0, 0.0)

ORIGIN = Record(
    (
        Field("lat", NUMBER, required=True, check=in_closed(-90, 90), doc="WGS-84 latitude, deg"),
        Field("lon", NUMBER, required=True, check=in_closed(-180, 180), doc="WGS-84 longitude, deg"),
        Field(
            "alt",
            NUMBER,
            required=True,
            check=ALTITUDE,
            doc="altitude, m (same reference as the vehicles' origins)",
        ),
    ),
    make=GeoPoint,
)

LIMITS = Record(
    (
        Field("max_speed", NUMBER, check=SPEED, doc="bound on |velocity|, m/s"),
        Field(
            "max_thrust_accel",
            NUMBER,
            check=THRUST,
            doc="bound on |specific thrust|, m/s^2; must exceed g to hover",
        ),
        Field(
            "max_tilt_deg",
            NUMBER,
            check=TILT_DEG,
            doc="bound on the thrust's tilt from vertical, deg (the autopilot's own limit: "
            "PX4 MPC_TILTMAX_AIR, ArduPilot ANGLE_MAX); default: none",
        ),
    )
)
#: Limits a vehicle may leave unset (then None): everything else must be given somewhere.
OPTIONAL_LIMITS = ("max_tilt_deg",)

DEFAULTS = Record((Field("limits", LIMITS, doc="limits for every vehicle that does not set its own"),))

_SCVX_DEFAULTS = ScvxSettings()
SCVX = Record(
    (
        Field(
            "trust_region",
            NUMBER,
            default=_SCVX_DEFAULTS.trust_region,
            check=RADIUS_SCALED,
            doc="initial trust-region radius (planner's scaled units)",
        ),
        Field(
            "virtual_control_weight",
            NumberOrWord("auto", "sized to the problem"),
            default=None,
            check=WEIGHT,
            doc="penalty weight lambda on virtual control; `auto` = sized to the problem",
        ),
        Field(
            "tolerance",
            NUMBER,
            default=_SCVX_DEFAULTS.tolerance,
            check=TOLERANCE,
            doc="stop when the predicted decrease of the penalised cost is below this",
        ),
        Field(
            "max_iterations",
            Integer(),
            default=_SCVX_DEFAULTS.max_iterations,
            check=ITERATIONS,
            doc="iteration cap",
        ),
        Field(
            "trust_region_norm",
            Choice(TRUST_REGION_NORMS),
            default=_SCVX_DEFAULTS.trust_region_norm,
            doc="norm of the trust-region constraint",
        ),
        Field(
            "rho0",
            NUMBER,
            default=_SCVX_DEFAULTS.rho0,
            check=ACCEPTANCE_RATIO,
            doc="reject a step whose actual/predicted decrease ratio is below this",
        ),
        Field(
            "rho1",
            NUMBER,
            default=_SCVX_DEFAULTS.rho1,
            check=ACCEPTANCE_RATIO,
            doc="shrink the trust region below this ratio",
        ),
        Field(
            "rho2",
            NUMBER,
            default=_SCVX_DEFAULTS.rho2,
            check=ACCEPTANCE_RATIO,
            doc="grow the trust region above this ratio",
        ),
        Field(
            "shrink",
            NUMBER,
            default=_SCVX_DEFAULTS.shrink,
            check=RADIUS_FACTOR,
            doc="radius /= shrink on a poor step",
        ),
        Field(
            "grow",
            NUMBER,
            default=_SCVX_DEFAULTS.grow,
            check=RADIUS_FACTOR,
            doc="radius *= grow on a good step",
        ),
        Field(
            "min_trust_region",
            NUMBER,
            default=_SCVX_DEFAULTS.min_trust_region,
            check=RADIUS_SCALED,
            doc="smallest radius",
        ),
        Field(
            "max_trust_region",
            NUMBER,
            default=_SCVX_DEFAULTS.max_trust_region,
            check=RADIUS_SCALED,
            doc="largest radius",
        ),
    ),
    make=ScvxSettings,
    checks=(
        strictly_increasing("rho0", "rho1", "rho2"),
        not_below("max_trust_region", "min_trust_region"),
    ),
)

_PLANNER_DEFAULTS = PlannerSettings()
PLANNER = Record(
    (
        Field(
            "final_time",
            NumberOrWord("free", "minimum time"),
            default=None,
            check=FLIGHT_TIME,
            doc="`free` = minimum time; or a fixed time in s",
        ),
        Field(
            "nodes",
            Integer(),
            default=_PLANNER_DEFAULTS.nodes,
            check=NODES,
            doc="number of discretisation nodes",
        ),
        Field(
            "time_guess",
            NUMBER,
            default=None,
            check=FLIGHT_TIME,
            doc="initial guess for a free final time, s; left out = computed from the mission",
        ),
        Field("scvx", SCVX, default=_SCVX_DEFAULTS, doc="SCvx algorithm settings"),
    ),
    make=PlannerSettings,
)

BOUNDARY = Record(
    (
        Field("position", VEC3, required=True, check=POSITION, doc="NED position in the mission frame, m"),
        Field("velocity", VEC3, default=ZERO3, check=VELOCITY, doc="NED velocity, m/s"),
    ),
    make=BoundaryState,
)

VEHICLE = Record(
    (
        Field("name", Text(), required=True, check=VEHICLE_NAME, doc="unique vehicle name"),
        Field("start", BOUNDARY, required=True, doc="state at t = 0"),
        Field("goal", BOUNDARY, required=True, doc="state at the final time"),
        Field("limits", LIMITS, doc="overrides `defaults.limits`, key by key"),
    )
)

LINK = Record(
    (
        Field(
            "between",
            Seq(Text(), 2, "name, name"),
            required=True,
            check=DISTINCT_PAIR,
            doc="the two vehicles the rod joins",
        ),
        Field("length", NUMBER, required=True, check=ROD_LENGTH, doc="rod length, m"),
        Field(
            "max_slope_deg",
            NUMBER,
            default=None,
            check=SLOPE_DEG,
            doc="bound on the rod's angle to the horizontal, deg; left out = none",
        ),
    ),
    make=Link,
)


def _make_cylinder(type: str, **fields: Any) -> Cylinder:  # noqa: A002 - the YAML key is "type"
    return Cylinder(**fields)


OBSTACLE = Record(
    (
        Field("type", Choice(("cylinder",)), required=True, doc="obstacle shape"),
        Field(
            "center",
            Seq(NUMBER, 2, "north, east"),
            required=True,
            check=CENTER,
            doc="horizontal position of the axis, m",
        ),
        Field("radius", NUMBER, required=True, check=RADIUS, doc="m"),
        Field(
            "margin",
            NUMBER,
            default=0.0,
            check=MARGIN,
            doc="extra clearance, m; keep-out radius = radius + margin",
        ),
        Field(
            "z_range",
            Seq(NUMBER, 2, "z_min, z_max"),
            default=None,
            check=all_of(INCREASING_PAIR, HEIGHTS),
            doc="vertical extent, NED down-positive m; left out = infinitely tall",
        ),
    ),
    make=_make_cylinder,
)

SCHEMA = Record(
    (
        Field("name", Text(), required=True, check=MISSION_NAME, doc="mission name"),
        Field("origin", ORIGIN, required=True, doc="the mission frame is NED metres from here"),
        Field("defaults", DEFAULTS, doc="values shared by all vehicles"),
        Field("planner", PLANNER, default=_PLANNER_DEFAULTS, doc="planner settings"),
        Field(
            "vehicles",
            ListOf(VEHICLE, MAX_VEHICLES, "vehicles"),
            required=True,
            check=NOT_EMPTY_LIST,
            doc="the vehicles",
        ),
        Field(
            "links", ListOf(LINK, MAX_LINKS, "links"), default=(), doc="rigid rods between pairs of vehicles"
        ),
        Field(
            "obstacles", ListOf(OBSTACLE, MAX_OBSTACLES, "obstacles"), default=(), doc="vertical cylinders"
        ),
        Field(
            "separation",
            NUMBER,
            default=None,
            check=SEPARATION,
            doc="minimum distance between vehicles not joined by a rod, m; left out = none",
        ),
    )
)


@dataclass(frozen=True)
class SchemaRow:
    """One field of the schema, flattened for documentation: ``vehicles[].limits.max_speed``."""

    path: str
    type: str
    required: bool
    default: str
    constraint: str
    doc: str


def schema_rows(record: Record = SCHEMA, prefix: str = "") -> Iterator[SchemaRow]:
    """Every field of ``record`` and its sub-records, depth first."""
    for f in record.fields:
        path = join(prefix, f.name)
        yield SchemaRow(
            path=path,
            type=f.kind.describe(),
            required=f.required,
            default="" if f.required or f.default is ABSENT else _doc_default(f.default),
            constraint=f.check.doc if f.check else "",
            doc=f.doc,
        )
        kind = f.kind
        if isinstance(kind, ListOf):
            kind, path = kind.item, path + "[]"
        if isinstance(kind, Record):
            yield from schema_rows(kind, path)


def _doc_default(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, (ScvxSettings, PlannerSettings)):
        return "all defaults"
    return show(value)
