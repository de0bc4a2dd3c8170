"""Load and validate mission files (YAML) into :class:`companion.mission.model.Mission`.

This module is the ONE place where the mission schema lives (``SCHEMA`` below, a declarative
table of fields) and the only place that checks a mission. ``docs/mission_format.md`` is written
by hand to match ``SCHEMA``; ``schema_rows()`` flattens the table so a test keeps them in step.

How it works, in two passes over the file:

1. *Shape.* The YAML text is composed (``yaml.compose`` with ``_Yaml12Loader``: PyYAML's safe
   loader, YAML 1.2 scalars) into a node tree, never constructed into Python objects directly:
   nodes carry their line numbers, so every problem names the line of the offending node.
   ``SCHEMA`` walks the tree and reads each value by its declared kind (number, integer,
   string, list, mapping, ...), checking types, finiteness, single-field bounds and ranges,
   list lengths, unknown and duplicate keys.
2. *Meaning.* Checks across fields that need the whole mission: limits inherited from
   ``defaults``, speeds against limits, rods against vehicle positions, obstacles, separation,
   and the resource limits that combine several fields (``_check_resources``).

Both passes collect every problem instead of stopping at the first; a value that failed to read
becomes ``INVALID`` and the checks that depend on it are skipped, so one mistake is reported once
rather than cascading. If anything was found, one :class:`MissionError` lists it all.

Hostile input is expected (missions arrive over MAVLink FTP). Every resource and range limit
(the ``MAX_*``/``MIN_*`` constants below, all in one block) is checked here, so ``companion
validate``, ``companion plan`` and the daemon refuse the same files, before anything large is
allocated: the file size before the file is read, list lengths before their entries, and what
planning would allocate (``_check_resources``) before the planner sees the mission.

YAML notes. Mission files are YAML 1.2 (core schema); PyYAML implements YAML 1.1, so plain
scalars are resolved here (``_Yaml12Loader``), not by PyYAML:

* numbers: ``5``, ``-3``, ``5.0``, ``1e-4``, ``1.0e4``, ``.5``, ``0x1F`` (hex), ``0o17`` (octal).
  An integer with a leading zero (``010``) is refused: YAML 1.1 tools read it as octal 8, YAML
  1.2 ones as 10, and the same file must not mean two things. YAML 1.1-only forms are text
  (``1:30`` sexagesimal, ``1_000``, ``0b101``), so a number field refuses them with a hint.
* booleans are ``true``/``false`` only (also ``True``/``TRUE``..., as the core schema has them);
  ``yes``, ``no``, ``on``, ``off`` are text. Booleans are never numbers.
* ``null``/``~``/empty is an error, never a silent default: leave the key out to get the
  default. Quoted scalars are always text: ``"5"`` is not a number.
* Text must be printable: control characters (e.g. an ANSI escape written as ``"\\e[31m"``) and
  other non-printable characters are refused, and messages show them escaped, never raw.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import yaml

from companion.scvx.settings import TRUST_REGION_NORMS

from .errors import MissionError, Problem, printable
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

# ---------------------------------------------------------------------------------------------
# Limits: the ONE place. docs/mission_format.md ("Limits") gives each with its reason.
#
# Resource limits keep `companion plan` (and the daemon, which plans on arrival) within about
# 2 GiB of memory and minutes of time for ANY file that validates. What dominates memory is
# cvxpy's canonicalisation of the SCvx subproblem of the largest coupled group of vehicles:
# measured on this planner (cvxpy 1.x, Clarabel) at ~25 bytes x variables x parameters, i.e.
# quadratic in nodes x vehicles, and worse with separation pairs and obstacles. The single
# counts below are sanity bounds with clear messages; MAX_SUBPROBLEM_BYTES bounds their
# combination (see _subproblem_estimate).
# ---------------------------------------------------------------------------------------------

#: Bytes. Real missions are 1-5 KiB and the largest these limits allow ~20 KiB; PyYAML composes
#: 0.13-0.3 MiB/s on a slow 2-core machine, so this bounds validation to about 2 s (measured: a
#: 256 KiB file of keys or aliases). Checked on the file's size before it is read, so a huge
#: file is refused at once.
MAX_FILE_BYTES = 256 * 1024
#: Problems reported per file: a hostile file cannot make the report (or the time) unbounded.
MAX_PROBLEMS = 100
#: Characters in the mission name and vehicle names (they go into 50-character STATUSTEXTs).
MAX_NAME_CHARS = 64
#: Discretisation nodes. The repo's missions use 20-80; one vehicle at 400 nodes is ~1.5 GiB.
MAX_NODES = 400
#: Vehicles in one mission: the daemon streams 50 Hz setpoints to each one.
MAX_VEHICLES = 64
#: Rods (links) and obstacles per mission: every one adds constraints at every node.
MAX_LINKS = 64
MAX_OBSTACLES = 64
#: Vehicles x nodes over the mission: plan size and total planning time (each coupled group is
#: one SCvx problem; uncoupled vehicles are planned one after another).
MAX_VEHICLE_NODES = 6400
#: Separation pairs x nodes: separation couples EVERY pair of vehicles not joined by a rod
#: (vehicles^2 / 2 pairs), one non-convex constraint per pair per node.
MAX_SEPARATION_PAIR_NODES = 4000
#: Estimated bytes to canonicalise the largest coupled group's subproblem (_subproblem_estimate).
MAX_SUBPROBLEM_BYTES = 1536 * 1024 ** 2
#: SCvx iterations: the planner may resume SCvx up to 6 more times (lambda escalations and dense
#: refinement rounds), so this caps planning at a few thousand subproblem solves.
MAX_ITERATIONS = 200
#: Seconds: a fixed final time, a time guess, and the least flight time of a free-time mission.
#: Longer than any quadcopter battery; bounds the dense verification below.
MAX_FLIGHT_TIME_S = 3600.0
MIN_FLIGHT_TIME_S = 0.01  # a time scale below this underflows the planner's scaling
#: The dense verification samples every plan at the setpoint rate plus a few points in every
#: interval of every plan (plan/verify.py check_times; plan/planner.py DENSE_RATE_HZ, the same
#: numbers; tests/test_mission_limits.py keeps them in step). It evaluates each vehicle there.
DENSE_RATE_HZ = 50.0
DENSE_SAMPLES_PER_INTERVAL = 8
#: Vehicles x dense samples: a one-hour flight of 22 vehicles; ~0.5 GiB at the verifier's
#: ~100 bytes per vehicle and sample, and the verifier's time is linear in it.
MAX_DENSE_SAMPLES = 4_000_000

# Physical ranges: every number that reaches the planner is bounded, so float extremes (1e300,
# 1e-300) never do; the bounds are generous for quadcopters, and each has its reason in the docs.
#: Metres from the mission origin, for any position, obstacle centre or height. The mission frame
#: is a flat NED tangent plane: 10 km out the Earth has curved 7.8 m below it, and MAVLink's
#: float32 local positions still resolve 1 mm.
MAX_DISTANCE_M = 10_000.0
#: m/s: max_speed range; also the bound on any start or goal velocity.
MIN_SPEED_MPS, MAX_SPEED_MPS = 0.01, 100.0
#: m/s^2: specific thrust above g to hover, up to ~10 g (racing quadcopters reach 5-6 g).
MAX_THRUST_ACCEL = 100.0
#: deg: a tilt bound below 1 deg leaves no horizontal thrust to speak of; 89 is no bound at all.
MIN_TILT_DEG, MAX_TILT_DEG = 1.0, 89.0
#: m: obstacle radius (a centimetre is below any tracking accuracy), rod length, separation.
MIN_RADIUS_M = 0.01
MIN_ROD_M, MAX_ROD_M = 0.1, 100.0
MIN_SEPARATION_M, MAX_SEPARATION_M = 0.01, 1000.0
#: m AMSL: below the Dead Sea shore (-430 m) to above Everest (8849 m).
MIN_ALT_M, MAX_ALT_M = -1000.0, 10_000.0
#: SCvx settings, in the planner's scaled units (order one): radii, tolerance, lambda, factors.
#: Far outside these the radius update or the penalty overflows or underflows the solver.
MIN_RADIUS_SCALED, MAX_RADIUS_SCALED = 1e-9, 1e3
MIN_TOLERANCE, MAX_TOLERANCE = 1e-12, 1.0
MIN_WEIGHT, MAX_WEIGHT = 1e-6, 1e8
MAX_RADIUS_FACTOR = 100.0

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


class _TooManyProblems(Exception):
    """Raised by _Reader.report at MAX_PROBLEMS: stops reading a file that is mostly errors."""


@dataclass
class _Reader:
    """Collects problems and remembers the line of every node read, by field path."""

    source: str
    problems: List[Problem] = field(default_factory=list)
    lines: Dict[str, int] = field(default_factory=dict)

    def report(self, line: Optional[int], path: str, reason: str) -> None:
        # Escaped here too, not only in Problem.__str__: callers that read .reason or .field
        # (the daemon's STATUSTEXT) get no raw control character from the file either.
        self.problems.append(Problem(self.source, line, printable(path or _DOCUMENT),
                                     printable(reason)))
        if len(self.problems) >= MAX_PROBLEMS:
            raise _TooManyProblems()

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

    def error(self) -> MissionError:
        # Sorted by line so the list reads top to bottom; stable, so same-line order is kept.
        problems = sorted(self.problems, key=lambda p: p.line or 0)
        if len(problems) >= MAX_PROBLEMS:
            problems.append(Problem(self.source, None, _DOCUMENT,
                                    f"stopped after {MAX_PROBLEMS} problems; fix these first"))
        return MissionError(problems)


_LAST_PATH_PART = re.compile(r"(\.[^.\[\]]+|\[\d+\])$")


def _parent(path: str) -> str:
    parent = _LAST_PATH_PART.sub("", path)
    return "" if parent == path else parent


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


_CLIP = 60  # characters of a user's text quoted in a message


def _clip(text: str, limit: int = _CLIP) -> str:
    """``text`` shortened for a message: a 200 kB scalar must not become a 200 kB message."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _quote(text: str) -> str:
    """A user's text in a message: clipped, quoted, non-printable characters escaped (repr)."""
    return repr(text) if len(text) <= _CLIP else repr(text[:_CLIP]) + f"... ({len(text)} characters)"


