"""Hostile-input regressions (issue 9): resource limits, physical ranges, YAML 1.2 numbers,
printable text, and `companion plan`/`validate` exit codes without tracebacks.

Every example from the probe that found the crashes is here, as the mission that caused it.
"""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

import pytest

from companion.cli import main
from companion.mission import MissionError, load_mission, parse_mission
from companion.mission import limits as LIM
from companion.mission import load as L
from companion.mission.errors import Problem, printable
from tests.helpers import HOP_MISSION, ROOT

SRC = "m.yaml"

BASE = HOP_MISSION


def _fleet(count: int, nodes: int = 40, extra: str = "") -> str:
    """``count`` vehicles in a row 3 m apart, each flying 20 m north."""
    head = BASE.split("vehicles:")[0].replace("nodes: 20", f"nodes: {nodes}")
    rows = "".join(
        f"  - name: v{i}\n    start: {{position: [0, {3 * i}, -3]}}\n"
        f"    goal: {{position: [20, {3 * i}, -3]}}\n"
        for i in range(count)
    )
    return head + "vehicles:\n" + rows + extra


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _problems(text: str) -> list:
    with pytest.raises(MissionError) as info:
        parse_mission(text, SRC)
    return list(info.value.problems)


def _refused(text: str, line, field: str, *fragments: str) -> str:
    """``text`` is refused with a problem at ``line`` on ``field`` whose reason has all
    ``fragments``; returns the whole message (one line per problem)."""
    problems = _problems(text)
    hits = [
        p for p in problems if p.line == line and p.field == field and all(f in p.reason for f in fragments)
    ]
    assert hits, "\n".join(str(p) for p in problems)
    return "\n".join(str(p) for p in problems)


def _no_raw_controls(message: str) -> None:
    assert all(c.isprintable() or c == "\n" for c in message), repr(message)


# --- the probe's examples --------------------------------------------------------------------


def test_nodes_100000_is_refused_not_allocated() -> None:
    _refused(_edit(BASE, "nodes: 20", "nodes: 100000"), 5, "planner.nodes", "must be in [3, 400]")


def test_final_time_1e9_is_refused() -> None:
    _refused(_edit(BASE, "final_time: free", "final_time: 1e9"), 5, "planner.final_time", "in [0.01, 3600] s")
    _refused(
        _edit(BASE, "final_time: free", "nodes: 20, time_guess: 1e9, final_time: free"),
        5,
        "planner.time_guess",
        "in [0.01, 3600] s",
    )


def test_50_vehicles_with_separation_is_refused() -> None:
    text = _fleet(50, extra="separation: 1.0\n")
    message = _refused(
        text, text.count("\n"), "separation", "1225 pairs x 40 nodes = 49000", "more than the limit of 4000"
    )
    assert len(message.splitlines()) == 1  # the one clear reason, not a cascade
    parse_mission(_fleet(50))  # without separation they are planned one by one: fine


@pytest.mark.parametrize("where", ["[8, 3, -4]", "[0, 0, -2]"])
def test_positions_1e300_are_refused(where: str) -> None:
    line = 9 if where == "[8, 3, -4]" else 8
    end = "goal" if line == 9 else "start"
    _refused(
        _edit(BASE, where, "[1e300, 3, -4]"),
        line,
        f"vehicles[0].{end}.position",
        "1e+300 m is more than 10000 m",
    )
    _refused(
        _edit(BASE, "velocity: [0, 0, 0]}\n    goal", "velocity: [1e300, 0, 0]}\n    goal"),
        8,
        "vehicles[0].start.velocity",
        "speed 1e+300 m/s is more than 100 m/s",
    )


def test_max_speed_1e_300_is_refused() -> None:
    _refused(
        _edit(BASE, "max_speed: 5.0", "max_speed: 1e-300"),
        4,
        "defaults.limits.max_speed",
        "1e-300 must be in [0.01, 100] m/s",
    )


