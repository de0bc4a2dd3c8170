"""Tests for companion.mission.load: the schema, its checks and its error messages."""

from __future__ import annotations

import dataclasses
import random
import re
from pathlib import Path

import pytest

from companion.mission import (
    GRAVITY,
    BoundaryState,
    Cylinder,
    GeoPoint,
    Limits,
    Link,
    Mission,
    MissionError,
    PlannerSettings,
    ScvxSettings,
    load_mission,
    parse_mission,
)
from companion.mission.errors import Problem
from companion.mission.load import SCHEMA, Record, schema_rows

# The DESIGN.md section 3 example, verbatim.
EXAMPLE = """\
name: rod_around_pillar
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}  # mission frame: NED metres from here
defaults:
  limits: {max_speed: 5.0, max_thrust_accel: 15.0}  # m/s, m/s^2 (specific thrust, must exceed g)
planner:
  final_time: free          # or seconds, e.g. 12.0
  nodes: 40
  time_guess: 12.0          # initial guess for free final time
  scvx: {trust_region: 1.0, virtual_control_weight: 1.0e4, tolerance: 1.0e-4, max_iterations: 50}
vehicles:
  - name: alpha
    start: {position: [0, -1, -3], velocity: [0, 0, 0]}
    goal:  {position: [20, -1, -3], velocity: [0, 0, 0]}
  - name: bravo
    start: {position: [0, 1, -3], velocity: [0, 0, 0]}
    goal:  {position: [20, 1, -3], velocity: [0, 0, 0]}
links:                      # rigid rods: |p_i - p_j| = length at every node
  - {between: [alpha, bravo], length: 2.0, max_slope_deg: 15}
obstacles:                  # vertical cylinders; vehicles AND rods stay clear
  - {type: cylinder, center: [10, 0], radius: 1.5, margin: 0.3}
separation: 1.0             # minimum distance between vehicles not joined by a rod
"""

MINIMAL = """\
name: hop
origin: {lat: 0, lon: 0, alt: 0}
vehicles:
  - name: solo
    start: {position: [0, 0, -2]}
    goal: {position: [5, 0, -2]}
    limits: {max_speed: 3, max_thrust_accel: 12}
"""

SRC = "m.yaml"


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _error(text: str) -> MissionError:
    with pytest.raises(MissionError) as info:
        parse_mission(text, SRC)
    return info.value


def _line(text: str, needle: str) -> int:
    """1-based number of the first line of ``text`` containing ``needle``."""
    for number, line in enumerate(text.splitlines(), 1):
        if needle in line:
            return number
    raise AssertionError(needle)


def _assert_problem(text: str, line: int | None, field: str, *fragments: str) -> MissionError:
    """The mission fails with a problem on ``line`` for ``field`` whose reason has fragments."""
    err = _error(text)
    where = SRC if line is None else f"{SRC}:{line}"
    matches = [p for p in err.problems if str(p).startswith(f"{where}: {field}: ")]
    assert matches, f"no problem '{where}: {field}:' in\n{err}"
    assert any(all(f in p.reason for f in fragments) for p in matches), str(err)
    return err


# --- valid missions ------------------------------------------------------------------------


def test_design_example_loads_with_the_right_values() -> None:
    m = parse_mission(EXAMPLE, "example.yaml")
    assert isinstance(m, Mission)
    assert m.name == "rod_around_pillar"
    assert m.source == "example.yaml"
    assert m.origin == GeoPoint(47.397742, 8.545594, 488.0)
    assert m.planner.final_time is None  # free
    assert m.planner.nodes == 40
    assert m.planner.time_guess == 12.0
    scvx = m.planner.scvx
    assert (scvx.trust_region, scvx.tolerance, scvx.max_iterations) == (1.0, 1e-4, 50)
    assert scvx.virtual_control_weight == 1.0e4  # PyYAML alone would read "1.0e4" as text
    assert scvx.trust_region_norm == "inf" and scvx.rho1 == 0.25  # defaults
    alpha, bravo = m.vehicles
    assert alpha.name == "alpha" and bravo.name == "bravo"
    assert alpha.start == BoundaryState((0.0, -1.0, -3.0), (0.0, 0.0, 0.0))
    assert bravo.goal.position == (20.0, 1.0, -3.0)
    assert alpha.limits == bravo.limits == Limits(5.0, 15.0)
    assert m.links == (Link(("alpha", "bravo"), 2.0, 15.0),)
    assert m.obstacles == (Cylinder((10.0, 0.0), 1.5, 0.3, None),)
    assert m.separation == 1.0
    assert m.vehicle("bravo") is bravo