_KEY_WORD = re.compile(r"[^.\[\]]{1,64}")


def _key_label(key: str) -> str:
    """A mapping key as a path part: as written if it is short and printable, else quoted."""
    return key if _KEY_WORD.fullmatch(key) and key.isprintable() else _quote(key)


def _show(value: Any) -> str:
    """A value as the user wrote it, for messages (repr keeps floats exact, quotes strings)."""
    if isinstance(value, tuple):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, str):
        return _quote(value)
    return repr(value)


def _num(x: float) -> str:
    """A computed number, for messages."""
    return f"{x:.6g}"


def _vec(p: Sequence[float]) -> str:
    return "(" + ", ".join(_num(float(c)) for c in p) + ")"


# --- YAML 1.2 core schema ----------------------------------------------------------------------

_TAG = "tag:yaml.org,2002:"
_STR, _INT, _FLOAT, _BOOL, _NULL = (_TAG + t for t in ("str", "int", "float", "bool", "null"))
# YAML 1.2.2 section 10.3.2 (core schema), the tag of a plain scalar by its text.
_CORE_NULL = frozenset({"", "~", "null", "Null", "NULL"})
_CORE_BOOL = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}
_CORE_INT10 = re.compile(r"[-+]?[0-9]+")
_CORE_INT8 = re.compile(r"0o[0-7]+")
_CORE_INT16 = re.compile(r"0x[0-9a-fA-F]+")
_CORE_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")
_CORE_INF = re.compile(r"[-+]?\.(inf|Inf|INF)")
_CORE_NAN = re.compile(r"\.(nan|NaN|NAN)")
_LEADING_ZERO = re.compile(r"[-+]?0[0-9]+")
# Digits beyond any finite double (1.8e308): such an integer is "too large", never converted
# (Python refuses int() of more than 4300 digits, and a huge int would be slow to compare).
_MAX_INT_DIGITS = 400
_YAML11 = yaml.resolver.Resolver()  # only to explain what YAML 1.1 would have read


