"""Load and validate mission files (YAML) into :class:`companion.mission.model.Mission`.

This module is the ONE place where the mission schema lives (``SCHEMA`` below, a declarative
table of fields) and the only place that checks a mission. ``docs/mission_format.md`` is written
by hand to match ``SCHEMA``; ``schema_rows()`` flattens the table so a test keeps them in step.

How it works, in two passes over the file:

1. *Shape.* The YAML text is composed (``yaml.compose`` with the safe loader) into a node tree,
   never constructed into Python objects directly: nodes carry their line numbers, so every
   problem names the line of the offending node. ``SCHEMA`` walks the tree and reads each value
   by its declared kind (number, integer, string, list, mapping, ...), checking types, finiteness,
   single-field bounds, unknown and duplicate keys.
2. *Meaning.* Checks across fields that need the whole mission: limits inherited from
   ``defaults``, speeds against limits, rods against vehicle positions, obstacles, separation.

Both passes collect every problem instead of stopping at the first; a value that failed to read
becomes ``INVALID`` and the checks that depend on it are skipped, so one mistake is reported once
rather than cascading. If anything was found, one :class:`MissionError` lists it all.

YAML notes (PyYAML implements YAML 1.1):

* PyYAML resolves ``1.0e4`` and ``1e-3`` (no dot or no exponent sign) as strings. Unquoted
  scalars that are numbers in YAML 1.2 are therefore accepted as numbers; quoted ones are not.
* ``yes``/``no``/``on``/``off`` are booleans in YAML 1.1, and booleans are never numbers.
* An empty value (``key:`` or ``~``) is an error, never a silent default: leave the key out to
  get the default.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import yaml

from companion.scvx.settings import TRUST_REGION_NORMS

from .errors import MissionError, Problem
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
    Vehicle,
)

__all__ = [
    "load_mission",
    "parse_mission",
    "SCHEMA",
    "SchemaRow",
    "schema_rows",
    "ROD_LENGTH_TOLERANCE_REL",
    "ROD_LENGTH_TOLERANCE_ABS",
]

#: A rod's endpoints must be within ``REL * length + ABS`` metres of its length at start and goal.
ROD_LENGTH_TOLERANCE_REL = 1e-3
ROD_LENGTH_TOLERANCE_ABS = 1e-6

_DOCUMENT = "<document>"  # field name for problems about the YAML document as a whole
_FILE = "<file>"  # field name for problems reading the file


class _Marker:
    """A named singleton, for values that are not values."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __repr__(self) -> str:
        return self._name


#: A value that could not be read; its problem is already reported, dependants stay quiet.
INVALID: Any = _Marker("INVALID")
#: "No default": an optional key that, when left out, is simply absent (e.g. inherited limits).
ABSENT: Any = _Marker("ABSENT")


# ---------------------------------------------------------------------------------------------
# Reading context and small helpers
# ---------------------------------------------------------------------------------------------


@dataclass
class _Reader:
    """Collects problems and remembers the line of every node read, by field path."""

    source: str
    problems: List[Problem] = field(default_factory=list)
    lines: Dict[str, int] = field(default_factory=dict)

    def report(self, line: Optional[int], path: str, reason: str) -> None:
        self.problems.append(Problem(self.source, line, path or _DOCUMENT, reason))

    def report_at(self, path: str, reason: str) -> None:
        """Report on ``path`` at its line, or the nearest enclosing node's if it was defaulted."""
        self.report(self.line_of(path), path, reason)

    def line_of(self, path: str) -> Optional[int]:
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return None
            path = _parent(path)


_LAST_PATH_PART = re.compile(r"(\.[^.\[\]]+|\[\d+\])$")


def _parent(path: str) -> str:
    parent = _LAST_PATH_PART.sub("", path)
    return "" if parent == path else parent


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _show(value: Any) -> str:
    """A value as the user wrote it, for messages (repr keeps floats exact, quotes strings)."""
    if isinstance(value, tuple):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return repr(value)


def _num(x: float) -> str:
    """A computed number, for messages."""
    return f"{x:.6g}"


def _vec(p: Sequence[float]) -> str:
    return "(" + ", ".join(_num(float(c)) for c in p) + ")"


_TAG = "tag:yaml.org,2002:"
_CONSTRUCTOR = yaml.constructor.SafeConstructor()
# YAML 1.2 core-schema numbers that PyYAML (YAML 1.1) leaves as strings, e.g. 1.0e4, 1e-3.
_YAML12_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")


def _is_null(node: yaml.Node) -> bool:
    return isinstance(node, yaml.ScalarNode) and node.tag == _TAG + "null"


def _scalar_value(node: yaml.ScalarNode) -> Any:
    """The Python value of a scalar node, by its resolved tag (raises ValueError if unreadable)."""
    tag = node.tag
    try:
        if tag == _TAG + "str":
            return node.value
        if tag == _TAG + "int":
            return _CONSTRUCTOR.construct_yaml_int(node)
        if tag == _TAG + "float":
            return _CONSTRUCTOR.construct_yaml_float(node)
        if tag == _TAG + "bool":
            return _CONSTRUCTOR.construct_yaml_bool(node)
        if tag == _TAG + "null":
            return None
    except Exception as exc:  # e.g. "!!int abc": an explicit tag on text that is not one
        raise ValueError(f"cannot read {node.value!r} as {tag}") from exc
    raise ValueError(f"unsupported YAML tag {tag} on {node.value!r}")