def test_max_thrust_accel_1e300_is_refused() -> None:
    _refused(
        _edit(BASE, "max_thrust_accel: 15.0", "max_thrust_accel: 1e300"),
        4,
        "defaults.limits.max_thrust_accel",
        "must be <= 100 m/s^2",
    )
    _refused(
        _edit(BASE, "max_thrust_accel: 15.0", "max_thrust_accel: 9.8"),
        4,
        "defaults.limits.max_thrust_accel",
        "must exceed g",
    )


def test_an_18_mb_file_is_refused_in_under_a_second(tmp_path: Path, capsys) -> None:
    path = tmp_path / "huge.yaml"
    with open(path, "w") as f:
        f.write(BASE)
        f.write(("# padding " + "x" * 90 + "\n") * (18 * 10**4))
    assert path.stat().st_size > 18 * 10**6
    t0 = time.perf_counter()
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert time.perf_counter() - t0 < 1.0
    assert str(info.value) == (
        f"{path}: <file>: {path.stat().st_size} bytes, more than the limit "
        "of 256 KiB on a mission file (real missions are a few KiB)"
    )
    t0 = time.perf_counter()
    assert main(["plan", str(path)]) == 2
    assert time.perf_counter() - t0 < 1.0
    assert "256 KiB" in capsys.readouterr().err
    # the same text handed over directly (the daemon's path) is refused too, before parsing
    t0 = time.perf_counter()
    _refused(path.read_text(), None, "<document>", "more than the limit of 256 KiB")
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_an_endless_file_is_read_no_further_than_the_limit() -> None:
    t0 = time.perf_counter()
    with pytest.raises(MissionError, match="more than 262144 bytes"):
        load_mission("/dev/zero")  # st_size is 0: only the bounded read stops it
    assert time.perf_counter() - t0 < 1.0


def test_nodes_010_is_refused_as_ambiguous() -> None:
    _refused(
        _edit(BASE, "nodes: 20", "nodes: 010"),
        5,
        "planner.nodes",
        "leading zero",
        "YAML 1.1 reads it as octal",
    )
    _refused(_edit(BASE, "max_speed: 5.0", "max_speed: 05"), 4, "defaults.limits.max_speed", "leading zero")


@pytest.mark.parametrize(
    "text, nodes", [("10", 10), ("0o10", 8), ("0x14", 20), ("+12", 12), ("!!int 0o17", 15)]
)
def test_yaml_1_2_integers(text: str, nodes: int) -> None:
    assert parse_mission(_edit(BASE, "nodes: 20", f"nodes: {text}")).planner.nodes == nodes


@pytest.mark.parametrize(
    "text, value",
    [
        ("1e-2", 0.01),
        ("1.0e1", 10.0),
        (".5", 0.5),
        ("5.", 5.0),
        ("01.5", 1.5),
        ("0x3", 3.0),
        ("-0", 0.0),
        ("+3", 3.0),
    ],
)
def test_yaml_1_2_floats(text: str, value: float) -> None:
    m = parse_mission(_edit(BASE, "position: [0, 0, -2]", f"position: [{text}, 0, -2]"))
    assert m.vehicles[0].start.position[0] == value


def test_sexagesimal_1_30_is_text_not_90() -> None:
    _refused(
        _edit(BASE, "final_time: free", "final_time: 1:30"),
        5,
        "planner.final_time",
        "got the string '1:30'",
        "YAML 1.1 number form",
        "YAML 1.2",
    )
    for form in ("1_000", "0b11", "190:20:30.15"):
        _refused(
            _edit(BASE, "max_speed: 5.0", f"max_speed: {form}"),
            4,
            "defaults.limits.max_speed",
            f"got the string '{form}'",
            "YAML 1.1 number form",
        )


@pytest.mark.parametrize("word", ["yes", "no", "on", "off", "Yes", "OFF"])
def test_yaml_1_1_booleans_are_text(word: str) -> None:
    _refused(
        _edit(BASE, "max_speed: 5.0", f"max_speed: {word}"),
        4,
        "defaults.limits.max_speed",
        f"got the string '{word}'",
        "YAML 1.1 boolean",
    )
    assert parse_mission(_edit(BASE, "name: hop", f"name: {word}")).name == word