def _core_tag(text: str) -> str:
    if text in _CORE_NULL:
        return _NULL
    if text in _CORE_BOOL:
        return _BOOL
    if _CORE_INT10.fullmatch(text) or _CORE_INT8.fullmatch(text) or _CORE_INT16.fullmatch(text):
        return _INT
    if _CORE_FLOAT.fullmatch(text) or _CORE_INF.fullmatch(text) or _CORE_NAN.fullmatch(text):
        return _FLOAT
    return _STR


class _Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe composer with YAML 1.2 core-schema tags on plain scalars (PyYAML's own
    resolver is YAML 1.1: ``010`` octal, ``1:30`` = 90, ``yes`` = true...). Quoted scalars are
    text, explicit tags (``!!int``) are kept, collections are resolved as before."""

    def resolve(self, kind: type, value: Any, implicit: Any) -> str:
        if kind is yaml.ScalarNode and implicit[0]:  # plain, untagged
            return _core_tag(value)
        return super().resolve(kind, value, implicit)


def _core_int(text: str) -> Union[int, float]:
    """An integer by the core schema; +-inf (a float) when beyond any finite double."""
    sign, digits = (-1, text[1:]) if text[:1] == "-" else (1, text.lstrip("+"))
    if _LEADING_ZERO.fullmatch(text):
        raise ValueError(
            f"{_clip(text)}: an integer with a leading zero is ambiguous (YAML 1.1 reads it as "
            f"octal, YAML 1.2 as decimal): write it without the zero, or as 0o... for octal")
    for pattern, base, skip in ((_CORE_INT8, 8, 2), (_CORE_INT16, 16, 2), (_CORE_INT10, 10, 0)):
        if pattern.fullmatch(text):
            body = digits[skip:]
            if len(body.lstrip("0")) > _MAX_INT_DIGITS:
                return sign * math.inf
            return sign * int(body, base)
    raise ValueError(f"cannot read {_quote(text)} as an integer")


def _core_float(text: str) -> float:
    if _CORE_NAN.fullmatch(text):
        return math.nan
    if _CORE_INF.fullmatch(text):
        return -math.inf if text.startswith("-") else math.inf
    if _CORE_FLOAT.fullmatch(text):
        return float(text)  # overflow gives inf, refused by Number
    if _core_tag(text) == _INT:  # "!!float 5"
        return float(_core_int(text))
    raise ValueError(f"cannot read {_quote(text)} as a number")


def _is_null(node: yaml.Node) -> bool:
    return isinstance(node, yaml.ScalarNode) and node.tag == _NULL


def _scalar_value(node: yaml.ScalarNode) -> Any:
    """The Python value of a scalar node by its tag, with YAML 1.2 core-schema rules also for
    explicit tags (``!!int 0o17``). Raises ValueError, with a message, if unreadable."""
    tag, text = node.tag, node.value
    if tag == _STR:
        return text
    if tag == _INT:
        return _core_int(text)
    if tag == _FLOAT:
        return _core_float(text)
    if tag == _BOOL:
        if text in _CORE_BOOL:
            return _CORE_BOOL[text]
        raise ValueError(f"cannot read {_quote(text)} as a boolean (true or false)")
    if tag == _NULL:
        return None
    raise ValueError(f"unsupported YAML tag {_quote(tag)} on {_quote(text)}")


def _yaml11_hint(node: yaml.Node) -> str:
    """For a plain scalar that is text in YAML 1.2 but something else in YAML 1.1 (``1:30``,
    ``1_000``, ``yes``): say so, since the user probably meant the YAML 1.1 reading."""
    if not (isinstance(node, yaml.ScalarNode) and node.tag == _STR and node.style is None):
        return ""
    old = _YAML11.resolve(yaml.ScalarNode, node.value, (True, False))
    if old in (_INT, _FLOAT):
        return (" (a YAML 1.1 number form, e.g. 1:30 or 1_000; mission files are YAML 1.2, "
                "where it is text: write a plain decimal number)")
    if old == _BOOL:
        return " (a YAML 1.1 boolean; mission files are YAML 1.2: use true or false)"
    return ""


def _what(node: yaml.Node) -> str:
    """What the user wrote, for 'expected X, got Y' messages."""
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    tag = node.tag
    if tag == _STR:
        return f"the string {_quote(node.value)}{_yaml11_hint(node)}"
    if tag in (_INT, _FLOAT):
        return f"the number {_clip(node.value)}"
    if tag == _BOOL:
        return f"the boolean {_clip(node.value)}"
    if tag == _NULL:
        return "an empty value"
    return f"a {_quote(tag)} value {_quote(node.value)}"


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


def _in_range(lo: float, hi: float, unit: str = "", why: str = "", lo_open: bool = False) -> Check:
    """``lo <= x <= hi`` (``lo < x`` with ``lo_open``); ``why`` is added to the message."""
    doc = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")
    because = f" ({why})" if why else ""
    return Check(doc, lambda x: (x > lo if lo_open else x >= lo) and x <= hi,
                 lambda x: f"{_show(x)} must be {doc}{because}")


def _norm_at_most(hi: float, unit: str, doc: str, quantity: str, why: str) -> Check:
    """A vector whose Euclidean norm is at most ``hi`` (math.hypot: no overflow for 1e300)."""
    return Check(f"{doc} <= {hi:g} {unit}", lambda v: math.hypot(*v) <= hi,
                 lambda v: f"{_vec(v)}: {quantity} {_num(math.hypot(*v))} {unit} is more than "
                           f"{hi:g} {unit} ({why})")


def _all(*checks: Check) -> Check:
    """Every one of ``checks``; the message is the first failing one's."""
    return Check(", ".join(c.doc for c in checks), lambda x: all(c.ok(x) for c in checks),
                 lambda x: next(c.reason(x) for c in checks if not c.ok(x)))