def test_values_are_tuples_of_python_floats() -> None:
    m = parse_mission(EXAMPLE)
    assert m.source == "<string>"
    v = m.vehicles[0]
    for vec in (v.start.position, v.start.velocity, v.goal.position, m.obstacles[0].center):
        assert type(vec) is tuple
        assert all(type(c) is float for c in vec)
    assert type(m.vehicles) is tuple and type(m.links) is tuple and type(m.obstacles) is tuple
    assert type(m.links[0].between) is tuple
    assert type(m.links[0].max_slope_deg) is float and type(m.planner.nodes) is int
    hash(m)  # frozen all the way down


def test_load_mission_from_file(tmp_path: Path) -> None:
    path = tmp_path / "a.yaml"
    path.write_text(EXAMPLE, encoding="utf-8")
    m = load_mission(path)
    assert m.source == str(path)
    assert m.name == "rod_around_pillar"


def test_defaults_applied() -> None:
    m = parse_mission(MINIMAL)
    assert m.planner == PlannerSettings()
    assert m.planner.final_time is None and m.planner.time_guess is None
    assert m.planner.scvx == ScvxSettings()
    assert m.vehicles[0].start.velocity == (0.0, 0.0, 0.0)
    assert m.vehicles[0].limits == Limits(3.0, 12.0)
    assert m.links == () and m.obstacles == () and m.separation is None
    obstacle = _edit(
        MINIMAL, "vehicles:", "obstacles: [{type: cylinder, center: [50, 50], radius: 1}]\nvehicles:"
    )
    cyl = parse_mission(obstacle).obstacles[0]
    assert cyl.margin == 0.0 and cyl.z_range is None and cyl.keep_out == 1.0


def test_vehicle_limits_override_defaults_key_by_key() -> None:
    text = _edit(EXAMPLE, "  - name: bravo\n", "  - name: bravo\n    limits: {max_speed: 2.5}\n")
    m = parse_mission(text)
    assert m.vehicle("alpha").limits == Limits(5.0, 15.0)
    assert m.vehicle("bravo").limits == Limits(2.5, 15.0)


def test_auto_and_free() -> None:
    text = _edit(EXAMPLE, "virtual_control_weight: 1.0e4", "virtual_control_weight: auto")
    assert parse_mission(text).planner.scvx.virtual_control_weight is None
    fixed = parse_mission(_edit(EXAMPLE, "final_time: free", "final_time: 12"))
    assert fixed.planner.final_time == 12.0 and type(fixed.planner.final_time) is float
    _assert_problem(
        _edit(EXAMPLE, "final_time: free", "final_time: 0"),
        6,
        "planner.final_time",
        "must be in [0.01, 3600] s",
    )
    _assert_problem(
        _edit(EXAMPLE, "final_time: free", "final_time: fast"),
        6,
        "planner.final_time",
        "expected a number or 'free'",
        "'fast'",
    )
    _assert_problem(
        _edit(EXAMPLE, "virtual_control_weight: 1.0e4", "virtual_control_weight: -1"),
        9,
        "planner.scvx.virtual_control_weight",
        "must be in [1e-06, 1e+08]",
    )


@pytest.mark.parametrize("value, expected", [("1", "1"), ("2", "2"), ("'2'", "2"), ("inf", "inf")])
def test_trust_region_norm_accepts_ints_and_inf(value: str, expected: str) -> None:
    text = _edit(EXAMPLE, "max_iterations: 50", f"max_iterations: 50, trust_region_norm: {value}")
    assert parse_mission(text).planner.scvx.trust_region_norm == expected