def test_booleans_are_true_and_false_only_and_never_numbers() -> None:
    _refused(
        _edit(BASE, "max_speed: 5.0", "max_speed: true"),
        4,
        "defaults.limits.max_speed",
        "got the boolean true",
    )


def test_control_characters_in_a_name_are_refused_and_shown_escaped() -> None:
    message = _refused(
        _edit(BASE, "name: alpha", 'name: "al\\e[31mpha"'),
        7,
        "vehicles[0].name",
        "'al\\x1b[31mpha'",
        "non-printable character '\\x1b'",
    )
    _no_raw_controls(message)
    for escape in ("\\e[2J", "\\u202e", "\\x85", "\\u200b", "\\0", "\\n", "\\t"):
        message = _refused(
            _edit(BASE, "name: hop", f'name: "hop{escape}"'), 1, "name", "non-printable character"
        )
        _no_raw_controls(message)
    parse_mission(_edit(BASE, "name: hop", 'name: "Zürich hop ✓"'))  # printable Unicode is fine


def test_raw_control_characters_and_escaped_keys_never_reach_the_message() -> None:
    message = _refused(BASE + "colour: \x1b[31mred\n", 10, "<document>", "'\\x1b' (U+001B)")
    _no_raw_controls(message)
    message = _refused(
        _edit(BASE, "planner:", '"pl\\e[2Janner": 1\nplanner:'),
        5,
        "'pl\\x1b[2Janner'",
        "unknown key 'pl\\x1b[2Janner'",
    )
    _no_raw_controls(message)
    long_key = "k" * 5000
    message = _refused(
        BASE + f"? {long_key}\n: 1\n", 10, repr("k" * 60) + "... (5000 characters)", "unknown key"
    )
    assert len(message) < 400
    assert str(Problem("a\x1b.yaml", 1, "f\n", "r\x07")) == "a\\x1b.yaml:1: f\\n: r\\x07"
    assert printable("ok ✓") == "ok ✓"


# --- each limit --------------------------------------------------------------------------------


def test_list_limits_are_checked_before_reading_the_entries() -> None:
    _refused(_fleet(65, nodes=10), 7, "vehicles", "65 vehicles, more than the limit of 64")
    # 50 000 aliases of one vehicle fit in 200 KiB: refused without reading 50 000 vehicles.
    alias = _fleet(1, nodes=10).replace("  - name: v0", "  - &v\n    name: v0")
    bomb = alias + "links: [" + ", ".join(["*v"] * 50_000) + "]\n"
    t0 = time.perf_counter()
    _refused(bomb, 11, "links", "50000 links, more than the limit of 64")
    assert time.perf_counter() - t0 < 5.0
    obstacles = "obstacles:\n" + "".join(
        f"  - {{type: cylinder, center: [{i}, 100], radius: 0.5}}\n" for i in range(65)
    )
    _refused(BASE + obstacles, 11, "obstacles", "65 obstacles, more than the limit of 64")


def test_vehicles_times_nodes() -> None:
    text = _fleet(64, nodes=101)
    _refused(text, 5, "planner.nodes", "64 vehicles x 101 nodes = 6464", "limit of 6400")
    parse_mission(_fleet(64, nodes=100))


def test_least_flight_time_over_an_hour_is_refused() -> None:
    slow = _edit(BASE, "max_speed: 5.0", "max_speed: 0.01")
    slow = _edit(slow, "goal:  {position: [8, 3, -4]", "goal:  {position: [90, 3, -4]")
    _refused(slow, 9, "vehicles[0].goal.position", "takes at least 9007.22 s", "limit of 3600 s")
    # the same flight with a fixed time is well formed: infeasible, which the planner reports
    parse_mission(_edit(slow, "final_time: free", "final_time: 100"))


def test_dense_verification_samples() -> None:
    text = _edit(_fleet(30, nodes=20), "final_time: free", "final_time: 3600")
    _refused(text, 5, "planner.final_time", "30 vehicles flying 3600 s", "limit of 4000000")
    parse_mission(_edit(_fleet(20, nodes=20), "final_time: free", "final_time: 3600"))


