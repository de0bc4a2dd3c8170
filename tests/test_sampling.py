"""VehicleTrajectory sampling: position_at (the dense checks' hot path) is sample().position."""

from __future__ import annotations

import numpy as np

from companion.mission import load_mission
from companion.plan.planner import plan_mission
from companion.plan.trajectory import VehicleTrajectory
from tests.helpers import MISSION_CONFIGS


def test_position_at_is_sample_position_to_the_bit() -> None:
    plan = plan_mission(load_mission(MISSION_CONFIGS / "rod_around_pillar.yaml"))
    rng = np.random.default_rng(3)
    for tr in plan.trajectories.values():
        times = np.concatenate(
            [rng.uniform(-1.0, tr.final_time + 1.0, 500), tr.t, [0.0, tr.final_time, -5.0, 1e3]]
        )
        np.testing.assert_array_equal(tr.position_at(times), tr.sample(times).position)
        np.testing.assert_array_equal(tr.position_at(1.234), tr.sample(1.234).position)


def test_position_at_a_zero_duration_plan_holds_the_start() -> None:
    p = np.array([[1.0, 2.0, -3.0], [1.0, 2.0, -3.0]])
    tr = VehicleTrajectory("v", np.zeros(2), p, np.zeros((2, 3)), np.zeros((2, 3)))
    np.testing.assert_array_equal(tr.position_at([0.0, 1.0, -1.0]), np.tile(p[0], (3, 1)))
    np.testing.assert_array_equal(tr.position_at([0.0, 1.0]), tr.sample([0.0, 1.0]).position)


def test_position_at_two_and_three_node_plans_is_sample_position() -> None:
    """The fewest nodes: one interval (no interior node time to search) and two."""
    rng = np.random.default_rng(5)
    for n in (2, 3):
        t = np.cumsum(np.r_[0.0, rng.uniform(0.5, 1.5, n - 1)])
        tr = VehicleTrajectory(
            "v", t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
        )
        times = np.concatenate([rng.uniform(-1.0, t[-1] + 1.0, 50), t])
        np.testing.assert_array_equal(tr.position_at(times), tr.sample(times).position)