POSITIVE = _greater(0)
NON_NEGATIVE = _at_least(0)
ABOVE_GRAVITY = Check(
    f"> g = {GRAVITY} m/s^2",
    lambda x: x > GRAVITY,
    lambda x: f"{_show(x)} must exceed g = {GRAVITY} m/s^2 (specific thrust must be able to hover)",
)
THRUST = _all(ABOVE_GRAVITY, Check(
    f"<= {MAX_THRUST_ACCEL:g} m/s^2",
    lambda x: x <= MAX_THRUST_ACCEL,
    lambda x: f"{_show(x)} must be <= {MAX_THRUST_ACCEL:g} m/s^2 (about 10 g, beyond any quadcopter)",
))
SPEED = _in_range(MIN_SPEED_MPS, MAX_SPEED_MPS, "m/s", "from 1 cm/s to 100 m/s, a quadcopter's range")
_FAR = (f"the mission frame is a flat tangent plane: keep within {MAX_DISTANCE_M / 1000:g} km "
        f"of the origin")
POSITION = _norm_at_most(MAX_DISTANCE_M, "m", "distance from the origin",
                         "its distance from the mission origin", _FAR)
CENTER = _norm_at_most(MAX_DISTANCE_M, "m", "distance from the origin",
                       "its distance from the mission origin", _FAR)
VELOCITY = _norm_at_most(MAX_SPEED_MPS, "m/s", "speed", "the speed", "no quadcopter flies faster")
RADIUS = _in_range(MIN_RADIUS_M, MAX_DISTANCE_M, "m", "a centimetre is below any tracking accuracy")
MARGIN = _in_range(0, MAX_DISTANCE_M, "m", _FAR)
ROD_LENGTH = _in_range(MIN_ROD_M, MAX_ROD_M, "m", "a rod two quadcopters can carry")
SEPARATION = _in_range(MIN_SEPARATION_M, MAX_SEPARATION_M, "m")
ALTITUDE = _in_range(MIN_ALT_M, MAX_ALT_M, "m", "from below the Dead Sea shore to above Everest")
FLIGHT_TIME = _in_range(MIN_FLIGHT_TIME_S, MAX_FLIGHT_TIME_S, "s",
                        f"a flight of {MAX_FLIGHT_TIME_S:g} s is longer than any battery lasts; "
                        f"below {MIN_FLIGHT_TIME_S:g} s the planner's time scale underflows")
NODES = _in_range(3, MAX_NODES, "", f"at least 3; above {MAX_NODES} the subproblem no longer "
                                    f"fits in ~2 GiB")
ITERATIONS = _in_range(1, MAX_ITERATIONS, "", "bounds the planning time")
RADIUS_SCALED = _in_range(MIN_RADIUS_SCALED, MAX_RADIUS_SCALED, "",
                          "scaled units, order one; outside, the radius update over- or underflows")