def _pillars(count: int, radius: float = 0.5) -> str:
    """``count`` cylinders in a row 50 m west of the fleet: off every path, each one still a
    keep-out row per vehicle (and rod) and node, and a chord row where the nodes are coarse."""
    return "obstacles:\n" + "".join(
        f"  - {{type: cylinder, center: [{10 + 2 * j}, -50], radius: {radius}}}\n" for j in range(count)
    )


def _chain(first: int, last: int) -> str:
    """Rods joining v<first>, v<first + 1>, ..., v<last> (3 m apart in _fleet)."""
    return "".join(f"  - {{between: [v{r}, v{r + 1}], length: 3.0}}\n" for r in range(first, last))


@pytest.fixture
def direct_backend(monkeypatch):
    """The planner's default convex backend, whatever the environment of the test run."""
    monkeypatch.delenv(LIM.BACKEND_VARIABLE, raising=False)


def test_subproblem_estimate_bounds_the_combination(direct_backend) -> None:
    sep = "separation: 1.0\n"
    # the direct Clarabel path plans these in well under 100 MiB (measured): all accepted
    parse_mission(_fleet(8, nodes=40, extra=sep))  # 22 MiB measured, through cvxpy 3 GiB
    parse_mission(_fleet(8, nodes=80, extra=sep))
    parse_mission(_fleet(16, nodes=16, extra=sep))
    parse_mission(_edit(BASE, "nodes: 20", "nodes: 100") + _pillars(16))
    parse_mission(_edit(BASE, "nodes: 20", "nodes: 400") + _pillars(64))  # alone, 400 nodes fit
    parse_mission(_fleet(64, nodes=100, extra="links:\n" + _chain(0, 63)))  # 6400 coupled
    # what grows is obstacles x nodes x coupled vehicles: 8 in a rod chain at 400 nodes around
    # 64 obstacles measure 1.7 GiB above the imports (1.8 GiB in all), estimated 2041 MiB
    # (2109 since the rods' mid-interval bands: 42 nonzeros more per rod and node)
    chain = _fleet(8, nodes=400, extra="links:\n" + _chain(0, 7))
    message = _refused(
        chain + _pillars(64),
        5,
        "planner.nodes",
        "planning v0, v1, v2, v3 and 4 more (8 coupled vehicle(s), 7 rod(s), 0 separation "
        "pair(s), 64 obstacle(s), 400 nodes) needs about 2109 MiB to build and factorise its "
        "convex subproblem, more than the limit of 1536 MiB",
    )
    assert len(message.splitlines()) == 1
    parse_mission(chain + _pillars(32))  # ~1.2 GiB estimated


def test_groups_of_different_shapes_are_counted_together(direct_backend) -> None:
    """The planner keeps the subproblems of up to 8 group shapes built: a 4- and a 3-vehicle
    rod chain around 64 obstacles at 400 nodes measure 812 MiB alone, 1250 MiB together."""
    chains = _fleet(7, nodes=400, extra="links:\n" + _chain(0, 3) + _chain(4, 6))
    message = _refused(
        chains + _pillars(64),
        5,
        "planner.nodes",
        "these 2 need about 1750 MiB together, more than the limit of 1536 MiB",
        "v0, v1 and 2 more (4 coupled vehicle(s), 3 rod(s)",
        "~1012 MiB",
        "v4, v5 and 1 more (3 coupled vehicle(s), 2 rod(s)",
        "~738 MiB",
    )
    assert len(message.splitlines()) == 1
    parse_mission(chains + _pillars(32))
    # eight pairs of one shape share one built subproblem (measured: 425 MiB, one pair's 369)
    pairs = "links:\n" + "".join(
        f"  - {{between: [v{2 * i}, v{2 * i + 1}], length: 3.0}}\n" for i in range(8)
    )
    parse_mission(_fleet(16, nodes=400, extra=pairs) + _pillars(64))