def _what(node: yaml.Node) -> str:
    """What the user wrote, for 'expected X, got Y' messages."""
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    tag = node.tag
    if tag == _TAG + "str":
        return f"the string {node.value!r}"
    if tag in (_TAG + "int", _TAG + "float"):
        return f"the number {node.value}"
    if tag == _TAG + "bool":
        return f"the boolean {node.value}"
    if tag == _TAG + "null":
        return "an empty value"
    return f"a {tag} value {node.value!r}"


# ---------------------------------------------------------------------------------------------
# Checks: single-value constraints, with the wording used both in messages and in the docs
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Check:
    """A constraint on one value. ``doc`` reads as "must be <doc>"."""

    doc: str
    ok: Callable[[Any], bool]
    why: Optional[Callable[[Any], str]] = None  # custom reason; default "<value> must be <doc>"

    def reason(self, value: Any) -> str:
        return self.why(value) if self.why else f"{_show(value)} must be {self.doc}"


def _greater(lo: float) -> Check:
    return Check(f"> {lo}", lambda x: x > lo)


def _at_least(lo: float) -> Check:
    return Check(f">= {lo}", lambda x: x >= lo)


def _in_closed(lo: float, hi: float) -> Check:
    return Check(f"in [{lo}, {hi}]", lambda x: lo <= x <= hi)


POSITIVE = _greater(0)
NON_NEGATIVE = _at_least(0)
ABOVE_GRAVITY = Check(
    f"> g = {GRAVITY} m/s^2",
    lambda x: x > GRAVITY,
    lambda x: f"{_show(x)} must exceed g = {GRAVITY} m/s^2 (specific thrust must be able to hover)",
)
ACCEPTANCE_RATIO = Check("in [0, 1)", lambda x: 0 <= x < 1)
SLOPE_DEG = Check("in (0, 90]", lambda x: 0 < x <= 90)
TILT_DEG = Check("in (0, 90)", lambda x: 0 < x < 90)
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
IDENTIFIER = Check(
    "identifier-like (a letter or _, then letters, digits, _ or -)",
    lambda s: _IDENTIFIER.fullmatch(s) is not None,
    lambda s: f"{s!r} is not a valid name: use a letter or _, then letters, digits, _ or -",
)
NOT_BLANK = Check("a non-empty string", lambda s: s.strip() != "", lambda s: "must not be empty")
NOT_EMPTY_LIST = Check("a non-empty list", lambda xs: len(xs) > 0, lambda xs: "must not be empty")
INCREASING_PAIR = Check(
    "[low, high] with low < high",
    lambda p: p[0] < p[1],
    lambda p: f"{_show(p)}: the first value must be below the second",
)
DISTINCT_PAIR = Check(
    "two different names",
    lambda p: p[0] != p[1],
    lambda p: f"a rod must join two different vehicles, got {p[0]!r} twice",
)


@dataclass(frozen=True)
class RecordCheck:
    """A constraint across fields of one mapping, run when all of ``names`` read correctly.

    ``test`` returns (fields involved, reason) pairs; empty when satisfied. A problem is
    reported on the first involved field that is written in the file (a defaulted one has no
    line to point at), else on the first one.
    """

    doc: str
    names: Tuple[str, ...]
    test: Callable[[Dict[str, Any]], List[Tuple[Tuple[str, ...], str]]]


def _strictly_increasing(*names: str) -> RecordCheck:
    def test(v: Dict[str, Any]) -> List[Tuple[Tuple[str, ...], str]]:
        return [
            ((b, a), f"{a} = {_show(v[a])} must be < {b} = {_show(v[b])}")
            for a, b in zip(names, names[1:])
            if not v[a] < v[b]
        ]

    return RecordCheck(" < ".join(names), names, test)


def _not_below(high: str, low: str) -> RecordCheck:
    def test(v: Dict[str, Any]) -> List[Tuple[Tuple[str, ...], str]]:
        if v[high] >= v[low]:
            return []
        return [((high, low), f"{high} = {_show(v[high])} must be >= {low} = {_show(v[low])}")]

    return RecordCheck(f"{high} >= {low}", (high, low), test)


# ---------------------------------------------------------------------------------------------
# Kinds: how a node is read. Each returns the value, or INVALID after reporting why.
# ---------------------------------------------------------------------------------------------


class Kind:
    def describe(self) -> str:
        raise NotImplementedError

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        raise NotImplementedError


def _read(kind: Kind, node: yaml.Node, rd: _Reader, path: str) -> Any:
    """Read ``node`` as ``kind``, remembering its line; empty values are always an error."""
    rd.lines[path] = _line(node)
    if _is_null(node):
        rd.report(
            _line(node), path, "empty value: give a value, or leave the key out for its default"
        )
        return INVALID
    return kind.read(node, rd, path)


