"""Mission errors: every problem found in a mission file, each pointing at a file, line and field.

The loader collects all the problems it can find in one pass and raises a single
:class:`MissionError`, so a user fixes a mission in one round instead of one error at a time.
``str(error)`` gives one line per problem, in the compiler style editors understand::

    missions/a.yaml:12: vehicles[1].limits.max_thrust_accel: 9.5 must exceed g = 9.80665 m/s^2 ...
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


def printable(text: str) -> str:
    """``text`` with every non-printable character escaped as Python does in a repr (``\\x1b``,
    ``\\n``, ``\\u202e``): a message built from a hostile file must not drive the terminal (an
    ANSI escape sequence), hide text (a bidi override) or forge lines (a newline)."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a mission.

    ``line`` is 1-based, or None when the problem has no place in the file (the file cannot be
    read, it is empty). ``field`` is a dotted, indexed path such as ``vehicles[1].goal.velocity``;
    ``<file>`` and ``<document>`` stand for the file and the YAML document as a whole.
    """

    file: str
    line: int | None
    field: str
    reason: str

    def __str__(self) -> str:
        # The last line of defence: whatever a reason quotes, it is printed escaped, one line.
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return printable(f"{where}: {self.field}: {self.reason}")


class MissionError(Exception):
    """A mission file that cannot be used, with every :class:`Problem` found in it."""

    problems: tuple[Problem, ...]

    def __init__(self, problems: Iterable[Problem]) -> None:
        self.problems = tuple(problems)
        if not self.problems:
            raise ValueError("MissionError needs at least one Problem")
        super().__init__(self.__str__())

    @classmethod
    def single(cls, file: str, line: int | None, field: str, reason: str) -> MissionError:
        """A MissionError with a single problem."""
        return cls([Problem(file, line, field, reason)])

    def __str__(self) -> str:
        return "\n".join(str(p) for p in self.problems)