def test_the_cvxpy_reference_path_keeps_its_estimate(monkeypatch) -> None:
    """COMPANION_SCVX_BACKEND=cvxpy plans through cvxpy's canonicalisation: up to ~33 B x
    variables x parameters (8 vehicles with separation at 30 nodes: 2.5-3.5 GiB measured, 16 MiB
    direct)."""
    monkeypatch.setenv(LIM.BACKEND_VARIABLE, "cvxpy")
    sep = "separation: 1.0\n"
    message = _refused(
        _fleet(8, nodes=40, extra=sep),
        5,
        "planner.nodes",
        "8 coupled vehicle(s)",
        "28 separation pair(s)",
        "6465 MiB to build its convex subproblem through cvxpy (COMPANION_SCVX_BACKEND=cvxpy)",
        "limit of 1536 MiB",
    )
    assert len(message.splitlines()) == 1
    _refused(_fleet(8, nodes=30, extra=sep), 5, "planner.nodes", "3637 MiB")
    _refused(_fleet(8, nodes=20, extra=sep), 5, "planner.nodes", "1617 MiB")
    parse_mission(_fleet(8, nodes=19, extra=sep))
    _refused(_edit(BASE, "nodes: 20", "nodes: 100") + _pillars(16), 5, "planner.nodes", "16 obstacle(s)")


def test_iterations_and_scvx_settings_are_bounded() -> None:
    scvx = _edit(BASE, "nodes: 20}", "nodes: 20, scvx: {max_iterations: 100000}}")
    _refused(scvx, 5, "planner.scvx.max_iterations", "in [1, 200]")
    for key, value in (
        ("trust_region", "1e300"),
        ("tolerance", "1e-300"),
        ("grow", "1e300"),
        ("virtual_control_weight", "1e300"),
        ("min_trust_region", "1e-300"),
    ):
        _refused(
            _edit(BASE, "nodes: 20}", f"nodes: 20, scvx: {{{key}: {value}}}}}"),
            5,
            f"planner.scvx.{key}",
            "must be in",
        )


@pytest.mark.parametrize(
    "old, new, line, field, fragment",
    [
        ("alt: 488.0", "alt: 1e300", 2, "origin.alt", "in [-1000, 10000] m"),
        (
            "max_thrust_accel: 15.0}",
            "max_thrust_accel: 15.0, max_tilt_deg: 1e-300}",
            4,
            "defaults.limits.max_tilt_deg",
            "in [1, 89] deg",
        ),
    ],
)
def test_physical_ranges(old: str, new: str, line: int, field: str, fragment: str) -> None:
    _refused(_edit(BASE, old, new), line, field, fragment)


@pytest.mark.parametrize(
    "obstacle, fragment",
    [
        ("{type: cylinder, center: [1e300, 0], radius: 1}", "more than 10000 m"),
        ("{type: cylinder, center: [50, 0], radius: 1e-300}", "in [0.01, 10000] m"),
        ("{type: cylinder, center: [50, 0], radius: 1, margin: 1e300}", "in [0, 10000] m"),
        ("{type: cylinder, center: [50, 0], radius: 1, z_range: [-1e300, 0]}", "heights must be in"),
    ],
)
def test_obstacle_ranges(obstacle: str, fragment: str) -> None:
    text = BASE + f"obstacles:\n  - {obstacle}\n"
    assert fragment in "\n".join(str(p) for p in _problems(text))


def test_rod_length_and_separation_ranges() -> None:
    pair = _fleet(2, nodes=10)
    _refused(pair + "links: [{between: [v0, v1], length: 1e300}]\n", 13, "links[0].length", "in [0.1, 100] m")
    _refused(pair + "separation: 1e-300\n", 13, "separation", "in [0.01, 1000] m")


def test_too_many_problems_stop_the_report() -> None:
    junk = "".join(f"junk{i}: 1\n" for i in range(5000))
    t0 = time.perf_counter()
    problems = _problems(BASE + junk)
    assert time.perf_counter() - t0 < 2.0
    assert len(problems) == L.MAX_PROBLEMS + 1
    assert problems[-1].reason == "stopped after 100 problems; fix these first"


def test_the_repos_missions_all_validate() -> None:
    paths = sorted((ROOT / "mission_configs").glob("*.yaml")) + sorted((ROOT / "missions").glob("*.yaml"))
    assert paths
    for path in paths:
        load_mission(path)