@dataclass(frozen=True)
class Number(Kind):
    """A finite real number. Booleans are not numbers; NaN and infinities are rejected."""

    expect: str = "a number"

    def describe(self) -> str:
        return "number"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        value = self._value(node)
        if value is None:
            rd.report(_line(node), path, f"expected {self.expect}, got {_what(node)}")
            return INVALID
        if math.isnan(value):
            rd.report(_line(node), path, "NaN is not allowed")
            return INVALID
        if math.isinf(value):
            rd.report(_line(node), path, f"{node.value} is not finite")
            return INVALID
        return value

    @staticmethod
    def _value(node: yaml.Node) -> Optional[float]:
        if not isinstance(node, yaml.ScalarNode):
            return None
        if node.tag == _TAG + "str":
            # Plain (unquoted) YAML 1.2 numbers only: a quoted "5" is text.
            if node.style is None and _YAML12_FLOAT.fullmatch(node.value):
                return float(node.value)
            return None
        if node.tag not in (_TAG + "int", _TAG + "float"):
            return None  # bool, null, timestamps, ...
        try:
            value = _scalar_value(node)
        except ValueError:  # an explicit tag on text that is not a number, e.g. "!!int abc"
            return None
        try:
            return float(value)
        except OverflowError:  # an integer too big for a float
            return math.inf


@dataclass(frozen=True)
class Integer(Kind):
    def describe(self) -> str:
        return "integer"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == _TAG + "int":
            try:
                return int(_scalar_value(node))
            except ValueError as exc:
                rd.report(_line(node), path, str(exc))
                return INVALID
        rd.report(_line(node), path, f"expected an integer, got {_what(node)}")
        return INVALID


@dataclass(frozen=True)
class Text(Kind):
    def describe(self) -> str:
        return "string"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == _TAG + "str":
            return node.value
        hint = " (quote it to use it as text)" if isinstance(node, yaml.ScalarNode) else ""
        rd.report(_line(node), path, f"expected a string, got {_what(node)}{hint}")
        return INVALID


@dataclass(frozen=True)
class Choice(Kind):
    """One of a few words. Integers are matched by their text, so ``1`` and ``"1"`` are equal."""

    options: Tuple[str, ...]

    def describe(self) -> str:
        return "one of " + ", ".join(f"`{o}`" for o in self.options)

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        text: Optional[str] = None
        if isinstance(node, yaml.ScalarNode) and node.tag in (_TAG + "str", _TAG + "int"):
            try:
                text = str(_scalar_value(node))
            except ValueError:
                text = None
        if text in self.options:
            return text
        rd.report(_line(node), path, f"must be one of {', '.join(self.options)}; got {_what(node)}")
        return INVALID


@dataclass(frozen=True)
class NumberOrWord(Kind):
    """A number, or one reserved word that means ``meaning`` (read as None)."""

    word: str
    meaning: str

    def describe(self) -> str:
        return f"number or `{self.word}`"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        is_text = isinstance(node, yaml.ScalarNode) and node.tag == _TAG + "str"
        if is_text and node.value == self.word:
            return None
        return Number(expect=f"a number or {self.word!r}").read(node, rd, path)


@dataclass(frozen=True)
class Seq(Kind):
    """A fixed-length list, e.g. a position [n, e, d]; read as a tuple."""

    item: Kind
    length: int
    names: str = ""  # what the entries are, for messages and docs, e.g. "north, east, down"

    def describe(self) -> str:
        inner = self.names or ", ".join([self.item.describe()] * self.length)
        return f"[{inner}]"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if not isinstance(node, yaml.SequenceNode):
            rd.report(_line(node), path, f"expected a list {self.describe()}, got {_what(node)}")
            return INVALID
        if len(node.value) != self.length:
            rd.report(
                _line(node), path,
                f"expected {self.length} values {self.describe()}, got {len(node.value)}",
            )
            return INVALID
        values = tuple(_read(self.item, n, rd, f"{path}[{i}]") for i, n in enumerate(node.value))
        return INVALID if any(v is INVALID for v in values) else values


@dataclass(frozen=True)
class ListOf(Kind):
    """A list of any length; read as a Python list whose bad entries are INVALID."""

    item: Kind

    def describe(self) -> str:
        return f"list of {self.item.describe()}"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if not isinstance(node, yaml.SequenceNode):
            rd.report(_line(node), path, f"expected a list, got {_what(node)}")
            return INVALID
        return [_read(self.item, n, rd, f"{path}[{i}]") for i, n in enumerate(node.value)]


@dataclass(frozen=True)
class Field:
    """One key of a mapping: the unit of the schema table."""

    name: str
    kind: Kind
    required: bool = False
    default: Any = ABSENT  # value when the key is left out; ABSENT = stays absent
    check: Optional[Check] = None
    doc: str = ""

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        value = _read(self.kind, node, rd, path)
        if value is INVALID or value is None or self.check is None:
            return value
        if not self.check.ok(value):
            rd.report(_line(node), path, self.check.reason(value))
            return INVALID
        return value