def test_all_scvx_settings_are_read() -> None:
    text = _edit(
        EXAMPLE,
        "max_iterations: 50}",
        "max_iterations: 7, rho0: 0.1, rho1: 0.3, rho2: 0.9, shrink: 3, grow: 1.5,\n"
        "         min_trust_region: 0.01, max_trust_region: 0.01, trust_region_norm: 2}",
    )
    s = parse_mission(text).planner.scvx
    assert (s.max_iterations, s.rho0, s.rho1, s.rho2) == (7, 0.1, 0.3, 0.9)
    assert (s.shrink, s.grow, s.min_trust_region, s.max_trust_region) == (3.0, 1.5, 0.01, 0.01)
    assert s.trust_region_norm == "2"


def test_start_equal_to_goal_at_rest_is_fine() -> None:
    text = _edit(MINIMAL, "goal: {position: [5, 0, -2]}", "goal: {position: [0, 0, -2]}")
    m = parse_mission(text)
    assert m.vehicles[0].start == m.vehicles[0].goal


def test_exponent_forms_and_ints_are_numbers() -> None:
    text = _edit(MINIMAL, "max_speed: 3,", "max_speed: 3e0,")
    assert parse_mission(text).vehicles[0].limits.max_speed == 3.0


# --- single problems: line and field -------------------------------------------------------


def test_thrust_at_or_below_gravity() -> None:
    text = _edit(EXAMPLE, "  - name: bravo\n", "  - name: bravo\n    limits: {max_thrust_accel: 9.5}\n")
    err = _error(text)
    assert str(err) == (
        f"{SRC}:15: vehicles[1].limits.max_thrust_accel: 9.5 must exceed g = 9.80665 m/s^2 "
        "(specific thrust must be able to hover)"
    )
    _assert_problem(
        _edit(EXAMPLE, "max_thrust_accel: 15.0", f"max_thrust_accel: {GRAVITY}"),
        4,
        "defaults.limits.max_thrust_accel",
        "must exceed g",
    )


@pytest.mark.parametrize("value", ["0", "-1.0"])
def test_non_positive_speed_limit(value: str) -> None:
    _assert_problem(
        _edit(EXAMPLE, "max_speed: 5.0", f"max_speed: {value}"),
        4,
        "defaults.limits.max_speed",
        "must be in [0.01, 100] m/s",
    )


def test_missing_limits_name_the_vehicle_field() -> None:
    text = _edit(EXAMPLE, "  limits: {max_speed: 5.0, max_thrust_accel: 15.0}", "  limits: {max_speed: 5.0}")
    text = _edit(text, "  - name: bravo\n", "  - name: bravo\n    limits: {max_thrust_accel: 12}\n")
    err = _assert_problem(text, 11, "vehicles[0].limits.max_thrust_accel", "not set")
    assert len(err.problems) == 1  # bravo sets its own
    no_defaults = MINIMAL.replace("    limits: {max_speed: 3, max_thrust_accel: 12}\n", "")
    err = _error(no_defaults)
    assert {p.field for p in err.problems} == {
        "vehicles[0].limits.max_speed",
        "vehicles[0].limits.max_thrust_accel",
    }


def test_unknown_keys_suggest_the_closest() -> None:
    text = _edit(EXAMPLE, "nodes: 40", "nods: 40")
    _assert_problem(text, 7, "planner.nods", "unknown key 'nods'", "did you mean 'nodes'?")
    text = _edit(EXAMPLE, "goal:  {position: [20, 1, -3]", "goal:  {positon: [20, 1, -3]")
    _assert_problem(text, 16, "vehicles[1].goal.positon", "did you mean 'position'?")
    _assert_problem(
        _edit(EXAMPLE, "separation:", "colour: red\nseparation:"),
        21,
        "colour",
        "unknown key 'colour'",
        "known keys: name, origin",
    )


def test_duplicate_key() -> None:
    _assert_problem(
        _edit(EXAMPLE, "  nodes: 40\n", "  nodes: 40\n  nodes: 30\n"),
        8,
        "planner.nodes",
        "duplicate key",
        "line 7",
    )


