"""YAML 1.2 (core schema) scalars on top of PyYAML, which implements YAML 1.1.

Documents are composed (``yaml.compose`` with :class:`Yaml12Loader`: PyYAML's safe loader,
YAML 1.2 tags on plain scalars) into a node tree, never constructed into Python objects
directly; :func:`scalar_value` gives a scalar node's value by the core schema's rules:

* numbers: ``5``, ``-3``, ``5.0``, ``1e-4``, ``1.0e4``, ``.5``, ``0x1F`` (hex), ``0o17`` (octal).
  An integer with a leading zero (``010``) is refused: YAML 1.1 tools read it as octal 8, YAML
  1.2 ones as 10, and the same file must not mean two things. YAML 1.1-only forms are text
  (``1:30`` sexagesimal, ``1_000``, ``0b101``); :func:`what_is` says so in a message.
* booleans are ``true``/``false`` only (also ``True``/``TRUE``..., as the core schema has them);
  ``yes``, ``no``, ``on``, ``off`` are text. Booleans are never numbers.
* ``null``/``~``/empty is tagged null. Quoted scalars are always text: ``"5"`` is not a number.

Also the quoting of a user's text in messages (:func:`clip`, :func:`quote`). Nothing here
knows about missions (but the YAML 1.1 hints' wording, "mission files are YAML 1.2").
"""

from __future__ import annotations

import math
import re
from typing import Any

import yaml

_TAG = "tag:yaml.org,2002:"
STR, INT, FLOAT, BOOL, NULL = (_TAG + t for t in ("str", "int", "float", "bool", "null"))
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

_CLIP = 60  # characters of a user's text quoted in a message


def clip(text: str, limit: int = _CLIP) -> str:
    """``text`` shortened for a message: a 200 kB scalar must not become a 200 kB message."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def quote(text: str) -> str:
    """A user's text in a message: clipped, quoted, non-printable characters escaped (repr)."""
    return repr(text) if len(text) <= _CLIP else repr(text[:_CLIP]) + f"... ({len(text)} characters)"


def _core_tag(text: str) -> str:
    if text in _CORE_NULL:
        return NULL
    if text in _CORE_BOOL:
        return BOOL
    if _CORE_INT10.fullmatch(text) or _CORE_INT8.fullmatch(text) or _CORE_INT16.fullmatch(text):
        return INT
    if _CORE_FLOAT.fullmatch(text) or _CORE_INF.fullmatch(text) or _CORE_NAN.fullmatch(text):
        return FLOAT
    return STR


class Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe composer with YAML 1.2 core-schema tags on plain scalars (PyYAML's own
    resolver is YAML 1.1: ``010`` octal, ``1:30`` = 90, ``yes`` = true...). Quoted scalars are
    text, explicit tags (``!!int``) are kept, collections are resolved as before."""

    def resolve(self, kind: type, value: Any, implicit: Any) -> str:
        if kind is yaml.ScalarNode and implicit[0]:  # plain, untagged
            return _core_tag(value)
        return super().resolve(kind, value, implicit)


def _core_int(text: str) -> int | float:
    """An integer by the core schema; +-inf (a float) when beyond any finite double."""
    sign, digits = (-1, text[1:]) if text[:1] == "-" else (1, text.lstrip("+"))
    if _LEADING_ZERO.fullmatch(text):
        raise ValueError(
            f"{clip(text)}: an integer with a leading zero is ambiguous (YAML 1.1 reads it as "
            f"octal, YAML 1.2 as decimal): write it without the zero, or as 0o... for octal"
        )
    for pattern, base, skip in ((_CORE_INT8, 8, 2), (_CORE_INT16, 16, 2), (_CORE_INT10, 10, 0)):
        if pattern.fullmatch(text):
            body = digits[skip:]
            if len(body.lstrip("0")) > _MAX_INT_DIGITS:
                return sign * math.inf
            return sign * int(body, base)
    raise ValueError(f"cannot read {quote(text)} as an integer")


def _core_float(text: str) -> float:
    if _CORE_NAN.fullmatch(text):
        return math.nan
    if _CORE_INF.fullmatch(text):
        return -math.inf if text.startswith("-") else math.inf
    if _CORE_FLOAT.fullmatch(text):
        return float(text)  # overflow gives inf, refused by Number
    if _core_tag(text) == INT:  # "!!float 5"
        return float(_core_int(text))
    raise ValueError(f"cannot read {quote(text)} as a number")


def is_null(node: yaml.Node) -> bool:
    return isinstance(node, yaml.ScalarNode) and node.tag == NULL


def scalar_value(node: yaml.ScalarNode) -> Any:
    """The Python value of a scalar node by its tag, with YAML 1.2 core-schema rules also for
    explicit tags (``!!int 0o17``). Raises ValueError, with a message, if unreadable."""
    tag, text = node.tag, node.value
    if tag == STR:
        return text
    if tag == INT:
        return _core_int(text)
    if tag == FLOAT:
        return _core_float(text)
    if tag == BOOL:
        if text in _CORE_BOOL:
            return _CORE_BOOL[text]
        raise ValueError(f"cannot read {quote(text)} as a boolean (true or false)")
    if tag == NULL:
        return None
    raise ValueError(f"unsupported YAML tag {quote(tag)} on {quote(text)}")


def _yaml11_hint(node: yaml.Node) -> str:
    """For a plain scalar that is text in YAML 1.2 but something else in YAML 1.1 (``1:30``,
    ``1_000``, ``yes``): say so, since the user probably meant the YAML 1.1 reading."""
    if not (isinstance(node, yaml.ScalarNode) and node.tag == STR and node.style is None):
        return ""
    old = _YAML11.resolve(yaml.ScalarNode, node.value, (True, False))
    if old in (INT, FLOAT):
        return (
            " (a YAML 1.1 number form, e.g. 1:30 or 1_000; mission files are YAML 1.2, "
            "where it is text: write a plain decimal number)"
        )
    if old == BOOL:
        return " (a YAML 1.1 boolean; mission files are YAML 1.2: use true or false)"
    return ""


def what_is(node: yaml.Node) -> str:
    """What the user wrote, for 'expected X, got Y' messages."""
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    tag = node.tag
    if tag == STR:
        return f"the string {quote(node.value)}{_yaml11_hint(node)}"
    if tag in (INT, FLOAT):
        return f"the number {clip(node.value)}"
    if tag == BOOL:
        return f"the boolean {clip(node.value)}"
    if tag == NULL:
        return "an empty value"
    return f"a {quote(tag)} value {quote(node.value)}"