TOLERANCE = _in_range(MIN_TOLERANCE, MAX_TOLERANCE)
WEIGHT = _in_range(MIN_WEIGHT, MAX_WEIGHT, "", "lambda ~ 10 is an exact penalty for this scaling")
RADIUS_FACTOR = _in_range(1, MAX_RADIUS_FACTOR, lo_open=True)
ACCEPTANCE_RATIO = Check("in [0, 1)", lambda x: 0 <= x < 1)
SLOPE_DEG = Check("in (0, 90]", lambda x: 0 < x <= 90)
TILT_DEG = _in_range(MIN_TILT_DEG, MAX_TILT_DEG, "deg",
                     "below 1 deg there is no horizontal thrust; 89 deg is no bound at all")
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
IDENTIFIER = Check(
    "identifier-like (a letter or _, then letters, digits, _ or -)",
    lambda s: _IDENTIFIER.fullmatch(s) is not None,
    lambda s: f"{_quote(s)} is not a valid name: use a letter or _, then letters, digits, _ or -",
)
NOT_BLANK = Check("a non-empty string", lambda s: s.strip() != "", lambda s: "must not be empty")
NAME_LENGTH = Check(
    f"at most {MAX_NAME_CHARS} characters",
    lambda s: len(s) <= MAX_NAME_CHARS,
    lambda s: f"{_quote(s)} is longer than {MAX_NAME_CHARS} characters",
)
MISSION_NAME = _all(NOT_BLANK, NAME_LENGTH)
VEHICLE_NAME = _all(NAME_LENGTH, IDENTIFIER)
NOT_EMPTY_LIST = Check("a non-empty list", lambda xs: len(xs) > 0, lambda xs: "must not be empty")
INCREASING_PAIR = Check(
    "[low, high] with low < high",
    lambda p: p[0] < p[1],
    lambda p: f"{_show(p)}: the first value must be below the second",
)
HEIGHTS = Check(
    f"each in [-{MAX_DISTANCE_M:g}, {MAX_DISTANCE_M:g}] m",
    lambda p: all(abs(z) <= MAX_DISTANCE_M for z in p),
    lambda p: f"{_show(p)}: heights must be in [-{MAX_DISTANCE_M:g}, {MAX_DISTANCE_M:g}] m ({_FAR})",
)
DISTINCT_PAIR = Check(
    "two different names",
    lambda p: p[0] != p[1],
    lambda p: f"a rod must join two different vehicles, got {_quote(p[0])} twice",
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
        if not (isinstance(node, yaml.ScalarNode) and node.tag in (_INT, _FLOAT)):
            # bool, null, text (quoted "5" included), timestamps, collections...
            rd.report(_line(node), path, f"expected {self.expect}, got {_what(node)}")
            return INVALID
        try:
            value = _scalar_value(node)
        except ValueError as exc:  # "!!int abc", or a leading zero
            rd.report(_line(node), path, str(exc))
            return INVALID
        try:
            value = float(value)
        except OverflowError:  # an integer too big for a float
            value = math.inf
        if math.isnan(value):
            rd.report(_line(node), path, "NaN is not allowed")
            return INVALID
        if math.isinf(value):
            rd.report(_line(node), path, f"{_clip(node.value)} is not finite")
            return INVALID
        return value


@dataclass(frozen=True)
class Integer(Kind):
    def describe(self) -> str:
        return "integer"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == _INT:
            try:
                value = _scalar_value(node)
            except ValueError as exc:
                rd.report(_line(node), path, str(exc))
                return INVALID
            if isinstance(value, float):  # beyond _MAX_INT_DIGITS
                rd.report(_line(node), path, f"{_clip(node.value)} is too large")
                return INVALID
            return value
        rd.report(_line(node), path, f"expected an integer, got {_what(node)}")
        return INVALID


@dataclass(frozen=True)
class Boolean(Kind):
    """``true`` or ``false`` (YAML 1.2: never ``yes``/``no``/``on``/``off``, never a number)."""

    def describe(self) -> str:
        return "`true` or `false`"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == _BOOL:
            try:
                return _scalar_value(node)
            except ValueError as exc:  # "!!bool yes"
                rd.report(_line(node), path, str(exc))
                return INVALID
        rd.report(_line(node), path, f"expected true or false, got {_what(node)}")
        return INVALID


def _unprintable(text: str) -> Optional[str]:
    """The first non-printable character of ``text`` (controls, ANSI escapes, bidi overrides,
    zero-width characters, line separators...), or None. Spaces are printable."""
    return next((c for c in text if not c.isprintable()), None)


@dataclass(frozen=True)
class Text(Kind):
    """A string of printable characters: a name or a path that reaches a terminal, a log or a
    STATUSTEXT must not carry escape sequences."""

    def describe(self) -> str:
        return "string"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == _STR:
            bad = _unprintable(node.value)
            if bad is not None:
                rd.report(_line(node), path, f"{_quote(node.value)} contains the non-printable "
                                             f"character {bad!r}: text must be printable")
                return INVALID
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
        if isinstance(node, yaml.ScalarNode) and node.tag in (_STR, _INT):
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
        is_text = isinstance(node, yaml.ScalarNode) and node.tag == _STR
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
    """A list of up to ``max_items``; read as a Python list whose bad entries are INVALID.

    The length is checked before any entry is read: a list of a million entries (aliases make
    that cheap to write) is refused at once."""

    item: Kind
    max_items: int = 1000
    what: str = "entries"  # for the message: "100 vehicles, more than ..."

    def describe(self) -> str:
        return f"list of {self.item.describe()}"

    def read(self, node: yaml.Node, rd: _Reader, path: str) -> Any:
        if not isinstance(node, yaml.SequenceNode):
            rd.report(_line(node), path, f"expected a list, got {_what(node)}")
            return INVALID
        if len(node.value) > self.max_items:
            rd.report(_line(node), path,
                      f"{len(node.value)} {self.what}, more than the limit of {self.max_items}")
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
            sub = _join(path, _key_label(key))  # a key with an escape must not reach the terminal
            if key == "<<" and key_node.style is None:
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
    # difflib is quadratic in the key's length: only suggest for keys of a plausible length
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6) if len(key) <= 64 else []
    if close:
        return f"unknown key {_quote(key)} (did you mean {close[0]!r}?)"
    return f"unknown key {_quote(key)}; known keys: {', '.join(known)}"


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
        Field("alt", NUMBER, required=True, check=ALTITUDE,
              doc="altitude, m (same reference as the vehicles' origins)"),
    ),
    make=GeoPoint,
)