@dataclass(frozen=True)
class Record(Kind):
    """A mapping with known keys. With ``make``, read as ``make(**values)`` when all are valid;
    without, as a dict of the values present (INVALID for bad ones)."""

    fields: Tuple[Field, ...]
    make: Optional[Callable[..., Any]] = None
    checks: Tuple[RecordCheck, ...] = ()

    def describe(self) -> str:
        return "mapping"

    def names(self) -> List[str]:
        return [f.name for f in self.fields]

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if not isinstance(node, yaml.MappingNode):
            rd.report(
                _line(node), path,
                f"expected a mapping with keys {', '.join(self.names())}, got {_what(node)}",
            )
            return INVALID
        given = self._keys(node, rd, path)
        values: Dict[str, Any] = {}
        for f in self.fields:
            sub = _join(path, f.name)
            if f.name in given:
                values[f.name] = f.read(given[f.name], rd, sub)
            elif f.required:
                rd.report(_line(node), sub, "required field is missing")
                values[f.name] = INVALID
            elif f.default is not ABSENT:
                values[f.name] = f.default
        self._cross_check(values, given, rd, path)
        if self.make is None:
            return values
        if any(v is INVALID for v in values.values()):
            return INVALID
        return self.make(**values)

    def _keys(self, node: yaml.MappingNode, rd: _Reader, path: str) -> Dict[str, yaml.Node]:
        """The value node of each known key; reports unknown, duplicate and non-text keys."""
        known = self.names()
        given: Dict[str, yaml.Node] = {}
        first_line: Dict[str, int] = {}
        for key_node, value_node in node.value:
            line = _line(key_node)
            if not isinstance(key_node, yaml.ScalarNode):
                rd.report(line, path, f"keys must be plain words, got {_what(key_node)}")
                continue
            key = key_node.value
            sub = _join(path, key)
            if key_node.tag == _TAG + "merge":
                rd.report(line, sub, "YAML merge keys (<<) are not supported: write the keys out")
            elif key in first_line:
                rd.report(line, sub, f"duplicate key (first given on line {first_line[key]})")
            elif key not in known:
                rd.report(line, sub, _unknown_key(key, known))
            else:
                given[key] = value_node
            first_line.setdefault(key, line)
        return given

    def _cross_check(
        self, values: Dict[str, Any], given: Dict[str, yaml.Node], rd: _Reader, path: str
    ) -> None:
        for check in self.checks:
            if not all(n in values and values[n] is not INVALID for n in check.names):
                continue
            for involved, reason in check.test(values):
                name = next((n for n in involved if n in given), involved[0])
                rd.report_at(_join(path, name), reason)
                values[name] = INVALID