# --- the limits follow the planner ---------------------------------------------------------------


def _group_mission(k: int, n: int, sep: bool, obstacles: int, rods: int, options: str = ""):
    """A mission of one coupled group (for rods, obstacles or separation) and its counts; options:
    "tilt" (a tilt bound on every vehicle), "slope" (on every rod), "norm1" (1-norm trust region),
    "fixed" (a fixed final time)."""
    slope = ", max_slope_deg: 15" if "slope" in options else ""
    text = _fleet(k, nodes=n)
    if rods:
        text += "links:\n" + "".join(
            f"  - {{between: [v{r}, v{r + 1}], length: 3.0{slope}}}\n" for r in range(rods)
        )
    if sep:
        text += "separation: 1.0\n"
    if obstacles:
        text += _pillars(obstacles)
    if "tilt" in options:
        text = _edit(text, "max_thrust_accel: 15.0}", "max_thrust_accel: 15.0, max_tilt_deg: 35}")
    if "norm1" in options:
        text = _edit(text, f"nodes: {n}}}", f"nodes: {n}, scvx: {{trust_region_norm: '1'}}}}")
    if "fixed" in options:
        text = _edit(text, "final_time: free", "final_time: 20")
    pairs = k * (k - 1) // 2 - rods if sep else 0
    return parse_mission(text), (k, rods, pairs, obstacles, n)


CALIBRATION_GROUPS = [(1, 30, False, 0, 0), (3, 20, True, 0, 0), (3, 20, False, 2, 2), (2, 20, True, 2, 1)]


def test_subproblem_estimate_counts_match_cvxpy() -> None:
    """Calibration guard of the cvxpy reference path: the estimate's variable and parameter
    counts against cvxpy's for a few small groups (memory was measured as ~25 B x variables x
    parameters). If this fails, the planner's formulation changed: re-measure and update
    limits.cvxpy_subproblem_estimate."""
    from companion.plan.planner import build_problem, coupled_groups
    from companion.scvx.subproblem import ConvexSubproblem

    for k, n, sep, obstacles, rods in CALIBRATION_GROUPS:
        mission, counts = _group_mission(k, n, sep, obstacles, rods)
        group = max(coupled_groups(mission), key=len)
        # (with the rods' mid-interval bands: the costliest subproblem the planner may build)
        sub = ConvexSubproblem(build_problem(mission, group).with_rod_bands(), norm="inf")
        data, _, _ = sub.cvx.get_problem_data("CLARABEL")
        variables = data["A"].shape[1]
        parameters = sum(p.size for p in sub.cvx.parameters())
        v, p, _ = LIM.cvxpy_subproblem_estimate(*counts, True)
        assert 0.9 < v / variables < 1.25 and 0.9 < p / parameters < 1.25, (k, n, v, variables, p, parameters)


@pytest.mark.parametrize("options", ["", "tilt slope norm1", "tilt slope norm1 fixed"])
def test_direct_nonzeros_bound_the_built_matrix(options: str) -> None:
    """Calibration guard of the direct path (the default): its memory was measured linear in
    the constraint matrix's nonzeros (~500 B each), and the estimate counts them for the
    costliest options. The built matrix has at most that many, and with the costliest options
    (chord rows included: _pillars lie beside 20 m flights at 20-30 nodes) exactly that many but
    for a few per vehicle and group. If this fails, the planner's formulation changed:
    re-count and re-measure limits.direct_subproblem_nonzeros."""
    from companion.plan.planner import build_problem, coupled_groups
    from companion.scvx.subproblem import DirectSubproblem

    for k, n, sep, obstacles, rods in CALIBRATION_GROUPS:
        mission, counts = _group_mission(k, n, sep, obstacles, rods, options)
        group = max(coupled_groups(mission), key=len)
        problem = build_problem(mission, group).with_rod_bands()  # the costliest the planner builds
        sub = DirectSubproblem(problem, norm=mission.planner.scvx.trust_region_norm)
        bound, size = LIM.direct_subproblem_estimate(*counts)
        assert sub.nnz <= bound, (counts, options, sub.nnz, bound)
        assert size == LIM.DIRECT_FIXED_BYTES + LIM.DIRECT_BYTES_PER_NONZERO * bound
        if options == "tilt slope norm1":
            assert sub.nnz > 0.95 * bound, (counts, sub.nnz, bound)