@pytest.mark.parametrize(
    "old, new, line, field, fragment",
    [
        ("length: 2.0", "length: true", 18, "links[0].length", "got the boolean true"),
        ("length: 2.0", "length: yes", 18, "links[0].length", "the string 'yes' (a YAML 1.1 boolean"),
        ("length: 2.0", "length: '2.0'", 18, "links[0].length", "got the string '2.0'"),
        ("nodes: 40", "nodes: 40.0", 7, "planner.nodes", "expected an integer"),
        ("nodes: 40", "nodes: many", 7, "planner.nodes", "expected an integer"),
        ("name: alpha", "name: 7", 11, "vehicles[0].name", "expected a string, got the number 7"),
        (
            "position: [0, -1, -3], velocity: [0, 0, 0]}",
            "position: [0, -1], velocity: [0, 0, 0]}",
            12,
            "vehicles[0].start.position",
            "expected 3 values",
        ),
        (
            "velocity: [0, 0, 0]}\n    goal:  {position: [20, -1",
            "velocity: [0, zero, 0]}\n    goal:  {position: [20, -1",
            12,
            "vehicles[0].start.velocity[1]",
            "expected a number",
        ),
        (
            "start: {position: [0, 1, -3], velocity: [0, 0, 0]}",
            "start: [0, 1, -3]",
            15,
            "vehicles[1].start",
            "expected a mapping",
        ),
        ("center: [10, 0]", "center: 10", 20, "obstacles[0].center", "expected a list"),
        ("links:                      #", "links: {a: 1}\nx:    #", 17, "links", "expected a list"),
        ("type: cylinder", "type: box", 20, "obstacles[0].type", "must be one of cylinder"),
        (
            "max_iterations: 50",
            "max_iterations: 50, trust_region_norm: 3",
            9,
            "planner.scvx.trust_region_norm",
            "must be one of 1, 2, inf",
        ),
        ("name: rod_around_pillar", "name: [a]", 1, "name", "expected a string"),
        ("name: rod_around_pillar", "name: ''", 1, "name", "must not be empty"),
        ("name: bravo", "name: 'bra vo'", 14, "vehicles[1].name", "not a valid name"),
        ("nodes: 40", "nodes: 2", 7, "planner.nodes", "2 must be in [3, 400]"),
        ("max_iterations: 50", "max_iterations: 0", 9, "planner.scvx.max_iterations", "in [1, 200]"),
        ("nodes: 40", "nodes:", 7, "planner.nodes", "empty value"),
        ("nodes: 40", "nodes: !!int abc", 7, "planner.nodes", "cannot read 'abc'"),
        ("lat: 47.397742", "lat: 91", 2, "origin.lat", "in [-90, 90]"),
        ("lon: 8.545594", "lon: -180.5", 2, "origin.lon", "in [-180, 180]"),
        ("radius: 1.5", "radius: 0", 20, "obstacles[0].radius", "in [0.01, 10000] m"),
        ("margin: 0.3", "margin: -0.1", 20, "obstacles[0].margin", "in [0, 10000] m"),
        ("max_slope_deg: 15", "max_slope_deg: 0", 18, "links[0].max_slope_deg", "in (0, 90]"),
        ("max_slope_deg: 15", "max_slope_deg: 91", 18, "links[0].max_slope_deg", "in (0, 90]"),
        ("separation: 1.0", "separation: -1", 21, "separation", "in [0.01, 1000] m"),
        (
            "margin: 0.3}",
            "margin: 0.3, z_range: [-1, -5]}",
            20,
            "obstacles[0].z_range",
            "first value must be below the second",
        ),
        (
            "  limits: {max_speed",
            "  limits: [1, 2]\n  x: {max_speed",
            4,
            "defaults.limits",
            "expected a mapping",
        ),
    ],
)
def test_wrong_types_and_bounds(old: str, new: str, line: int, field: str, fragment: str) -> None:
    _assert_problem(_edit(EXAMPLE, old, new), line, field, fragment)


