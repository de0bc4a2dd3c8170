"""A small declarative schema framework for YAML documents, with line numbers in every problem.

A schema is a table: a :class:`Record` of :class:`Field` s, each read by its :class:`Kind`
(number, integer, string, list, mapping, ...) from a composed YAML node tree (see
:mod:`companion.mission.yaml12`), never from constructed Python objects: nodes carry their line
numbers, so every problem names the line of the offending node, as ``FILE:LINE: FIELD: REASON``.
Reading checks types, finiteness, single-field constraints (:class:`Check`), constraints across
the fields of one mapping (:class:`RecordCheck`), list lengths, unknown and duplicate keys.

Every problem is collected (by a :class:`~companion.mission.reader.Reader`) instead of stopping
at the first; a value that failed to read becomes ``INVALID`` and the checks that depend on it
are skipped, so one mistake is reported once rather than cascading. Nothing here knows about
missions: the mission table is :mod:`companion.mission.schema`, and the daemon's
``companion.yaml`` is read with this too.

An empty value (``null``, ``~``, nothing) is an error, never a silent default: leave the key out
to get the default. Text must be printable: control characters (e.g. an ANSI escape written as
``"\\e[31m"``) and other non-printable characters are refused, and messages show them escaped,
never raw.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from . import yaml12
from .reader import ABSENT, INVALID, Reader, join, line, num, show, vec
from .yaml12 import FLOAT, INT, STR, clip, quote, scalar_value, what_is

_KEY_WORD = re.compile(r"[^.\[\]]{1,64}")


def _key_label(key: str) -> str:
    """A mapping key as a path part: as written if it is short and printable, else quoted."""
    return key if _KEY_WORD.fullmatch(key) and key.isprintable() else quote(key)


# ---------------------------------------------------------------------------------------------
# Checks: single-value constraints, with the wording used both in messages and in the docs
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Check:
    """A constraint on one value. ``doc`` reads as "must be <doc>"."""

    doc: str
    ok: Callable[[Any], bool]
    why: Callable[[Any], str] | None = None  # custom reason; default "<value> must be <doc>"

    def reason(self, value: Any) -> str:
        return self.why(value) if self.why else f"{show(value)} must be {self.doc}"


def greater(lo: float) -> Check:
    return Check(f"> {lo}", lambda x: x > lo)


def in_closed(lo: float, hi: float) -> Check:
    return Check(f"in [{lo}, {hi}]", lambda x: lo <= x <= hi)


def in_range(lo: float, hi: float, unit: str = "", why: str = "", lo_open: bool = False) -> Check:
    """``lo <= x <= hi`` (``lo < x`` with ``lo_open``); ``why`` is added to the message."""
    doc = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")
    because = f" ({why})" if why else ""
    return Check(
        doc,
        lambda x: (x > lo if lo_open else x >= lo) and x <= hi,
        lambda x: f"{show(x)} must be {doc}{because}",
    )


def norm_at_most(hi: float, unit: str, doc: str, quantity: str, why: str) -> Check:
    """A vector whose Euclidean norm is at most ``hi`` (math.hypot: no overflow for 1e300)."""
    return Check(
        f"{doc} <= {hi:g} {unit}",
        lambda v: math.hypot(*v) <= hi,
        lambda v: f"{vec(v)}: {quantity} {num(math.hypot(*v))} {unit} is more than {hi:g} {unit} ({why})",
    )


def all_of(*checks: Check) -> Check:
    """Every one of ``checks``; the message is the first failing one's."""
    return Check(
        ", ".join(c.doc for c in checks),
        lambda x: all(c.ok(x) for c in checks),
        lambda x: next(c.reason(x) for c in checks if not c.ok(x)),
    )


POSITIVE = greater(0)
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
IDENTIFIER = Check(
    "identifier-like (a letter or _, then letters, digits, _ or -)",
    lambda s: _IDENTIFIER.fullmatch(s) is not None,
    lambda s: f"{quote(s)} is not a valid name: use a letter or _, then letters, digits, _ or -",
)
NOT_BLANK = Check("a non-empty string", lambda s: s.strip() != "", lambda s: "must not be empty")
NOT_EMPTY_LIST = Check("a non-empty list", lambda xs: len(xs) > 0, lambda xs: "must not be empty")


@dataclass(frozen=True)
class RecordCheck:
    """A constraint across fields of one mapping, run when all of ``names`` read correctly.

    ``test`` returns (fields involved, reason) pairs; empty when satisfied. A problem is
    reported on the first involved field that is written in the file (a defaulted one has no
    line to point at), else on the first one.
    """

    doc: str
    names: tuple[str, ...]
    test: Callable[[dict[str, Any]], list[tuple[tuple[str, ...], str]]]