LIMITS = Record(
    (
        Field("max_speed", NUMBER, check=SPEED, doc="bound on |velocity|, m/s"),
        Field("max_thrust_accel", NUMBER, check=THRUST,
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
        Field("trust_region", NUMBER, default=_SCVX_DEFAULTS.trust_region,
              check=RADIUS_SCALED, doc="initial trust-region radius (planner's scaled units)"),
        Field("virtual_control_weight", NumberOrWord("auto", "sized to the problem"),
              default=None, check=WEIGHT,
              doc="penalty weight lambda on virtual control; `auto` = sized to the problem"),
        Field("tolerance", NUMBER, default=_SCVX_DEFAULTS.tolerance, check=TOLERANCE,
              doc="stop when the predicted decrease of the penalised cost is below this"),
        Field("max_iterations", Integer(), default=_SCVX_DEFAULTS.max_iterations,
              check=ITERATIONS, doc="iteration cap"),
        Field("trust_region_norm", Choice(TRUST_REGION_NORMS),
              default=_SCVX_DEFAULTS.trust_region_norm, doc="norm of the trust-region constraint"),
        Field("rho0", NUMBER, default=_SCVX_DEFAULTS.rho0, check=ACCEPTANCE_RATIO,
              doc="reject a step whose actual/predicted decrease ratio is below this"),
        Field("rho1", NUMBER, default=_SCVX_DEFAULTS.rho1, check=ACCEPTANCE_RATIO,
              doc="shrink the trust region below this ratio"),
        Field("rho2", NUMBER, default=_SCVX_DEFAULTS.rho2, check=ACCEPTANCE_RATIO,
              doc="grow the trust region above this ratio"),
        Field("shrink", NUMBER, default=_SCVX_DEFAULTS.shrink, check=RADIUS_FACTOR,
              doc="radius /= shrink on a poor step"),
        Field("grow", NUMBER, default=_SCVX_DEFAULTS.grow, check=RADIUS_FACTOR,
              doc="radius *= grow on a good step"),
        Field("min_trust_region", NUMBER, default=_SCVX_DEFAULTS.min_trust_region,
              check=RADIUS_SCALED, doc="smallest radius"),
        Field("max_trust_region", NUMBER, default=_SCVX_DEFAULTS.max_trust_region,
              check=RADIUS_SCALED, doc="largest radius"),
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
        Field("final_time", NumberOrWord("free", "minimum time"), default=None,
              check=FLIGHT_TIME, doc="`free` = minimum time; or a fixed time in s"),
        Field("nodes", Integer(), default=_PLANNER_DEFAULTS.nodes, check=NODES,
              doc="number of discretisation nodes"),
        Field("time_guess", NUMBER, default=None, check=FLIGHT_TIME,
              doc="initial guess for a free final time, s; left out = computed from the mission"),
        Field("scvx", SCVX, default=_SCVX_DEFAULTS, doc="SCvx algorithm settings"),
    ),
    make=PlannerSettings,
)

BOUNDARY = Record(
    (
        Field("position", VEC3, required=True, check=POSITION,
              doc="NED position in the mission frame, m"),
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
        Field("between", Seq(Text(), 2, "name, name"), required=True, check=DISTINCT_PAIR,
              doc="the two vehicles the rod joins"),
        Field("length", NUMBER, required=True, check=ROD_LENGTH, doc="rod length, m"),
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
        Field("center", Seq(NUMBER, 2, "north, east"), required=True, check=CENTER,
              doc="horizontal position of the axis, m"),
        Field("radius", NUMBER, required=True, check=RADIUS, doc="m"),
        Field("margin", NUMBER, default=0.0, check=MARGIN,
              doc="extra clearance, m; keep-out radius = radius + margin"),
        Field("z_range", Seq(NUMBER, 2, "z_min, z_max"), default=None,
              check=_all(INCREASING_PAIR, HEIGHTS),
              doc="vertical extent, NED down-positive m; left out = infinitely tall"),
    ),
    make=_make_cylinder,
)

SCHEMA = Record(
    (
        Field("name", Text(), required=True, check=MISSION_NAME, doc="mission name"),
        Field("origin", ORIGIN, required=True, doc="the mission frame is NED metres from here"),
        Field("defaults", DEFAULTS, doc="values shared by all vehicles"),
        Field("planner", PLANNER, default=_PLANNER_DEFAULTS, doc="planner settings"),
        Field("vehicles", ListOf(VEHICLE, MAX_VEHICLES, "vehicles"), required=True,
              check=NOT_EMPTY_LIST, doc="the vehicles"),
        Field("links", ListOf(LINK, MAX_LINKS, "links"), default=(),
              doc="rigid rods between pairs of vehicles"),
        Field("obstacles", ListOf(OBSTACLE, MAX_OBSTACLES, "obstacles"), default=(),
              doc="vertical cylinders"),
        Field("separation", NUMBER, default=None, check=SEPARATION,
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
                f"unknown vehicle {_quote(link.between[j])}; vehicles: "
                f"{_clip(', '.join(declared), 200) or 'none'}",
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


def _double_integrator_time(dist: float, u0: float, uf: float, acc: float, dec: float,
                            vmax: float) -> float:
    """A lower bound on the time to move ``dist`` > 0 along a line from speed ``u0`` to ``uf``
    with acceleration in [-dec, acc] and |speed| <= vmax: the accelerate-cruise-brake profile,
    which is the minimum time when it exists; else just dist / vmax."""
    u0, uf = min(max(u0, -vmax), vmax), min(max(uf, -vmax), vmax)
    best = dist / vmax
    # peak speed of accelerate-then-brake: dist = (vp^2 - u0^2)/(2 acc) + (vp^2 - uf^2)/(2 dec)
    vp2 = (2 * dist + u0 * u0 / acc + uf * uf / dec) / (1 / acc + 1 / dec)
    if vp2 < max(u0, uf, 0.0) ** 2:  # needs an overshoot: no simple profile, keep the bound
        return best
    vp = math.sqrt(vp2)
    if vp <= vmax:
        return max(best, (vp - u0) / acc + (vp - uf) / dec)
    cruise = dist - (vmax * vmax - u0 * u0) / (2 * acc) - (vmax * vmax - uf * uf) / (2 * dec)
    return max(best, (vmax - u0) / acc + (vmax - uf) / dec + max(cruise, 0.0) / vmax)


def _least_flight_time(v: Vehicle) -> float:
    """A lower bound, in s, on ``v``'s flight from start to goal under its limits.

    Projections of the motion are relaxations: along the displacement u the kinematic
    acceleration u.(a + g) lies in [-(amax - u.g), amax + u.g] (|a| <= amax); horizontally it is
    at most amax sin(tilt) with a tilt bound; the velocity changes by at most (amax + g) per s.
    So this never exceeds the true minimum time, and refusing a mission on it is safe."""
    amax, vmax = v.limits.max_thrust_accel, v.limits.max_speed
    p0, pf = np.array(v.start.position), np.array(v.goal.position)
    v0, vf = np.array(v.start.velocity), np.array(v.goal.velocity)
    best = float(np.linalg.norm(vf - v0)) / (amax + GRAVITY)
    d = pf - p0
    dist = float(np.linalg.norm(d))
    if dist > 0:
        u = d / dist
        ug = float(u[2]) * GRAVITY  # gravity is +z (down) in NED
        best = max(best, _double_integrator_time(dist, float(u @ v0), float(u @ vf),
                                                 amax + ug, amax - ug, vmax))
    horizontal = float(np.hypot(d[0], d[1]))
    if horizontal > 0 and v.limits.max_tilt_deg is not None:
        h = np.array([d[0], d[1], 0.0]) / horizontal
        ah = amax * math.sin(math.radians(v.limits.max_tilt_deg))
        best = max(best, _double_integrator_time(horizontal, float(h @ v0), float(h @ vf), ah, ah,
                                                 vmax))
    return best


def _coupled_groups(names: Sequence[str], links: Sequence[Link], separation: bool) -> List[List[str]]:
    """Vehicles sharing one SCvx problem, as plan/planner.py coupled_groups forms them: joined
    by rods, and all of them together when a separation is set."""
    if separation:
        return [list(names)] if names else []
    parent = {n: n for n in names}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for link in links:
        if all(n in parent for n in link.between):
            parent[root(link.between[0])] = root(link.between[1])
    groups: Dict[str, List[str]] = {}
    for n in names:
        groups.setdefault(root(n), []).append(n)
    return list(groups.values())


def _subproblem_estimate(vehicles: int, rods: int, pairs: int, obstacles: int, nodes: int,
                         free_time: bool) -> Tuple[int, int, float]:
    """(variables, parameters, bytes) of one coupled group's convex subproblem as cvxpy
    canonicalises it (DPP: every Jacobian entry, datum and reference value is a Parameter).

    Calibrated on this planner: per vehicle and node ~23 cvxpy variables (state, thrust,
    virtual control, slacks) and ~17 parameters; per rod or separation pair and node 1
    variable (its virtual control) and 7 parameters (6 Jacobian entries and a value); per
    obstacle, vehicle and node 2 rows (node keep-out and chord keep-out) with 2 variables and 8
    parameters; per obstacle, rod and node 1 and 5. Peak memory of the canonicalisation was
    measured at 24-25 bytes x variables x parameters for a free final time; fixed-time missions
    have fewer of both but cost up to ~K/5 times more per pair (one cvxpy constraint per
    vehicle for the fixed-time dynamics). tests/test_mission_limits.py checks the counts against
    cvxpy's, so a change to the planner that breaks the calibration shows up there."""
    kn = vehicles * nodes
    coupling = (rods + pairs) * nodes
    around, rod_around = obstacles * kn, obstacles * rods * nodes
    variables = 23 * kn + coupling + 2 * around + rod_around
    parameters = 17 * kn + 7 * coupling + 8 * around + 5 * rod_around
    factor = 1.0 if free_time else max(1.0, vehicles / 5)
    return variables, parameters, 25.0 * variables * parameters * factor


def _names(names: Sequence[str], most: int = 4) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def _check_resources(raw: Dict[str, Any], vehicles: List[Tuple[int, Vehicle]],
                     links: List[Tuple[int, Link]], rd: _Reader) -> None:
    """The limits that depend on several fields (constants at the top of this module): what
    `plan` would allocate and how long it would run. Single counts first; the subproblem
    estimate, which combines them, only when they pass (one clear reason per mission)."""
    planner, entries = raw.get("planner", INVALID), raw.get("vehicles", INVALID)
    separation = raw.get("separation", None)
    raw_obstacles = raw.get("obstacles", ())
    if not _ok(planner) or not _ok(entries) or not _ok(separation) or not _ok(raw_obstacles):
        return  # reported already; the counts below would be guesses
    n, k, fits = planner.nodes, len(entries), True
    if k * n > MAX_VEHICLE_NODES:
        fits = False
        rd.report_at("planner.nodes",
                     f"{k} vehicles x {n} nodes = {k * n}, more than the limit of "
                     f"{MAX_VEHICLE_NODES} (plan size and planning time): use fewer nodes")
    linked = {frozenset(link.between) for _, link in links}
    pairs = k * (k - 1) // 2 - len(linked) if separation is not None else 0
    if pairs * n > MAX_SEPARATION_PAIR_NODES:
        fits = False
        rd.report_at("separation",
                     f"separation constrains every pair of vehicles not joined by a rod at every "
                     f"node: {pairs} pairs x {n} nodes = {pairs * n}, more than the limit of "
                     f"{MAX_SEPARATION_PAIR_NODES}: use fewer vehicles or nodes, or split the fleet")
    horizon = planner.final_time
    if horizon is None:  # free final time: the least time the flight can take
        horizon = planner.time_guess or 0.0
        for i, v in vehicles:
            least = _least_flight_time(v)
            horizon = max(horizon, least)
            if least > MAX_FLIGHT_TIME_S:
                fits = False
                rd.report_at(
                    f"vehicles[{i}].goal.position",
                    f"the flight from start to goal takes at least {_num(least)} s at max_speed = "
                    f"{_show(v.limits.max_speed)} m/s and max_thrust_accel = "
                    f"{_show(v.limits.max_thrust_accel)} m/s^2, more than the limit of "
                    f"{MAX_FLIGHT_TIME_S:g} s on a flight")
    groups = _coupled_groups([v.name for _, v in vehicles], [link for _, link in links],
                             separation is not None)
    samples = k * (DENSE_RATE_HZ * horizon + (DENSE_SAMPLES_PER_INTERVAL + 1) * n * len(groups))
    if fits and samples > MAX_DENSE_SAMPLES:
        fits = False
        rd.report_at("planner.final_time",
                     f"{k} vehicles flying {_num(horizon)} s need {_num(samples)} samples to "
                     f"verify the plan at {DENSE_RATE_HZ:g} Hz, more than the limit of "
                     f"{MAX_DENSE_SAMPLES}: shorten the flight or use fewer vehicles")
    if not fits:
        return
    obstacles = len(raw_obstacles)
    for group in groups:
        members = set(group)
        rods = sum(1 for _, link in links if link.between[0] in members)
        group_pairs = len(group) * (len(group) - 1) // 2 - rods if separation is not None else 0
        _, _, size = _subproblem_estimate(len(group), rods, group_pairs, obstacles, n,
                                          planner.final_time is None)
        if size > MAX_SUBPROBLEM_BYTES:
            rd.report_at(
                "planner.nodes",
                f"planning {_names(group)} ({len(group)} coupled vehicle(s), {rods} rod(s), "
                f"{group_pairs} separation pair(s), {obstacles} obstacle(s), {n} nodes) needs about "
                f"{size / 2 ** 20:.0f} MiB to build its convex subproblem, more than the limit of "
                f"{MAX_SUBPROBLEM_BYTES / 2 ** 20:.0f} MiB: use fewer nodes, obstacles or coupled "
                f"vehicles")
            return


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
    _check_resources(raw, vehicles, links, rd)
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


def _too_large(size: int) -> str:
    return (f"{size} bytes, more than the limit of {MAX_FILE_BYTES // 1024} KiB on a mission "
            f"file (real missions are a few KiB)")


def _read_text(path: Union[str, Path], source: str) -> str:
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
        raise fail(f"more than {MAX_FILE_BYTES} bytes, the limit on a mission file "
                   f"(real missions are a few KiB)")
    try:
        return data.decode("utf-8-sig")  # -sig: tolerate a UTF-8 BOM
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text ({exc.reason} at byte {exc.start}: "
                   f"{data[exc.start:exc.start + 1]!r}); is it a binary file?") from None


def _compose(text: str, rd: _Reader, schema: "Record" = None, what: str = "a mission",
             needs: str = "name, origin and vehicles") -> Optional[yaml.Node]:
    """The YAML node tree (YAML 1.2 scalars), or None after reporting why there is none."""
    schema = SCHEMA if schema is None else schema
    if len(text) > MAX_FILE_BYTES or len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        rd.report(None, _DOCUMENT, _too_large(len(text.encode("utf-8", "surrogatepass"))))
        return None
    try:
        root = yaml.compose(text, Loader=_Yaml12Loader)
    except yaml.reader.ReaderError as exc:  # a control character or NUL anywhere in the text
        char = exc.character if isinstance(exc.character, str) else chr(exc.character)
        line = text.count("\n", 0, max(exc.position, 0)) + 1
        rd.report(line, _DOCUMENT, f"the character {char!r} (U+{ord(char):04X}) is not allowed "
                                   f"in a YAML file: control characters must be escaped")
        return None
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
    except yaml.YAMLError as exc:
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
    mission = None
    try:
        root = _compose(text, rd)
        if root is not None:
            rd.lines[""] = _line(root)
            raw = SCHEMA.read(root, rd, "")
            mission = _check_mission(raw, rd)
    except _TooManyProblems:
        mission = None
    if mission is None:
        raise rd.error()
    return mission


def load_mission(path: Union[str, Path]) -> Mission:
    """Read and validate the mission file at ``path``; ``Mission.source`` is ``str(path)``.

    The file's size is checked before it is read (MAX_FILE_BYTES)."""
    source = str(path)
    return parse_mission(_read_text(path, source), source)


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
    text = _read_text(path, source)
    rd = _Reader(source)
    raw: Dict[str, Any] = {}
    try:
        root = _compose(text, rd, schema, what, needs)
        if root is not None:
            rd.lines[""] = _line(root)
            raw = schema.read(root, rd, "")
            if check is not None and isinstance(raw, dict):
                check(raw, rd.report_at)  # even with other problems: all of them at once
    except _TooManyProblems:
        pass
    if rd.problems:
        raise rd.error()
    return raw