@pytest.mark.parametrize("value", [".nan", ".NaN", ".inf", "-.inf", "1e999"])
def test_nan_and_inf_rejected(value: str) -> None:
    err = _assert_problem(_edit(EXAMPLE, "time_guess: 12.0", f"time_guess: {value}"), 8, "planner.time_guess")
    assert re.search(r"NaN|not finite", str(err))


def test_required_fields_missing() -> None:
    text = _edit(
        EXAMPLE, "origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}", "origin: {lat: 47.4, lon: 8.5}"
    )
    _assert_problem(text, 2, "origin.alt", "required field is missing")
    text = _edit(EXAMPLE, "    goal:  {position: [20, -1, -3], velocity: [0, 0, 0]}\n", "")
    _assert_problem(text, 11, "vehicles[0].goal", "required field is missing")
    _assert_problem("name: x\norigin: {lat: 0, lon: 0, alt: 0}\n", 1, "vehicles", "required")
    _assert_problem(
        "name: x\norigin: {lat: 0, lon: 0, alt: 0}\nvehicles: []\n", 3, "vehicles", "must not be empty"
    )


def test_rho_ordering_and_trust_region_bounds() -> None:
    text = _edit(EXAMPLE, "max_iterations: 50", "max_iterations: 50, rho1: 0.8")
    _assert_problem(text, 9, "planner.scvx.rho1", "rho1 = 0.8 must be < rho2 = 0.7")
    text = _edit(EXAMPLE, "max_iterations: 50", "max_iterations: 50, rho0: 1.0")
    _assert_problem(text, 9, "planner.scvx.rho0", "in [0, 1)")
    text = _edit(EXAMPLE, "max_iterations: 50", "max_iterations: 50, min_trust_region: 20")
    # Blamed on the key written in the file, not on the defaulted max_trust_region.
    _assert_problem(text, 9, "planner.scvx.min_trust_region", "must be >= min_trust_region = 20")
    text = _edit(EXAMPLE, "max_iterations: 50", "max_iterations: 50, shrink: 1")
    _assert_problem(text, 9, "planner.scvx.shrink", "in (1, 100]")


def test_boundary_speed_over_max_speed() -> None:
    text = _edit(
        EXAMPLE,
        "goal:  {position: [20, 1, -3], velocity: [0, 0, 0]}",
        "goal:  {position: [20, 1, -3], velocity: [4, 4, 0]}",
    )
    _assert_problem(text, 16, "vehicles[1].goal.velocity", "5.65685 m/s exceeds max_speed = 5.0")


def test_rod_length_mismatch_says_which_end_and_distance() -> None:
    text = _edit(EXAMPLE, "goal:  {position: [20, 1, -3]", "goal:  {position: [20, 1.5, -3]")
    err = _assert_problem(text, 18, "links[0].length", "at goal", "2.5 m apart", "rod length 2.0")
    assert len(err.problems) == 1
    text = _edit(EXAMPLE, "start: {position: [0, 1, -3]", "start: {position: [0, 1.001, -3]")
    parse_mission(text)  # 1 mm on 2 m: within tolerance 1e-3 * L + 1e-6


def test_rod_slope_at_start_and_goal() -> None:
    # alpha 0.5 m above bravo at start: sin(slope) = 0.25 -> 14.5 deg; 0.6 m -> 17.5 deg.
    ok = _edit(EXAMPLE, "start: {position: [0, 1, -3]", "start: {position: [0, 0.9364917, -2.5]")
    parse_mission(ok)
    bad = _edit(EXAMPLE, "start: {position: [0, 1, -3]", "start: {position: [0, 0.9, -2.4]")
    _assert_problem(bad, 18, "links[0].max_slope_deg", "at start", "more than max_slope_deg = 15")


def test_link_problems() -> None:
    both = _edit(EXAMPLE, "between: [alpha, bravo]", "between: [alpha, alpha]")
    _assert_problem(both, 18, "links[0].between", "two different vehicles")
    unknown = _edit(EXAMPLE, "between: [alpha, bravo]", "between: [alpha, charlie]")
    _assert_problem(unknown, 18, "links[0].between[1]", "unknown vehicle 'charlie'")
    dup = _edit(EXAMPLE, "obstacles:", "  - {between: [bravo, alpha], length: 2.0}\nobstacles:")
    _assert_problem(dup, 19, "links[1].between", "duplicate link", "links[0]")


