"""Load and validate mission files (YAML) into :class:`companion.mission.model.Mission`: the
entry points (:func:`load_mission`, :func:`parse_mission`, and :func:`read_document` for other
YAML files read with the same rules, such as the daemon's ``companion.yaml``).

How it works, in two passes over the file (each part is in its own module):

1. *Shape.* The file's size is checked before it is read (``MAX_FILE_BYTES``); the text is
   composed into a YAML node tree with YAML 1.2 scalars (:mod:`companion.mission.yaml12`), and
   the mission table ``SCHEMA`` (:mod:`companion.mission.schema`) reads each value by its
   declared kind with the schema framework (:mod:`companion.mission.schema_kit`), checking
   types, finiteness, single-field ranges, list lengths, unknown and duplicate keys. Every
   problem names the line of the offending node (:mod:`companion.mission.reader`).
2. *Meaning.* Checks across fields that need the whole mission
   (:mod:`companion.mission.checks`), and the resource limits that combine several fields
   (:mod:`companion.mission.resources`).

Both passes collect every problem instead of stopping at the first; if anything was found, one
:class:`MissionError` lists it all. Hostile input is expected (missions arrive over MAVLink
FTP): every resource and range limit (:mod:`companion.mission.limits`, the one place) is
checked here, so ``companion validate``, ``companion plan`` and the daemon refuse the same
files, before anything large is allocated.

Every name this module offered before it was split is still importable from it.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from .checks import check_mission
from .errors import MissionError, Problem, printable  # noqa: F401 - re-exported
from .limits import (  # noqa: F401 - re-exported: every limit, as before the split
    DENSE_RATE_HZ,
    DENSE_SAMPLES_PER_INTERVAL,
    MAX_ALT_M,
    MAX_DENSE_SAMPLES,
    MAX_DISTANCE_M,
    MAX_FILE_BYTES,
    MAX_FLIGHT_TIME_S,
    MAX_ITERATIONS,
    MAX_LINKS,
    MAX_NAME_CHARS,
    MAX_NODES,
    MAX_OBSTACLES,
    MAX_PROBLEMS,
    MAX_RADIUS_FACTOR,
    MAX_RADIUS_SCALED,
    MAX_ROD_M,
    MAX_SEPARATION_M,
    MAX_SEPARATION_PAIR_NODES,
    MAX_SPEED_MPS,
    MAX_SUBPROBLEM_BYTES,
    MAX_THRUST_ACCEL,
    MAX_TILT_DEG,
    MAX_TOLERANCE,
    MAX_VEHICLE_NODES,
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
    ROD_LENGTH_TOLERANCE_ABS,
    ROD_LENGTH_TOLERANCE_REL,
)
from .model import (  # noqa: F401 - re-exported
    GRAVITY,
    BoundaryState,
    Cylinder,
    GeoPoint,
    Limits,
    Link,
    Mission,
    PlannerSettings,
    ScvxSettings,
    Vehicle,
)
from .reader import ABSENT, DOCUMENT, INVALID, Reader, TooManyProblems, line  # noqa: F401 - re-exported
from .resources import least_flight_time as _least_flight_time  # noqa: F401 - tests use it
from .schema import (  # noqa: F401 - re-exported: the table and its checks, as before the split
    ABOVE_GRAVITY,
    ACCEPTANCE_RATIO,
    ALTITUDE,
    BOUNDARY,
    CENTER,
    DEFAULTS,
    DISTINCT_PAIR,
    FLIGHT_TIME,
    HEIGHTS,
    INCREASING_PAIR,
    ITERATIONS,
    LIMITS,
    LINK,
    MARGIN,
    MISSION_NAME,
    NAME_LENGTH,
    NODES,
    OBSTACLE,
    OPTIONAL_LIMITS,
    ORIGIN,
    PLANNER,
    POSITION,
    RADIUS,
    RADIUS_FACTOR,
    RADIUS_SCALED,
    ROD_LENGTH,
    SCHEMA,
    SCVX,
    SEPARATION,
    SLOPE_DEG,
    SPEED,
    THRUST,
    TILT_DEG,
    TOLERANCE,
    VEC3,
    VEHICLE,
    VEHICLE_NAME,
    VELOCITY,
    WEIGHT,
    ZERO3,
    SchemaRow,
    schema_rows,
)
from .schema_kit import (  # noqa: F401 - re-exported: the framework, as before the split
    IDENTIFIER,
    NOT_BLANK,
    NOT_EMPTY_LIST,
    NUMBER,
    POSITIVE,
    Check,
    Choice,
    Field,
    Integer,
    Kind,
    ListOf,
    Number,
    NumberOrWord,
    Record,
    RecordCheck,
    Seq,
    Text,
)
from .yaml12 import Yaml12Loader, what_is

__all__ = [
    "load_mission",
    "parse_mission",
    "SCHEMA",
    "SchemaRow",
    "schema_rows",
    "ROD_LENGTH_TOLERANCE_REL",
    "ROD_LENGTH_TOLERANCE_ABS",
]

_FILE = "<file>"  # field name for problems reading the file


def _too_large(size: int) -> str:
    return (
        f"{size} bytes, more than the limit of {MAX_FILE_BYTES // 1024} KiB on a mission "
        f"file (real missions are a few KiB)"
    )


def _read_text(path: str | Path, source: str) -> str:
    """The text of a file, or MissionError: never reads more than MAX_FILE_BYTES + 1 bytes."""

    def fail(reason: str) -> MissionError:
        return MissionError.single(source, None, _FILE, reason)

    try:
        info = os.stat(path)
        if stat.S_ISDIR(info.st_mode):
            raise fail("cannot read: is a directory")
        if stat.S_ISREG(info.st_mode) and info.st_size > MAX_FILE_BYTES:
            raise fail(_too_large(info.st_size))  # refused before reading a byte
        with open(path, "rb") as f:
            # Bounded even if the size lied (a device, a pipe, a file still growing).
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise fail("no such file") from None
    except IsADirectoryError:
        raise fail("cannot read: is a directory") from None
    except PermissionError:
        raise fail("cannot read: permission denied") from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise fail(f"cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise fail(
            f"more than {MAX_FILE_BYTES} bytes, the limit on a mission file (real missions are a few KiB)"
        )
    try:
        return data.decode("utf-8-sig")  # -sig: tolerate a UTF-8 BOM
    except UnicodeDecodeError as exc:
        raise fail(
            f"not UTF-8 text ({exc.reason} at byte {exc.start}: "
            f"{data[exc.start : exc.start + 1]!r}); is it a binary file?"
        ) from None


def _compose(
    text: str,
    rd: Reader,
    schema: Record | None = None,
    what: str = "a mission",
    needs: str = "name, origin and vehicles",
) -> yaml.Node | None:
    """The YAML node tree (YAML 1.2 scalars), or None after reporting why there is none."""
    schema = SCHEMA if schema is None else schema
    if len(text) > MAX_FILE_BYTES or len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        rd.report(None, DOCUMENT, _too_large(len(text.encode("utf-8", "surrogatepass"))))
        return None
    try:
        root = yaml.compose(text, Loader=Yaml12Loader)
    except yaml.reader.ReaderError as exc:  # a control character or NUL anywhere in the text
        char = exc.character if isinstance(exc.character, str) else chr(exc.character)
        at = text.count("\n", 0, max(exc.position, 0)) + 1
        rd.report(
            at,
            DOCUMENT,
            f"the character {char!r} (U+{ord(char):04X}) is not allowed "
            f"in a YAML file: control characters must be escaped",
        )
        return None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        reason = exc.problem or exc.context or "invalid YAML"
        if exc.context and exc.problem:
            # e.g. "expected ',' or ']', but got ':' (while parsing a flow sequence from line 7)"
            started = exc.context_mark
            since = f" from line {started.line + 1}" if started and started is not mark else ""
            reason = f"{exc.problem} ({exc.context}{since})"
        rd.report(mark.line + 1 if mark else None, DOCUMENT, f"YAML syntax error: {reason}")
        return None
    except yaml.YAMLError as exc:
        rd.report(None, DOCUMENT, f"YAML error: {exc}")
        return None
    except RecursionError:
        rd.report(None, DOCUMENT, "YAML nesting is too deep")
        return None
    if root is None:
        rd.report(None, DOCUMENT, f"the file is empty: {what} needs {needs}")
        return None
    if not isinstance(root, yaml.MappingNode):
        rd.report(
            line(root),
            DOCUMENT,
            f"{what} must be a mapping with keys {', '.join(schema.names())}, got {what_is(root)}",
        )
        return None
    return root


def parse_mission(text: str, source: str = "<string>") -> Mission:
    """Read and validate a mission from YAML text; ``source`` names it in messages.

    Raises :class:`MissionError` listing every problem found (never another exception for bad
    input).
    """
    rd = Reader(source)
    mission = None
    try:
        root = _compose(text, rd)
        if root is not None:
            rd.lines[""] = line(root)
            raw = SCHEMA.read(root, rd, "")
            mission = check_mission(raw, rd)
    except TooManyProblems:
        mission = None
    if mission is None:
        raise rd.error()
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read and validate the mission file at ``path``; ``Mission.source`` is ``str(path)``.

    The file's size is checked before it is read (MAX_FILE_BYTES)."""
    source = str(path)
    return parse_mission(_read_text(path, source), source)


def read_document(
    path: str | Path,
    schema: Record,
    what: str,
    needs: str,
    check: Callable[[dict[str, Any], Callable[[str, str], None]], None] | None = None,
) -> dict[str, Any]:
    """Read any YAML file against a schema table with this module's rules and messages (the
    daemon's config uses it): the dict of values read, or :class:`MissionError` listing every
    problem as ``FILE:LINE: FIELD: REASON``. ``what``/``needs`` name the document in messages.
    ``check(raw, report)`` adds cross-field problems with ``report(field_path, reason)``
    (reported at that field's line); it runs even when other fields were bad, so it must skip
    values that are not of their kind (those read as INVALID)."""
    source = str(path)
    text = _read_text(path, source)
    rd = Reader(source)
    raw: dict[str, Any] = {}
    try:
        root = _compose(text, rd, schema, what, needs)
        if root is not None:
            rd.lines[""] = line(root)
            raw = schema.read(root, rd, "")
            if check is not None and isinstance(raw, dict):
                check(raw, rd.report_at)  # even with other problems: all of them at once
    except TooManyProblems:
        pass
    if rd.problems:
        raise rd.error()
    return raw