def _unknown_key(key: str, known: Sequence[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if close:
        return f"unknown key {key!r} (did you mean {close[0]!r}?)"
    return f"unknown key {key!r}; known keys: {', '.join(known)}"


# ---------------------------------------------------------------------------------------------
# THE SCHEMA (DESIGN.md section 3). docs/mission_format.md documents exactly this table.
# ---------------------------------------------------------------------------------------------

NUMBER = Number()
VEC3 = Seq(NUMBER, 3, "north, east, down")
ZERO3 = (0.0, 0.0, 0.0)

ORIGIN = Record(
    (
        Field("lat", NUMBER, required=True, check=_in_closed(-90, 90),
              doc="WGS-84 latitude, deg"),
        Field("lon", NUMBER, required=True, check=_in_closed(-180, 180),
              doc="WGS-84 longitude, deg"),
        Field("alt", NUMBER, required=True,
              doc="altitude, m (same reference as the vehicles' origins)"),
    ),
    make=GeoPoint,
)

LIMITS = Record(
    (
        Field("max_speed", NUMBER, check=POSITIVE, doc="bound on |velocity|, m/s"),
        Field("max_thrust_accel", NUMBER, check=ABOVE_GRAVITY,
              doc="bound on |specific thrust|, m/s^2; must exceed g to hover"),
        Field("max_tilt_deg", NUMBER, check=TILT_DEG,
              doc="bound on the thrust's tilt from vertical, deg (the autopilot's own limit: "
                  "PX4 MPC_TILTMAX_AIR, ArduPilot ANGLE_MAX); default: none"),
    )
)
#: Limits a vehicle may leave unset (then None): everything else must be given somewhere.
OPTIONAL_LIMITS = ("max_tilt_deg",)

DEFAULTS = Record(
    (Field("limits", LIMITS, doc="limits for every vehicle that does not set its own"),)
)

_SCVX_DEFAULTS = ScvxSettings()
SCVX = Record(
    (
        Field("trust_region", NUMBER, default=_SCVX_DEFAULTS.trust_region, check=POSITIVE,
              doc="initial trust-region radius (planner's scaled units)"),
        Field("virtual_control_weight", NumberOrWord("auto", "sized to the problem"),
              default=None, check=POSITIVE,
              doc="penalty weight lambda on virtual control; `auto` = sized to the problem"),
        Field("tolerance", NUMBER, default=_SCVX_DEFAULTS.tolerance, check=POSITIVE,
              doc="stop when the predicted decrease of the penalised cost is below this"),
        Field("max_iterations", Integer(), default=_SCVX_DEFAULTS.max_iterations,
              check=_at_least(1), doc="iteration cap"),
        Field("trust_region_norm", Choice(TRUST_REGION_NORMS),
              default=_SCVX_DEFAULTS.trust_region_norm, doc="norm of the trust-region constraint"),
        Field("rho0", NUMBER, default=_SCVX_DEFAULTS.rho0, check=ACCEPTANCE_RATIO,
              doc="reject a step whose actual/predicted decrease ratio is below this"),
        Field("rho1", NUMBER, default=_SCVX_DEFAULTS.rho1, check=ACCEPTANCE_RATIO,
              doc="shrink the trust region below this ratio"),
        Field("rho2", NUMBER, default=_SCVX_DEFAULTS.rho2, check=ACCEPTANCE_RATIO,
              doc="grow the trust region above this ratio"),
        Field("shrink", NUMBER, default=_SCVX_DEFAULTS.shrink, check=_greater(1),
              doc="radius /= shrink on a poor step"),
        Field("grow", NUMBER, default=_SCVX_DEFAULTS.grow, check=_greater(1),
              doc="radius *= grow on a good step"),
        Field("min_trust_region", NUMBER, default=_SCVX_DEFAULTS.min_trust_region, check=POSITIVE,
              doc="smallest radius"),
        Field("max_trust_region", NUMBER, default=_SCVX_DEFAULTS.max_trust_region, check=POSITIVE,
              doc="largest radius"),
    ),
    make=ScvxSettings,
    checks=(
        _strictly_increasing("rho0", "rho1", "rho2"),
        _not_below("max_trust_region", "min_trust_region"),
    ),
)

_PLANNER_DEFAULTS = PlannerSettings()
PLANNER = Record(
    (
        Field("final_time", NumberOrWord("free", "minimum time"), default=None, check=POSITIVE,
              doc="`free` = minimum time; or a fixed time in s"),
        Field("nodes", Integer(), default=_PLANNER_DEFAULTS.nodes, check=_at_least(3),
              doc="number of discretisation nodes"),
        Field("time_guess", NUMBER, default=None, check=POSITIVE,
              doc="initial guess for a free final time, s; left out = computed from the mission"),
        Field("scvx", SCVX, default=_SCVX_DEFAULTS, doc="SCvx algorithm settings"),
    ),
    make=PlannerSettings,
)

BOUNDARY = Record(
    (
        Field("position", VEC3, required=True, doc="NED position in the mission frame, m"),
        Field("velocity", VEC3, default=ZERO3, doc="NED velocity, m/s"),
    ),
    make=BoundaryState,
)

VEHICLE = Record(
    (
        Field("name", Text(), required=True, check=IDENTIFIER, doc="unique vehicle name"),
        Field("start", BOUNDARY, required=True, doc="state at t = 0"),
        Field("goal", BOUNDARY, required=True, doc="state at the final time"),
        Field("limits", LIMITS, doc="overrides `defaults.limits`, key by key"),
    )
)

LINK = Record(
    (
        Field("between", Seq(Text(), 2, "name, name"), required=True, check=DISTINCT_PAIR,
              doc="the two vehicles the rod joins"),
        Field("length", NUMBER, required=True, check=POSITIVE, doc="rod length, m"),
        Field("max_slope_deg", NUMBER, default=None, check=SLOPE_DEG,
              doc="bound on the rod's angle to the horizontal, deg; left out = none"),
    ),
    make=Link,
)


def _make_cylinder(type: str, **fields: Any) -> Cylinder:  # noqa: A002 - the YAML key is "type"
    return Cylinder(**fields)


OBSTACLE = Record(
    (
        Field("type", Choice(("cylinder",)), required=True, doc="obstacle shape"),
        Field("center", Seq(NUMBER, 2, "north, east"), required=True,
              doc="horizontal position of the axis, m"),
        Field("radius", NUMBER, required=True, check=POSITIVE, doc="m"),
        Field("margin", NUMBER, default=0.0, check=NON_NEGATIVE,
              doc="extra clearance, m; keep-out radius = radius + margin"),
        Field("z_range", Seq(NUMBER, 2, "z_min, z_max"), default=None, check=INCREASING_PAIR,
              doc="vertical extent, NED down-positive m; left out = infinitely tall"),
    ),
    make=_make_cylinder,
)

SCHEMA = Record(
    (
        Field("name", Text(), required=True, check=NOT_BLANK, doc="mission name"),
        Field("origin", ORIGIN, required=True, doc="the mission frame is NED metres from here"),
        Field("defaults", DEFAULTS, doc="values shared by all vehicles"),
        Field("planner", PLANNER, default=_PLANNER_DEFAULTS, doc="planner settings"),
        Field("vehicles", ListOf(VEHICLE), required=True, check=NOT_EMPTY_LIST,
              doc="the vehicles"),
        Field("links", ListOf(LINK), default=(), doc="rigid rods between pairs of vehicles"),
        Field("obstacles", ListOf(OBSTACLE), default=(), doc="vertical cylinders"),
        Field("separation", NUMBER, default=None, check=POSITIVE,
              doc="minimum distance between vehicles not joined by a rod, m; left out = none"),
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
        path = _join(prefix, f.name)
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
    return _show(value)


# ---------------------------------------------------------------------------------------------
# Pass 2: checks across the mission
# ---------------------------------------------------------------------------------------------


def _ok(value: Any) -> bool:
    return value is not INVALID


def _build_vehicles(raw: Dict[str, Any], rd: _Reader) -> List[Tuple[int, Vehicle]]:
    """Vehicles with their limits resolved; reports unset limits and too-fast boundary states."""
    defaults = raw.get("defaults", {})
    shared = defaults.get("limits", {}) if _ok(defaults) else INVALID
    built: List[Tuple[int, Vehicle]] = []
    for i, entry in enumerate(raw["vehicles"] if _ok(raw.get("vehicles", INVALID)) else []):
        if not _ok(entry):
            continue
        path = f"vehicles[{i}]"
        limits = _resolve_limits(entry.get("limits", {}), shared, rd, path)
        parts = (entry["name"], entry["start"], entry["goal"], limits)
        if not all(_ok(p) for p in parts):
            continue
        vehicle = Vehicle(*parts)
        for end in ("start", "goal"):
            speed = float(np.linalg.norm(getattr(vehicle, end).velocity))
            if speed > limits.max_speed:
                rd.report_at(
                    f"{path}.{end}.velocity",
                    f"speed {_num(speed)} m/s exceeds max_speed = {_show(limits.max_speed)} m/s",
                )
        built.append((i, vehicle))
    return built


def _resolve_limits(own: Any, shared: Any, rd: _Reader, path: str) -> Any:
    """A vehicle's Limits: its own keys, else defaults.limits; INVALID if any is unavailable."""
    values: Dict[str, Any] = {}
    for name in LIMITS.names():
        value = own.get(name, ABSENT) if _ok(own) else INVALID
        if value is ABSENT:
            value = shared.get(name, ABSENT) if _ok(shared) else INVALID
        if value is ABSENT and name in OPTIONAL_LIMITS:
            value = None
        if value is ABSENT:
            rd.report(
                rd.line_of(f"{path}.limits"), f"{path}.limits.{name}",
                "not set: give it in this vehicle's limits or in defaults.limits",
            )
            value = INVALID
        values[name] = value
    if not all(v is None or _ok(v) for v in values.values()):
        return INVALID
    return Limits(**values)


def _check_names(raw: Dict[str, Any], rd: _Reader) -> Dict[str, int]:
    """First index of every vehicle name given; reports duplicates."""
    first: Dict[str, int] = {}
    for i, entry in enumerate(raw["vehicles"] if _ok(raw.get("vehicles", INVALID)) else []):
        if not _ok(entry) or not _ok(entry.get("name", INVALID)):
            continue
        name = entry["name"]
        if name in first:
            rd.report_at(
                f"vehicles[{i}].name",
                f"duplicate vehicle name {name!r} (also vehicles[{first[name]}], "
                f"line {rd.line_of(f'vehicles[{first[name]}].name')})",
            )
        else:
            first[name] = i
    return first


def _check_links(
    links: Sequence[Any], declared: Dict[str, int], vehicles: Dict[str, Vehicle], rd: _Reader
) -> List[Tuple[int, Link]]:
    """Links naming known, distinct vehicles, once each; checks them against start and goal."""
    good: List[Tuple[int, Link]] = []
    seen: Dict[frozenset, int] = {}
    for k, link in enumerate(links):
        if not _ok(link):
            continue
        path = f"links[{k}]"
        unknown = [j for j, name in enumerate(link.between) if name not in declared]
        for j in unknown:
            rd.report_at(
                f"{path}.between[{j}]",
                f"unknown vehicle {link.between[j]!r}; vehicles: {', '.join(declared) or 'none'}",
            )
        if unknown:
            continue
        pair = frozenset(link.between)
        if pair in seen:
            rd.report_at(
                f"{path}.between",
                f"duplicate link between {link.between[0]!r} and {link.between[1]!r} "
                f"(also links[{seen[pair]}])",
            )
            continue
        seen[pair] = k
        good.append((k, link))
        if all(name in vehicles for name in link.between):
            _check_rod_geometry(link, path, vehicles, rd)
    return good


def _check_rod_geometry(link: Link, path: str, vehicles: Dict[str, Vehicle], rd: _Reader) -> None:
    """At start and goal the endpoints must be a rod length apart and within the slope bound."""
    a, b = (vehicles[n] for n in link.between)
    tolerance = ROD_LENGTH_TOLERANCE_REL * link.length + ROD_LENGTH_TOLERANCE_ABS
    for end in ("start", "goal"):
        pa = np.array(getattr(a, end).position)
        pb = np.array(getattr(b, end).position)
        distance = float(np.linalg.norm(pa - pb))
        if abs(distance - link.length) > tolerance:
            rd.report_at(
                f"{path}.length",
                f"at {end}, {a.name!r} and {b.name!r} are {_num(distance)} m apart, not the rod "
                f"length {_show(link.length)} m (tolerance {_num(tolerance)} m)",
            )
        if link.max_slope_deg is not None:
            rise = abs(float(pa[2] - pb[2]))
            allowed = link.length * math.sin(math.radians(link.max_slope_deg))
            if rise > allowed + tolerance:
                slope = math.degrees(math.asin(min(1.0, rise / link.length)))
                rd.report_at(
                    f"{path}.max_slope_deg",
                    f"at {end}, the rod slopes {_num(slope)} deg (|dz| = {_num(rise)} m), more "
                    f"than max_slope_deg = {_show(link.max_slope_deg)}",
                )


def _horizontal_distance_inside(p: np.ndarray, cylinder: Cylinder) -> Optional[float]:
    """Horizontal distance from ``p`` to the axis if ``p`` is in the keep-out, else None."""
    if cylinder.z_range is not None and not cylinder.z_range[0] <= p[2] <= cylinder.z_range[1]:
        return None
    distance = float(np.hypot(p[0] - cylinder.center[0], p[1] - cylinder.center[1]))
    return distance if distance < cylinder.keep_out else None


def _segment_clearance(pa: np.ndarray, pb: np.ndarray, cylinder: Cylinder) -> Optional[float]:
    """Least horizontal distance from the axis to the part of segment pa-pb within the
    cylinder's vertical extent; None if no part of the segment is within it. Exact."""
    s0, s1 = 0.0, 1.0  # the parameter interval of the segment inside z_range
    if cylinder.z_range is not None:
        z_min, z_max = cylinder.z_range
        dz = pb[2] - pa[2]
        if dz == 0:
            if not z_min <= pa[2] <= z_max:
                return None
        else:
            lo, hi = sorted(((z_min - pa[2]) / dz, (z_max - pa[2]) / dz))
            s0, s1 = max(s0, lo), min(s1, hi)
            if s0 > s1:
                return None
    a = pa[:2] + s0 * (pb[:2] - pa[:2])
    b = pa[:2] + s1 * (pb[:2] - pa[:2])
    return _point_segment_distance(np.array(cylinder.center), a, b)


def _point_segment_distance(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    length2 = float(ab @ ab)
    t = 0.0 if length2 == 0.0 else min(1.0, max(0.0, float((c - a) @ ab) / length2))
    return float(np.linalg.norm(a + t * ab - c))


def _check_obstacles(
    vehicles: List[Tuple[int, Vehicle]],
    by_name: Dict[str, Vehicle],
    links: List[Tuple[int, Link]],
    obstacles: List[Tuple[int, Cylinder]],
    rd: _Reader,
) -> None:
    """Start positions, and the rods between them, must be outside every keep-out.

    A start inside an obstacle is bad input (the vehicle cannot be there). A goal inside one is
    a well-formed but impossible mission: the planner reports it as infeasible, naming the
    violated constraint (exit 1), so it is not rejected here.
    """
    inside: set = set()  # (vehicle name, end) already reported, so its rods are not reported too
    for i, vehicle in vehicles:
        for end in ("start",):
            p = np.array(getattr(vehicle, end).position)
            for k, cyl in obstacles:
                d = _horizontal_distance_inside(p, cyl)
                if d is not None:
                    inside.add((vehicle.name, end))
                    rd.report_at(
                        f"vehicles[{i}].{end}.position",
                        f"{end} position {_vec(p)} is inside the keep-out of obstacles[{k}]: "
                        f"{_num(d)} m from its axis, less than radius + margin = "
                        f"{_num(cyl.keep_out)} m",
                    )
    for k, link in links:
        if not all(n in by_name for n in link.between):
            continue
        a, b = (by_name[n] for n in link.between)
        for end in ("start",):
            if (a.name, end) in inside or (b.name, end) in inside:
                continue
            pa, pb = np.array(getattr(a, end).position), np.array(getattr(b, end).position)
            for j, cyl in obstacles:
                d = _segment_clearance(pa, pb, cyl)
                if d is not None and d < cyl.keep_out:
                    rd.report_at(
                        f"links[{k}]",
                        f"at {end}, the rod between {a.name!r} and {b.name!r} passes "
                        f"{_num(d)} m from the axis of obstacles[{j}], inside its keep-out "
                        f"radius + margin = {_num(cyl.keep_out)} m",
                    )


def _check_separation(
    vehicles: List[Tuple[int, Vehicle]], links: List[Tuple[int, Link]], separation: float,
    rd: _Reader,
) -> None:
    """Vehicles not joined by a rod must be ``separation`` apart at start and at goal."""
    linked = {frozenset(link.between) for _, link in links}
    for m, (i, a) in enumerate(vehicles):
        for j, b in vehicles[m + 1:]:
            if frozenset((a.name, b.name)) in linked:
                continue
            for end in ("start", "goal"):
                d = float(np.linalg.norm(
                    np.subtract(getattr(a, end).position, getattr(b, end).position)
                ))
                if d < separation:
                    rd.report_at(
                        f"vehicles[{j}].{end}.position",
                        f"{end} position is {_num(d)} m from {a.name!r} (vehicles[{i}]), less "
                        f"than separation = {_show(separation)} m",
                    )


def _check_mission(raw: Dict[str, Any], rd: _Reader) -> Optional[Mission]:
    """Pass 2 over the values read by SCHEMA; the Mission if nothing at all was wrong."""
    declared = _check_names(raw, rd)
    vehicles = _build_vehicles(raw, rd)
    # Only the first vehicle of a duplicated name takes part in the geometric checks.
    by_name: Dict[str, Vehicle] = {}
    for i, v in vehicles:
        if declared.get(v.name) == i:
            by_name[v.name] = v
    raw_links = raw["links"] if _ok(raw.get("links", INVALID)) else []
    links = _check_links(raw_links, declared, by_name, rd)
    raw_obstacles = raw["obstacles"] if _ok(raw.get("obstacles", INVALID)) else []
    obstacles = [(k, o) for k, o in enumerate(raw_obstacles) if _ok(o)]
    _check_obstacles(vehicles, by_name, links, obstacles, rd)
    separation = raw.get("separation", INVALID)
    if separation is not None and _ok(separation):
        _check_separation(vehicles, links, separation, rd)
    if rd.problems:
        return None
    return Mission(
        name=raw["name"],
        origin=raw["origin"],
        planner=raw["planner"],
        vehicles=tuple(v for _, v in vehicles),
        links=tuple(link for _, link in links),
        obstacles=tuple(o for _, o in obstacles),
        separation=separation,
        source=rd.source,
    )


# ---------------------------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------------------------


def _compose(text: str, rd: _Reader, schema: "Record" = None, what: str = "a mission",
             needs: str = "name, origin and vehicles") -> Optional[yaml.Node]:
    """The YAML node tree, or None after reporting why there is none."""
    schema = SCHEMA if schema is None else schema
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        reason = exc.problem or exc.context or "invalid YAML"
        if exc.context and exc.problem:
            # e.g. "expected ',' or ']', but got ':' (while parsing a flow sequence from line 7)"
            started = exc.context_mark
            since = f" from line {started.line + 1}" if started and started is not mark else ""
            reason = f"{exc.problem} ({exc.context}{since})"
        rd.report(mark.line + 1 if mark else None, _DOCUMENT, f"YAML syntax error: {reason}")
        return None
    except yaml.YAMLError as exc:  # e.g. a ReaderError for control characters
        rd.report(None, _DOCUMENT, f"YAML error: {exc}")
        return None
    except RecursionError:
        rd.report(None, _DOCUMENT, "YAML nesting is too deep")
        return None
    if root is None:
        rd.report(None, _DOCUMENT, f"the file is empty: {what} needs {needs}")
        return None
    if not isinstance(root, yaml.MappingNode):
        rd.report(
            _line(root), _DOCUMENT,
            f"{what} must be a mapping with keys {', '.join(schema.names())}, got {_what(root)}",
        )
        return None
    return root


def parse_mission(text: str, source: str = "<string>") -> Mission:
    """Read and validate a mission from YAML text; ``source`` names it in messages.

    Raises :class:`MissionError` listing every problem found (never another exception for bad
    input).
    """
    rd = _Reader(source)
    root = _compose(text, rd)
    mission = None
    if root is not None:
        rd.lines[""] = _line(root)
        raw = SCHEMA.read(root, rd, "")
        mission = _check_mission(raw, rd)
    if mission is None:
        # Sorted by line so the list reads top to bottom; stable, so same-line order is kept.
        raise MissionError(sorted(rd.problems, key=lambda p: p.line or 0))
    return mission


def load_mission(path: Union[str, Path]) -> Mission:
    """Read and validate the mission file at ``path``; ``Mission.source`` is ``str(path)``."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")  # -sig: tolerate a UTF-8 BOM
    except FileNotFoundError:
        raise MissionError.single(source, None, _FILE, "no such file") from None
    except UnicodeDecodeError as exc:
        raise MissionError.single(source, None, _FILE, f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        reason = f"cannot read: {exc.strerror or exc}"
        raise MissionError.single(source, None, _FILE, reason) from None
    return parse_mission(text, source)


def read_document(path: Union[str, Path], schema: Record, what: str, needs: str,
                  check: Optional[Callable[[Dict[str, Any], Callable[[str, str], None]], None]] = None
                  ) -> Dict[str, Any]:
    """Read any YAML file against a schema table with this module's rules and messages (the
    daemon's config uses it): the dict of values read, or :class:`MissionError` listing every
    problem as ``FILE:LINE: FIELD: REASON``. ``what``/``needs`` name the document in messages.
    ``check(raw, report)`` adds cross-field problems with ``report(field_path, reason)``
    (reported at that field's line); it runs even when other fields were bad, so it must skip
    values that are not of their kind (those read as INVALID)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise MissionError.single(source, None, _FILE, "no such file") from None
    except UnicodeDecodeError as exc:
        raise MissionError.single(source, None, _FILE, f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise MissionError.single(source, None, _FILE, f"cannot read: {exc.strerror or exc}") from None
    rd = _Reader(source)
    root = _compose(text, rd, schema, what, needs)
    raw: Dict[str, Any] = {}
    if root is not None:
        rd.lines[""] = _line(root)
        raw = schema.read(root, rd, "")
        if check is not None and isinstance(raw, dict):
            check(raw, rd.report_at)  # even with other problems: all of them at once
    if rd.problems:
        raise MissionError(sorted(rd.problems, key=lambda p: p.line or 0))
    return raw
