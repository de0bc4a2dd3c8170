"""Missions: the schema, loading and validation of mission files, and frame conversions.

from companion.mission import load_mission, MissionError
try:
    mission = load_mission("mission_configs/rod_around_pillar.yaml")
except MissionError as err:
    print(err)  # one "FILE:LINE: FIELD: REASON" line per problem
"""

from .errors import MissionError, Problem
from .load import load_mission, parse_mission
from .model import (
    GRAVITY,
    BoundaryState,
    Cylinder,
    GeoPoint,
    Limits,
    Link,
    Mission,
    PlannerSettings,
    ScvxSettings,
    Vec3,
    Vehicle,
)

__all__ = [
    "load_mission",
    "parse_mission",
    "MissionError",
    "Problem",
    "GRAVITY",
    "BoundaryState",
    "Cylinder",
    "GeoPoint",
    "Limits",
    "Link",
    "Mission",
    "PlannerSettings",
    "ScvxSettings",
    "Vec3",
    "Vehicle",
]
