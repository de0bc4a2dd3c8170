"""Collecting the problems found while reading a YAML document against a schema.

A :class:`Reader` remembers the line of every node read, by field path (``vehicles[1].goal``),
and collects every problem as ``FILE:LINE: FIELD: REASON`` (a :class:`Problem`), up to
MAX_PROBLEMS, into one :class:`MissionError`. A value that failed to read is ``INVALID``: its
problem is already reported, and the checks that depend on it stay quiet. Also the formatting
of values in messages (:func:`show`, :func:`num`, :func:`vec`). Nothing here knows about
missions.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import yaml

from .errors import MissionError, Problem, printable
from .limits import MAX_PROBLEMS
from .yaml12 import quote

DOCUMENT = "<document>"  # field name for problems about the YAML document as a whole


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


def valid(value: Any) -> bool:
    """Whether ``value`` was read correctly (is not INVALID)."""
    return value is not INVALID


# ---------------------------------------------------------------------------------------------
# Reading context and small helpers
# ---------------------------------------------------------------------------------------------


class TooManyProblems(Exception):
    """Raised by Reader.report at MAX_PROBLEMS: stops reading a file that is mostly errors."""


@dataclass
class Reader:
    """Collects problems and remembers the line of every node read, by field path."""

    source: str
    problems: list[Problem] = field(default_factory=list)
    lines: dict[str, int] = field(default_factory=dict)

    def report(self, line: int | None, path: str, reason: str) -> None:
        # Escaped here too, not only in Problem.__str__: callers that read .reason or .field
        # (the daemon's STATUSTEXT) get no raw control character from the file either.
        self.problems.append(Problem(self.source, line, printable(path or DOCUMENT), printable(reason)))
        if len(self.problems) >= MAX_PROBLEMS:
            raise TooManyProblems()

    def report_at(self, path: str, reason: str) -> None:
        """Report on ``path`` at its line, or the nearest enclosing node's if it was defaulted."""
        self.report(self.line_of(path), path, reason)

    def line_of(self, path: str) -> int | None:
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
            problems.append(
                Problem(
                    self.source, None, DOCUMENT, f"stopped after {MAX_PROBLEMS} problems; fix these first"
                )
            )
        return MissionError(problems)


_LAST_PATH_PART = re.compile(r"(\.[^.\[\]]+|\[\d+\])$")


def _parent(path: str) -> str:
    parent = _LAST_PATH_PART.sub("", path)
    return "" if parent == path else parent


def join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def show(value: Any) -> str:
    """A value as the user wrote it, for messages (repr keeps floats exact, quotes strings)."""
    if isinstance(value, tuple):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, str):
        return quote(value)
    return repr(value)


def num(x: float) -> str:
    """A computed number, for messages."""
    return f"{x:.6g}"


def vec(p: Iterable[float]) -> str:
    """A point or vector (any iterable of numbers: a tuple, an array), for messages."""
    return "(" + ", ".join(num(float(c)) for c in p) + ")"
