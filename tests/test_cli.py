"""The console script: exit codes, messages, plan JSON and plots."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import main
from companion.constants import GRAVITY
from tests.helpers import HOP_MISSION

GOOD = HOP_MISSION


def _write(tmp_path: Path, text: str, name: str = "m.yaml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_validate_ok(tmp_path, capsys):
    assert main(["validate", _write(tmp_path, GOOD)]) == 0
    assert "ok" in capsys.readouterr().out


BAD = {
    "thrust_at_or_below_g": (
        GOOD.replace("max_thrust_accel: 15.0", "max_thrust_accel: 9.8"),
        4,
        "defaults.limits.max_thrust_accel",
    ),
    "too_few_nodes": (GOOD.replace("nodes: 20", "nodes: 2"), 5, "planner.nodes"),
    "negative_limit": (GOOD.replace("max_speed: 5.0", "max_speed: -1"), 4, "defaults.limits.max_speed"),
    "nan_limit": (GOOD.replace("max_speed: 5.0", "max_speed: .nan"), 4, "defaults.limits.max_speed"),
    "boundary_velocity_above_max": (
        GOOD.replace("velocity: [0, 0, 0]}\n    goal", "velocity: [6, 0, 0]}\n    goal"),
        8,
        "vehicles[0].start.velocity",
    ),
    "unknown_key": (GOOD.replace("nodes: 20", "nodes: 20, nodez: 3"), 5, "planner.nodez"),
}


@pytest.mark.parametrize("case", list(BAD))
@pytest.mark.parametrize("command", ["validate", "plan"])
def test_bad_input_is_one_clear_line_and_exit_2(tmp_path, capsys, case, command):
    text, line, field = BAD[case]
    path = _write(tmp_path, text)
    assert main([command, path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{path}:{line}: {field}: "), err


def test_missing_file_is_exit_2(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err


def test_plan_json_follows_the_design_schema(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", _write(tmp_path, GOOD), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "iter   1" in err and "feasible=True" in err  # progress per iteration on stderr
    plan = json.loads(out.read_text())
    assert {"mission", "final_time", "converged", "feasible", "scvx", "vehicles"} <= set(plan)
    assert plan["converged"] is True and plan["feasible"] is True
    assert {"iterations", "plan_time_s", "history"} <= set(plan["scvx"])
    for row in plan["scvx"]["history"]:
        assert {"iteration", "cost", "virtual_control", "trust_region", "accepted", "rho"} <= set(row)
    alpha = plan["vehicles"]["alpha"]
    assert len(alpha["t"]) == 20 and alpha["t"][-1] == pytest.approx(plan["final_time"])
    for key in ("position", "velocity", "thrust_accel", "accel_setpoint"):
        assert len(alpha[key]) == 20 and all(len(row) == 3 for row in alpha[key])
    # accel_setpoint is the kinematic acceleration a + g (NED, g down = +z)
    for a, acc in zip(alpha["thrust_accel"], alpha["accel_setpoint"]):
        assert acc[2] == pytest.approx(a[2] + GRAVITY) and acc[0] == pytest.approx(a[0])


def test_zero_time_mission_plans_cleanly(tmp_path):
    text = GOOD.replace("goal:  {position: [8, 3, -4]", "goal:  {position: [0, 0, -2]")
    out = tmp_path / "plan.json"
    assert main(["plan", _write(tmp_path, text), "--out", str(out), "--quiet"]) == 0
    plan = json.loads(out.read_text())
    assert plan["final_time"] == 0.0 and plan["feasible"] is True
    assert plan["vehicles"]["alpha"]["accel_setpoint"][0] == [0.0, 0.0, 0.0]


def test_no_convergence_is_exit_1_with_the_reason(tmp_path, capsys):
    # (arriving at speed: from rest to rest SCvx starts at the exact optimum and needs one solve)
    text = GOOD.replace("nodes: 20}", "nodes: 20, scvx: {max_iterations: 2}}").replace(
        "goal:  {position: [8, 3, -4], velocity: [0, 0, 0]}",
        "goal:  {position: [8, 3, -4], velocity: [2, 0, 0]}",
    )
    assert text.count("velocity: [2, 0, 0]") == 1
    out = tmp_path / "plan.json"
    assert main(["plan", _write(tmp_path, text), "--out", str(out)]) == 1
    assert "no convergence in 2 iterations" in capsys.readouterr().err
    plan = json.loads(out.read_text())
    assert plan["converged"] is False and plan["feasible"] is False


def test_plots_are_written(tmp_path):
    plots = tmp_path / "plots"
    assert (
        main(
            [
                "plan",
                _write(tmp_path, GOOD),
                "--out",
                str(tmp_path / "p.json"),
                "--plots",
                str(plots),
                "--quiet",
            ]
        )
        == 0
    )
    names = {p.name for p in plots.glob("*.png")}
    assert {
        "trajectory_xy.png",
        "trajectory_3d.png",
        "norms.png",
        "iterations.png",
        "fixed_final_times.png",
    } <= names
    assert all((plots / n).stat().st_size > 10_000 for n in names)


def test_console_script_runs(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "companion.cli", "validate", _write(tmp_path, GOOD)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "companion.cli", "bogus"], capture_output=True, text=True, timeout=120
    )
    assert bad.returncode == 2


def test_impossible_mission_is_exit_1_naming_the_violated_constraint(tmp_path, capsys):
    text = (
        GOOD.replace("goal:  {position: [8, 3, -4]", "goal:  {position: [8, 3.2, -4]")
        + "obstacles:\n  - {type: cylinder, center: [8, 3], radius: 1.0, margin: 0.2}\n"
    )
    out = tmp_path / "plan.json"
    assert main(["plan", _write(tmp_path, text), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "plan failed: alpha enters obstacle 0 keep-out" in err
    plan = json.loads(out.read_text())
    assert plan["feasible"] is False and plan["verification"]["margins"]["obstacle_clearance_nodes_m"] < 0