def test_duplicate_vehicle_names() -> None:
    text = _edit(EXAMPLE, "name: bravo", "name: alpha")
    _assert_problem(text, 14, "vehicles[1].name", "duplicate vehicle name 'alpha'", "line 11")


def test_start_inside_an_obstacle_is_bad_input_but_a_goal_inside_is_left_to_the_planner() -> None:
    text = _edit(EXAMPLE, "start: {position: [0, -1, -3]", "start: {position: [10.5, -1, -3]")
    text = _edit(text, "start: {position: [0, 1, -3]", "start: {position: [10.5, 1, -3]")
    _assert_problem(
        text, 12, "vehicles[0].start.position", "inside the keep-out of obstacles[0]", "radius + margin = 1.8"
    )
    # An unreachable goal is a well-formed mission that the planner reports infeasible (exit 1).
    goal_inside = _edit(EXAMPLE, "goal:  {position: [20, -1, -3]", "goal:  {position: [10.5, -1, -3]")
    goal_inside = _edit(goal_inside, "goal:  {position: [20, 1, -3]", "goal:  {position: [10.5, 1, -3]")
    assert parse_mission(goal_inside).vehicles[0].goal.position == (10.5, -1.0, -3.0)
    # 1.7 m from the axis: inside radius + margin although outside the radius.
    text = _edit(
        MINIMAL,
        "vehicles:",
        "obstacles: [{type: cylinder, center: [0, 1.7], radius: 1.5, margin: 0.3}]\nvehicles:",
    )
    _assert_problem(text, 6, "vehicles[0].start.position", "1.7 m from its axis")


def test_obstacle_z_range() -> None:
    # The vehicles fly at z = -3 (3 m up); a pillar from the ground to 2 m up is below them.
    low = _edit(EXAMPLE, "margin: 0.3}", "margin: 0.3, z_range: [-2, 0]}")
    low = _edit(low, "goal:  {position: [20, -1, -3]", "goal:  {position: [10, -1, -3]")
    low = _edit(low, "goal:  {position: [20, 1, -3]", "goal:  {position: [10, 1, -3]")
    m = parse_mission(low)  # goals above the pillar: neither vehicles nor the rod are inside
    assert m.obstacles[0].z_range == (-2.0, 0.0)
    low = _edit(low, "start: {position: [0, -1, -3]", "start: {position: [10, -1, -3]")
    low = _edit(low, "start: {position: [0, 1, -3]", "start: {position: [10, 1, -3]")
    assert parse_mission(low).vehicles[0].start.position == (10.0, -1.0, -3.0)  # starts above it
    tall = low.replace("z_range: [-2, 0]", "z_range: [-5, 0]")
    err = _error(tall)
    assert {p.field for p in err.problems} == {"vehicles[0].start.position", "vehicles[1].start.position"}