def strictly_increasing(*names: str) -> RecordCheck:
    def test(v: dict[str, Any]) -> list[tuple[tuple[str, ...], str]]:
        return [
            ((b, a), f"{a} = {show(v[a])} must be < {b} = {show(v[b])}")
            for a, b in zip(names, names[1:])
            if not v[a] < v[b]
        ]

    return RecordCheck(" < ".join(names), names, test)


def not_below(high: str, low: str) -> RecordCheck:
    def test(v: dict[str, Any]) -> list[tuple[tuple[str, ...], str]]:
        if v[high] >= v[low]:
            return []
        return [((high, low), f"{high} = {show(v[high])} must be >= {low} = {show(v[low])}")]

    return RecordCheck(f"{high} >= {low}", (high, low), test)


# ---------------------------------------------------------------------------------------------
# Kinds: how a node is read. Each returns the value, or INVALID after reporting why.
# ---------------------------------------------------------------------------------------------


class Kind:
    def describe(self) -> str:
        raise NotImplementedError

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        raise NotImplementedError


def read_node(kind: Kind, node: yaml.Node, rd: Reader, path: str) -> Any:
    """Read ``node`` as ``kind``, remembering its line; empty values are always an error."""
    rd.lines[path] = line(node)
    if yaml12.is_null(node):
        rd.report(line(node), path, "empty value: give a value, or leave the key out for its default")
        return INVALID
    return kind.read(node, rd, path)


@dataclass(frozen=True)
class Number(Kind):
    """A finite real number. Booleans are not numbers; NaN and infinities are rejected."""

    expect: str = "a number"

    def describe(self) -> str:
        return "number"

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        if not (isinstance(node, yaml.ScalarNode) and node.tag in (INT, FLOAT)):
            # bool, null, text (quoted "5" included), timestamps, collections...
            rd.report(line(node), path, f"expected {self.expect}, got {what_is(node)}")
            return INVALID
        try:
            value = scalar_value(node)
        except ValueError as exc:  # "!!int abc", or a leading zero
            rd.report(line(node), path, str(exc))
            return INVALID
        try:
            value = float(value)
        except OverflowError:  # an integer too big for a float
            value = math.inf
        if math.isnan(value):
            rd.report(line(node), path, "NaN is not allowed")
            return INVALID
        if math.isinf(value):
            rd.report(line(node), path, f"{clip(node.value)} is not finite")
            return INVALID
        return value


@dataclass(frozen=True)
class Integer(Kind):
    def describe(self) -> str:
        return "integer"

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == INT:
            try:
                value = scalar_value(node)
            except ValueError as exc:
                rd.report(line(node), path, str(exc))
                return INVALID
            if isinstance(value, float):  # beyond the digits of any finite double
                rd.report(line(node), path, f"{clip(node.value)} is too large")
                return INVALID
            return value
        rd.report(line(node), path, f"expected an integer, got {what_is(node)}")
        return INVALID


def _unprintable(text: str) -> str | None:
    """The first non-printable character of ``text`` (controls, ANSI escapes, bidi overrides,
    zero-width characters, line separators...), or None. Spaces are printable."""
    return next((c for c in text if not c.isprintable()), None)


@dataclass(frozen=True)
class Text(Kind):
    """A string of printable characters: a name or a path that reaches a terminal, a log or a
    STATUSTEXT must not carry escape sequences."""

    def describe(self) -> str:
        return "string"

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == STR:
            bad = _unprintable(node.value)
            if bad is not None:
                rd.report(
                    line(node),
                    path,
                    f"{quote(node.value)} contains the non-printable "
                    f"character {bad!r}: text must be printable",
                )
                return INVALID
            return node.value
        hint = " (quote it to use it as text)" if isinstance(node, yaml.ScalarNode) else ""
        rd.report(line(node), path, f"expected a string, got {what_is(node)}{hint}")
        return INVALID


@dataclass(frozen=True)
class Choice(Kind):
    """One of a few words. Integers are matched by their text, so ``1`` and ``"1"`` are equal."""

    options: tuple[str, ...]

    def describe(self) -> str:
        return "one of " + ", ".join(f"`{o}`" for o in self.options)

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        text: str | None = None
        if isinstance(node, yaml.ScalarNode) and node.tag in (STR, INT):
            try:
                text = str(scalar_value(node))
            except ValueError:
                text = None
        if text in self.options:
            return text
        rd.report(line(node), path, f"must be one of {', '.join(self.options)}; got {what_is(node)}")
        return INVALID


