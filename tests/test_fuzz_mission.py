"""Fuzzing `companion validate` and `companion plan` with hostile mission files (issue 9).

Two sources of input, both run IN-PROCESS through ``companion.cli.main`` with stdout and
stderr captured:

* structured: a small valid mission whose fields are replaced, deleted or joined by extra
  keys, with extreme floats, wrong types, YAML 1.1 oddities (``010``, ``1:30``, ``yes``) and
  text with control characters;
* mutations of the repo's real missions: random byte edits (control bytes, invalid UTF-8,
  YAML punctuation, digits), line deletions and duplications.

For every example: no exception escapes (argparse's SystemExit counts as an exit code), the
exit code is 0, 1 or 2, a failure says why on stderr, nothing prints a traceback or a raw
control character, and time and memory stay bounded. `plan` only runs on missions kept small
(at most 16 nodes and 2 vehicles), since planning takes tens of milliseconds to seconds.

Reproducible: derandomized, no example database; the whole file runs in well under a minute.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.cli import main

ROOT = Path(__file__).resolve().parents[1]
REAL = {p.name: p.read_bytes() for p in sorted((ROOT / "mission_configs").glob("*.yaml"))}
_WORK_DIR = tempfile.TemporaryDirectory(prefix="companion-fuzz-")  # removed at exit
WORK = Path(_WORK_DIR.name)

#: Bounds per example (generous for a loaded 2-core machine; a regression is orders beyond).
VALIDATE_SECONDS, PLAN_SECONDS = 3.0, 45.0
VALIDATE_BYTES = 64 * 2**20  # traced allocations while validating one file
PLAN_RSS_GROWTH_KIB = 1536 * 1024  # growth of the process's peak RSS during one plan

SETTINGS = dict(
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``companion.cli.main(argv)`` in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
    return code, out.getvalue(), err.getvalue()


def check_run(command: str, path: Path) -> tuple[int, str, str]:
    """Run one command on one file and assert the contract; returns what it printed."""
    traced = command == "validate"
    if traced:
        tracemalloc.start()
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    t0 = time.perf_counter()
    try:
        code, out, err = run_cli(
            [command, str(path), "--quiet"] if command == "plan" else [command, str(path)]
        )
    finally:
        elapsed = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] if traced else 0
        if traced:
            tracemalloc.stop()
    assert code in (0, 1, 2), (code, err)
    assert "Traceback" not in err and "Traceback" not in out
    if code != 0:
        assert err.strip(), f"{command} exit {code} without a reason"
    for text in (out, err):
        assert all(c.isprintable() or c == "\n" for c in text), repr(text[:500])
    if command == "validate":
        assert elapsed < VALIDATE_SECONDS, elapsed
        assert peak < VALIDATE_BYTES, peak
        assert "internal error" not in err, err  # the loader itself must never fail
        if code == 2:
            for line in err.strip().splitlines():
                assert line.startswith(str(path)), line  # FILE[:LINE]: FIELD: REASON
    else:
        assert elapsed < PLAN_SECONDS, elapsed
        growth = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_before
        assert growth < PLAN_RSS_GROWTH_KIB, growth
        if code == 0:
            assert json.loads(out)["feasible"] is True
    return code, out, err


def write(data: bytes, name: str = "m.yaml") -> Path:
    path = WORK / name
    path.write_bytes(data)
    return path


# --- structured generation ---------------------------------------------------------------------

BASE: dict = {
    "name": "fuzz",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
    "defaults": {"limits": {"max_speed": 3.0, "max_thrust_accel": 15.0}},
    "planner": {"final_time": "free", "nodes": 10, "scvx": {"max_iterations": 30}},
    "vehicles": [
        {"name": "alpha", "start": {"position": [0, 0, -2]}, "goal": {"position": [6, 2, -3]}},
    ],
}

ODDITIES = [
    "010",
    "0o10",
    "0x1F",
    "-0x1F",
    "1:30",
    "190:20:30",
    "1_000",
    "0b101",
    "yes",
    "no",
    "on",
    "off",
    "y",
    "~",
    "null",
    "",
    "!!int abc",
    "!!float 1:30",
    "!!bool yes",
    "!!str 5",
    "'5'",
    '"5"',
    ".nan",
    ".NaN",
    ".inf",
    "-.inf",
    "1e999",
    "-1e999",
    "-0",
    "+5",
    "5.",
    ".5",
    "1e-300",
    "1e300",
    "9.80665",
    "9.806650000000001",
    "free",
    "auto",
    "[]",
    "{}",
    "[1, 2]",
    "{a: 1}",
    "<<",
    "&a 1",
    "*a",
    "!!python/object:os.system x",
    "2001-12-14",
    "=",
    "?",
    "|",
    ">",
    "99999999999999999999999999999999999999",
    "0" * 500 + "1",
    "9" * 5000,
    "-",
    "- x",
]
_EXTREME = st.sampled_from(
    [
        0.0,
        -0.0,
        1e-300,
        -1e-300,
        5e-324,
        1e300,
        -1e300,
        1.7976931348623157e308,
        9.80665,
        0.01,
        0.00999,
        100.0,
        100.00001,
        3600.0,
        3600.1,
        10_000.0,
        10_000.1,
    ]
)


def yaml_of(value: Any) -> str:
    """Flow YAML for a generated value; strings are written as raw YAML (they are tokens)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{yaml_of(k)}: {yaml_of(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(yaml_of(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # 1e+300, inf, nan: YAML 1.2 floats or text
    return str(value)


def document(mission: dict) -> str:
    return "".join(f"{yaml_of(k)}: {yaml_of(v)}\n" for k, v in mission.items())


control_text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12).map(
    json.dumps
)  # JSON escapes (\u001b, \n, ...) are YAML double-quoted escapes
leaf = st.one_of(
    st.integers(-20, 20),  # plausible values, so that some mutants still validate
    st.floats(-20, 20),
    st.floats(allow_nan=True, allow_infinity=True),
    _EXTREME,
    st.integers(),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from(ODDITIES),
    control_text,
    st.booleans(),
)
values = st.recursive(
    leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(["a", "type", "name", "x"]), inner, max_size=3),
    ),
    max_leaves=6,
)
extra_keys = st.one_of(
    st.sampled_from(["nodez", "<<", "colour", "max_speed", "position", "name"]), control_text
)


def _containers(node: Any, path: tuple = ()) -> list[tuple]:
    """Paths of every dict and list in the mission, for choosing what to mutate."""
    found = [path]
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        if isinstance(value, (dict, list)):
            found += _containers(value, path + (key,))
    return found


def _at(node: Any, path: tuple) -> Any:
    for key in path:
        node = node[key]
    return node


@st.composite
def mutated_missions(draw) -> str:
    mission = copy.deepcopy(BASE)
    if draw(st.booleans()):  # sometimes a second vehicle, links, obstacles, separation
        mission["vehicles"].append(
            {"name": "bravo", "start": {"position": [0, 3, -2]}, "goal": {"position": [6, 5, -3]}}
        )
        if draw(st.booleans()):
            mission["separation"] = 1.0
        if draw(st.booleans()):
            mission["links"] = [{"between": ["alpha", "bravo"], "length": 3.0}]
    if draw(st.booleans()):
        mission["obstacles"] = [{"type": "cylinder", "center": [3, -4], "radius": 0.5}]
    for _ in range(draw(st.integers(0, 4))):
        paths = _containers(mission)
        target = _at(mission, draw(st.sampled_from(paths)))
        keys = list(target) if isinstance(target, dict) else list(range(len(target)))
        op = draw(st.sampled_from(["set", "set", "delete", "add"]))
        if op == "add" or not keys:
            if isinstance(target, dict):
                target[draw(extra_keys)] = draw(values)
            else:
                target.append(draw(values))
        elif op == "delete":
            del target[draw(st.sampled_from(keys))]
        else:
            target[draw(st.sampled_from(keys))] = draw(values)
    return document(mission)


@settings(max_examples=150, **SETTINGS)
@given(mutated_missions(), st.integers(0, 3))
def test_structured_missions_validate_and_plan_cleanly(text: str, dice: int) -> None:
    path = write(text.encode("utf-8", "surrogatepass"))
    code, _, _ = check_run("validate", path)
    if code == 0 and dice == 0 and _small(path):  # plan one in four of those that validate
        check_run("plan", path)


# --- valid-ish small missions that actually plan -----------------------------------------------

#: Values at and beyond the edges of every range; one parameter of a mission gets one of them.
EDGES = [
    0.0,
    -1.0,
    1e-300,
    1e300,
    -1e300,
    0.00999,
    100.00001,
    3600.1,
    10_000.1,
    9.8,
    90.0,
    1e999,
    "010",
    "1:30",
    "yes",
    ".nan",
    "'3'",
    '"\\e[31m"',
]


@st.composite
def small_missions(draw) -> str:
    """At most 2 vehicles and 16 nodes, every value in range except (sometimes) one."""
    broken = draw(
        st.sampled_from(
            [
                None,
                None,
                None,
                "max_speed",
                "max_thrust_accel",
                "max_tilt_deg",
                "final_time",
                "trust_region",
                "alt",
                "radius",
                "separation",
                "position",
                "name",
            ]
        )
    )

    def pick(key: str, choices: list) -> Any:
        return draw(st.sampled_from(EDGES)) if key == broken else draw(st.sampled_from(choices))

    limits: dict = {
        "max_speed": pick("max_speed", [0.5, 3.0, 5.0, 0.01, 100.0]),
        "max_thrust_accel": pick("max_thrust_accel", [10.5, 15.0, 100.0, 9.80666]),
    }
    if broken == "max_tilt_deg" or draw(st.booleans()):
        limits["max_tilt_deg"] = pick("max_tilt_deg", [30.0, 45.0, 1.0, 89.0])
    scvx: dict = {"max_iterations": draw(st.integers(1, 25))}
    if broken == "trust_region" or draw(st.booleans()):
        scvx["trust_region"] = pick("trust_region", [0.1, 1.0, 1e-9, 1000.0])
    mission = {
        "name": pick("name", ["small", "Zürich-✓"]),
        "origin": {"lat": 47.4, "lon": 8.5, "alt": pick("alt", [0.0, 488.0, -1000.0])},
        "defaults": {"limits": limits},
        "planner": {
            "final_time": pick("final_time", ["free", "free", 5.0, 20.0, 3600.0]),
            "nodes": draw(st.integers(3, 16)),
            "scvx": scvx,
        },
        "vehicles": [],
    }
    for k in range(draw(st.integers(1, 2))):
        start = [draw(st.integers(-30, 30)), draw(st.integers(-30, 30)) + 70 * k, draw(st.integers(-30, 0))]
        goal = draw(st.one_of(st.just(list(start)), st.lists(st.integers(-30, 30), min_size=3, max_size=3)))
        if broken == "position" and k == 0:
            goal[draw(st.integers(0, 2))] = draw(st.sampled_from(EDGES))
        mission["vehicles"].append(
            {"name": f"v{k}", "start": {"position": start}, "goal": {"position": goal}}
        )
    if broken == "radius" or draw(st.booleans()):
        mission["obstacles"] = [
            {
                "type": "cylinder",
                "center": [draw(st.integers(-30, 30)), draw(st.integers(-30, 30))],
                "radius": pick("radius", [0.5, 1.0, 0.01]),
            }
        ]
    if len(mission["vehicles"]) == 2 and (broken == "separation" or draw(st.booleans())):
        mission["separation"] = pick("separation", [0.5, 1.0])
    return document(mission)


def _small(path: Path) -> bool:
    """Small enough to plan within the fuzz budget."""
    from companion.mission import load_mission

    mission = load_mission(path)
    return mission.planner.nodes <= 16 and len(mission.vehicles) <= 2


@settings(max_examples=30, **SETTINGS)
@given(small_missions())
def test_small_missions_validate_and_plan_cleanly(text: str) -> None:
    path = write(text.encode(), "small.yaml")
    code, _, _ = check_run("validate", path)
    if code == 0:
        check_run("plan", path)


# --- mutations of the repo's real missions -----------------------------------------------------

_JUNK = [
    b"\x00",
    b"\x1b[2J",
    b"\x07",
    b"\xff",
    b"\xc3",
    b"\xe2\x80\xae",
    b"\r",
    b"\t",
    b":",
    b"-",
    b"[",
    b"]",
    b"{",
    b"}",
    b",",
    b"&a",
    b"*a",
    b"!!",
    b"'",
    b'"',
    b"#",
    b"0",
    b"9",
    b"e",
    b".",
    b"~",
    b"<<: ",
    b"\n",
    b"  ",
    b"1:30",
    b"010",
    b"yes",
    b"1e300",
    b"-1e300",
    b"1e-300",
]


@st.composite
def mutated_real_missions(draw) -> tuple[str, bytes]:
    name = draw(st.sampled_from(sorted(REAL)))
    # Fewer nodes, so a mutant that still validates plans in well under a second.
    data = bytearray(REAL[name].replace(b"nodes: 40", b"nodes: 12"))
    for _ in range(draw(st.integers(1, 5))):
        op = draw(st.sampled_from(["insert", "delete", "replace", "line"]))
        i = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "insert":
            data[i:i] = draw(st.one_of(st.sampled_from(_JUNK), st.binary(min_size=1, max_size=4)))
        elif op == "delete":
            del data[i : i + draw(st.integers(1, 12))]
        elif op == "replace":
            data[i : i + 1] = draw(st.sampled_from(_JUNK))
        else:  # delete or duplicate a whole line
            lines = bytes(data).split(b"\n")
            j = draw(st.integers(0, len(lines) - 1))
            lines[j : j + 1] = [] if draw(st.booleans()) else [lines[j], lines[j]]
            data = bytearray(b"\n".join(lines))
    return name, bytes(data)


@settings(max_examples=120, **SETTINGS)
@given(mutated_real_missions(), st.integers(0, 4))
def test_mutated_real_missions_validate_and_plan_cleanly(mutant: tuple[str, bytes], dice: int) -> None:
    name, data = mutant
    path = write(data, name)
    code, _, _ = check_run("validate", path)
    if code == 0 and dice == 0 and _small(path):  # plan one in five of those that validate
        check_run("plan", path)