def test_rod_through_an_obstacle() -> None:
    # Both ends 3 m either side of the pillar's axis: the ends are clear, the rod is not.
    text = EXAMPLE.replace("length: 2.0", "length: 6.0")
    text = text.replace("[0, -1, -3]", "[0, -3, -3]").replace("[0, 1, -3]", "[0, 3, -3]")
    text = text.replace("[0, -3, -3]", "[10, -3, -3]").replace("[0, 3, -3]", "[10, 3, -3]")
    text = text.replace("[20, -1, -3]", "[20, -3, -3]").replace("[20, 1, -3]", "[20, 3, -3]")
    err = _assert_problem(text, 18, "links[0]", "at start", "passes 0 m from the axis of obstacles[0]")
    assert len(err.problems) == 1
    # A rod sloping over a short pillar: only the part within z_range counts, exactly.
    sloped = EXAMPLE.replace("max_slope_deg: 15", "max_slope_deg: 90")
    sloped = sloped.replace("length: 2.0", "length: 8.485281")  # 6 * sqrt(2)
    sloped = sloped.replace("[0, -1, -3]", "[10, -3, 0]").replace("[0, 1, -3]", "[10, 3, -6]")
    sloped = sloped.replace("[20, -1, -3]", "[20, -3, 0]").replace("[20, 1, -3]", "[20, 3, -6]")
    # Within z in [-2, 0] the start rod spans east -3..-1 m: its nearest point is 1 m < 1.8 m.
    short = sloped.replace("margin: 0.3}", "margin: 0.3, z_range: [-2.0, 0.0]}")
    _assert_problem(short, 18, "links[0]", "at start", "passes 1 m from the axis")
    # Within z in [-0.5, 0] it spans east -3..-2.5 m: clear, though the whole rod crosses the axis.
    parse_mission(sloped.replace("margin: 0.3}", "margin: 0.3, z_range: [-0.5, 0.0]}"))
    _assert_problem(sloped, 18, "links[0]", "at start", "passes 0 m from the axis")


def test_separation() -> None:
    two = _edit(
        MINIMAL,
        "    limits: {max_speed: 3, max_thrust_accel: 12}\n",
        "    limits: {max_speed: 3, max_thrust_accel: 12}\n"
        "  - name: duo\n    start: {position: [0, 0.8, -2]}\n    goal: {position: [5, 3, -2]}\n"
        "    limits: {max_speed: 3, max_thrust_accel: 12}\n",
    )
    parse_mission(two)  # no separation given
    err = _assert_problem(
        two + "separation: 1.0\n", 9, "vehicles[1].start.position", "0.8 m from 'solo'", "separation = 1.0"
    )
    assert len(err.problems) == 1  # goals are 3 m apart
    # Vehicles joined by a rod are exempt.
    linked = two + "separation: 1.0\nlinks: [{between: [solo, duo], length: 0.8}]\n"
    with pytest.raises(MissionError) as info:  # only because the goal ends disagree with the rod
        parse_mission(linked, SRC)
    assert [p.field for p in info.value.problems] == ["links[0].length"]


# --- documents and files -------------------------------------------------------------------


@pytest.mark.parametrize("text", ["", "\n\n", "# just a comment\n"])
def test_empty_file(text: str) -> None:
    err = _assert_problem(text, None, "<document>", "empty")
    assert str(err) == f"{SRC}: <document>: the file is empty: a mission needs name, origin and vehicles"


def test_yaml_syntax_error_reports_its_line() -> None:
    text = _edit(EXAMPLE, "  nodes: 40\n", "  nodes: [40\n")
    _assert_problem(text, 8, "<document>", "YAML syntax error", "line 7")
    _assert_problem("name: x\n  bad: indent\n", 2, "<document>", "YAML syntax error")
    _assert_problem("a: 1\n---\nb: 2\n", 2, "<document>", "single document")


@pytest.mark.parametrize("text", ["- a\n- b\n", "just text\n", "42\n"])
def test_top_level_not_a_mapping(text: str) -> None:
    _assert_problem(text, 1, "<document>", "must be a mapping")


def test_file_problems(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(MissionError) as info:
        load_mission(missing)
    assert str(info.value) == f"{missing}: <file>: no such file"
    assert info.value.problems[0].line is None
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path)  # a directory
    binary = tmp_path / "b.yaml"
    binary.write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(MissionError, match="not UTF-8"):
        load_mission(binary)


def test_merge_keys_are_refused_not_silently_ignored() -> None:
    text = _edit(EXAMPLE, "defaults:\n  limits: {", "defaults:\n  limits: &lim {")
    text = _edit(text, "  - name: bravo\n", "  - name: bravo\n    limits: {<<: *lim}\n")
    _assert_problem(text, 15, "vehicles[1].limits.<<", "merge keys")


# --- many problems at once -----------------------------------------------------------------