@dataclass(frozen=True)
class NumberOrWord(Kind):
    """A number, or one reserved word that means ``meaning`` (read as None)."""

    word: str
    meaning: str

    def describe(self) -> str:
        return f"number or `{self.word}`"

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        is_text = isinstance(node, yaml.ScalarNode) and node.tag == STR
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

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        if not isinstance(node, yaml.SequenceNode):
            rd.report(line(node), path, f"expected a list {self.describe()}, got {what_is(node)}")
            return INVALID
        if len(node.value) != self.length:
            rd.report(
                line(node),
                path,
                f"expected {self.length} values {self.describe()}, got {len(node.value)}",
            )
            return INVALID
        values = tuple(read_node(self.item, n, rd, f"{path}[{i}]") for i, n in enumerate(node.value))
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

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        if not isinstance(node, yaml.SequenceNode):
            rd.report(line(node), path, f"expected a list, got {what_is(node)}")
            return INVALID
        if len(node.value) > self.max_items:
            rd.report(
                line(node), path, f"{len(node.value)} {self.what}, more than the limit of {self.max_items}"
            )
            return INVALID
        return [read_node(self.item, n, rd, f"{path}[{i}]") for i, n in enumerate(node.value)]


@dataclass(frozen=True)
class Field:
    """One key of a mapping: the unit of the schema table."""

    name: str
    kind: Kind
    required: bool = False
    default: Any = ABSENT  # value when the key is left out; ABSENT = stays absent
    check: Check | None = None
    doc: str = ""

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        value = read_node(self.kind, node, rd, path)
        if value is INVALID or value is None or self.check is None:
            return value
        if not self.check.ok(value):
            rd.report(line(node), path, self.check.reason(value))
            return INVALID
        return value


@dataclass(frozen=True)
class Record(Kind):
    """A mapping with known keys. With ``make``, read as ``make(**values)`` when all are valid;
    without, as a dict of the values present (INVALID for bad ones)."""

    fields: tuple[Field, ...]
    make: Callable[..., Any] | None = None
    checks: tuple[RecordCheck, ...] = ()

    def describe(self) -> str:
        return "mapping"

    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def read(self, node: yaml.Node, rd: Reader, path: str) -> Any:
        if not isinstance(node, yaml.MappingNode):
            rd.report(
                line(node),
                path,
                f"expected a mapping with keys {', '.join(self.names())}, got {what_is(node)}",
            )
            return INVALID
        given = self._keys(node, rd, path)
        values: dict[str, Any] = {}
        for f in self.fields:
            sub = join(path, f.name)
            if f.name in given:
                values[f.name] = f.read(given[f.name], rd, sub)
            elif f.required:
                rd.report(line(node), sub, "required field is missing")
                values[f.name] = INVALID
            elif f.default is not ABSENT:
                values[f.name] = f.default
        self._cross_check(values, given, rd, path)
        if self.make is None:
            return values
        if any(v is INVALID for v in values.values()):
            return INVALID
        return self.make(**values)

    def _keys(self, node: yaml.MappingNode, rd: Reader, path: str) -> dict[str, yaml.Node]:
        """The value node of each known key; reports unknown, duplicate and non-text keys."""
        known = self.names()
        given: dict[str, yaml.Node] = {}
        first_line: dict[str, int] = {}
        for key_node, value_node in node.value:
            at = line(key_node)
            if not isinstance(key_node, yaml.ScalarNode):
                rd.report(at, path, f"keys must be plain words, got {what_is(key_node)}")
                continue
            key = key_node.value
            sub = join(path, _key_label(key))  # a key with an escape must not reach the terminal
            if key == "<<" and key_node.style is None:
                rd.report(at, sub, "YAML merge keys (<<) are not supported: write the keys out")
            elif key in first_line:
                rd.report(at, sub, f"duplicate key (first given on line {first_line[key]})")
            elif key not in known:
                rd.report(at, sub, _unknown_key(key, known))
            else:
                given[key] = value_node
            first_line.setdefault(key, at)
        return given

    def _cross_check(
        self, values: dict[str, Any], given: dict[str, yaml.Node], rd: Reader, path: str
    ) -> None:
        for check in self.checks:
            if not all(n in values and values[n] is not INVALID for n in check.names):
                continue
            for involved, reason in check.test(values):
                name = next((n for n in involved if n in given), involved[0])
                rd.report_at(join(path, name), reason)
                values[name] = INVALID


def _unknown_key(key: str, known: Sequence[str]) -> str:
    # difflib is quadratic in the key's length: only suggest for keys of a plausible length
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6) if len(key) <= 64 else []
    if close:
        return f"unknown key {quote(key)} (did you mean {close[0]!r}?)"
    return f"unknown key {quote(key)}; known keys: {', '.join(known)}"


NUMBER = Number()