def test_the_planners_cache_size_is_the_loaders() -> None:
    from companion.scvx import subproblem

    assert subproblem.CACHE_SIZE == LIM.PLANNER_CACHED_SUBPROBLEMS


def test_least_flight_time_is_a_lower_bound_on_the_plan(tmp_path: Path) -> None:
    from companion.plan.planner import plan_mission

    for name in ("min_time_single", "swap4"):
        mission = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
        plan = plan_mission(mission)
        assert plan.converged
        for v in mission.vehicles:
            assert L._least_flight_time(v) <= plan.trajectories[v.name].final_time + 1e-9


# --- the command line never shows a traceback ---------------------------------------------------


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def test_unreadable_files_are_exit_2_with_name_and_reason(tmp_path: Path, capsys) -> None:
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    nul = tmp_path / "nul.yaml"
    nul.write_bytes(BASE.encode() + b"x: \x00\n")
    cases = [
        (tmp_path, "is a directory"),
        (binary, "not UTF-8 text"),
        (nul, "'\\x00' (U+0000)"),
        (tmp_path / "gone.yaml", "no such file"),
    ]
    if hasattr(os, "geteuid") and os.geteuid() != 0:  # root reads anything
        locked = tmp_path / "locked.yaml"
        locked.write_text(BASE)
        locked.chmod(0)
        cases.append((locked, "permission denied"))
    for path, reason in cases:
        for command in ("validate", "plan"):
            code, out, err = _run([command, str(path)], capsys)
            assert code == 2, (path, err)
            assert err.startswith(str(path)) and reason in err, err
            _no_raw_controls(err)


def test_a_permission_error_is_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    """Also when the tests run as root (who reads anything): the loader's open() refuses."""

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    path = tmp_path / "locked.yaml"
    path.write_text(BASE)
    monkeypatch.setattr(L, "open", denied, raising=False)  # shadows the builtin in the loader
    code, out, err = _run(["validate", str(path)], capsys)
    assert code == 2 and err.strip() == f"{path}: <file>: cannot read: permission denied"


def test_an_internal_error_in_the_planner_is_one_line_and_exit_1(tmp_path: Path, capsys, monkeypatch) -> None:
    from companion.plan import planner

    def boom(*args, **kwargs):
        raise ZeroDivisionError("float division by zero\nsecond line")

    monkeypatch.setattr(planner, "plan_mission", boom)
    path = tmp_path / "m.yaml"
    path.write_text(BASE)
    monkeypatch.delenv("COMPANION_DEBUG", raising=False)
    code, out, err = _run(["plan", str(path)], capsys)
    assert code == 1
    assert err.strip().splitlines() == [
        "internal error: planning: ZeroDivisionError: float division by zero "
        "(set COMPANION_DEBUG=1 for the traceback)"
    ]
    monkeypatch.setenv("COMPANION_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):
        main(["plan", str(path)])


def test_validate_output_escapes_the_file_name(tmp_path: Path, capsys) -> None:
    path = tmp_path / "odd\x1bname.yaml"
    path.write_text(BASE)
    code, out, err = _run(["validate", str(path)], capsys)
    assert code == 0 and "odd\\x1bname.yaml: ok" in out
    _no_raw_controls(out)


def test_console_script_refuses_the_probe_missions(tmp_path: Path) -> None:
    """End to end in a subprocess, as a user runs it: exit 2, no traceback."""
    import subprocess

    path = tmp_path / "m.yaml"
    path.write_text(_edit(BASE, "nodes: 20", "nodes: 100000"))
    result = subprocess.run(
        [sys.executable, "-m", "companion.cli", "plan", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert re.match(rf"{re.escape(str(path))}:5: planner\.nodes: ", result.stderr)