def test_all_problems_collected_in_one_pass_sorted_by_line() -> None:
    text = EXAMPLE
    text = _edit(text, "lat: 47.397742", "lat: 147.4")  # line 2
    text = _edit(text, "nodes: 40", "nodez: 40")  # line 7
    text = _edit(text, "name: bravo", "name: alpha")  # line 14
    text = _edit(
        text,
        "goal:  {position: [20, -1, -3], velocity: [0, 0, 0]}",
        "goal:  {position: [20, -1, -3], velocity: [9, 0, 0]}",
    )  # line 13
    text = _edit(text, "radius: 1.5", "radius: -1.5")  # line 20
    text = _edit(text, "separation: 1.0", "separation: .nan")  # line 21
    err = _error(text)
    lines = [p.line for p in err.problems]
    assert lines == sorted(lines)
    fields = [p.field for p in err.problems]
    for expected in (
        "origin.lat",
        "planner.nodez",
        "vehicles[0].goal.velocity",
        "vehicles[1].name",
        "obstacles[0].radius",
        "separation",
    ):
        assert expected in fields, str(err)
    assert len(str(err).splitlines()) == len(err.problems)
    for line in str(err).splitlines():
        assert re.match(r"m\.yaml:\d+: \S+: .+", line), line


def test_one_mistake_is_reported_once() -> None:
    # A broken default limit is not repeated as "not set" for every vehicle using it.
    err = _error(_edit(EXAMPLE, "max_speed: 5.0", "max_speed: fast"))
    assert [p.field for p in err.problems] == ["defaults.limits.max_speed"]


def test_problem_format() -> None:
    assert str(Problem("a.yaml", 12, "x.y", "bad")) == "a.yaml:12: x.y: bad"
    assert str(Problem("a.yaml", None, "<file>", "gone")) == "a.yaml: <file>: gone"
    err = MissionError([Problem("a", 1, "f", "r1"), Problem("a", 2, "g", "r2")])
    assert str(err) == "a:1: f: r1\na:2: g: r2"
    assert isinstance(err, Exception)


def test_malformed_input_never_raises_anything_but_mission_error() -> None:
    """Randomly damaged versions of the example: MissionError or a Mission, nothing else."""
    rng = random.Random(1234)
    junk = [
        "",
        ":",
        "- ",
        "[",
        "]",
        "{",
        "}",
        ",",
        "&a ",
        "*a",
        "!!int ",
        "~",
        "'",
        "\t",
        "\n",
        "? ",
        "<<: ",
        ".nan",
        "true",
        "-1",
        "1e999",
        "|",
    ]
    for _ in range(120):
        chars = list(EXAMPLE)
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(chars))
            if rng.random() < 0.5:
                del chars[i : i + rng.randint(1, 8)]
            else:
                chars.insert(i, rng.choice(junk))
        try:
            parse_mission("".join(chars), SRC)
        except MissionError as err:
            assert err.problems
            for p in err.problems:
                assert p.line is None or p.line >= 1


def test_deep_nesting_is_an_error_not_a_crash() -> None:
    # Deep enough for PyYAML's recursive composer to hit the recursion limit (~250 levels).
    err = _error("name: " + "[" * 600 + "]" * 600 + "\n")
    assert err.problems[0].field in ("<document>", "name")


# --- the schema is the one place -------------------------------------------------------------


def test_schema_defaults_agree_with_the_model() -> None:
    def check(record: Record, model: type) -> None:
        model_defaults = {
            f.name: f.default for f in dataclasses.fields(model) if f.default is not dataclasses.MISSING
        }
        for f in record.fields:
            if f.name in model_defaults and not f.required:
                assert f.default == model_defaults[f.name], f.name

    load = pytest.importorskip("companion.mission.load")
    check(load.SCVX, ScvxSettings)
    check(load.PLANNER, PlannerSettings)
    check(load.OBSTACLE, Cylinder)
    check(load.BOUNDARY, BoundaryState)
    check(load.LINK, Link)


def test_docs_cover_every_schema_field() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "mission_format.md").read_text("utf-8")
    rows = list(schema_rows(SCHEMA))
    assert len(rows) > 30
    missing = [row.path for row in rows if f"`{row.path}`" not in doc]
    assert not missing, f"docs/mission_format.md does not document: {missing}"
