"""Setpoint sources besides the plan (Hold, the min-jerk StraightMove) and the fault monitors."""

from __future__ import annotations

import numpy as np
import pytest

from companion.daemon.monitors import (
    ORIGIN_TOLERANCE_DEG,
    ORIGIN_TOLERANCE_M,
    link_lost,
    mode_changed,
    origin_moved,
    tracking_distance,
    tracking_error,
)
from companion.daemon.moves import MIN_JERK_PEAK_ACCEL, MIN_JERK_PEAK_SPEED, Hold, StraightMove
from companion.mission.model import GeoPoint

START = np.array([1.25, -3.5, -2.0])
END = np.array([13.25, 12.5, -8.0])  # 12, 16, -6 away: distance sqrt(144 + 256 + 36)


# ----------------------------------------------------------------------------- Hold


def test_hold_gives_the_point_and_zero_motion_at_any_time():
    hold = Hold(np.array([1.0, 2.0, -3.0]))
    for t in (-5.0, 0.0, 0.02, 1e6):
        p, v, a = hold.at(t)
        np.testing.assert_array_equal(p, [1.0, 2.0, -3.0])
        np.testing.assert_array_equal(v, np.zeros(3))
        np.testing.assert_array_equal(a, np.zeros(3))


def test_hold_returns_a_copy():
    hold = Hold(np.array([1.0, 2.0, -3.0]))
    p, _, _ = hold.at(0.0)
    p[0] = 99.0
    np.testing.assert_array_equal(hold.at(0.0)[0], [1.0, 2.0, -3.0])


# ----------------------------------------------------------------------------- StraightMove


def test_min_jerk_constants():
    assert MIN_JERK_PEAK_SPEED == 1.875
    assert MIN_JERK_PEAK_ACCEL == pytest.approx(10 / np.sqrt(3), rel=1e-4)


def test_ends_are_exact_with_zero_velocity_and_acceleration():
    move = StraightMove(START, END, 4.0)
    p0, v0, a0 = move.at(0.0)
    np.testing.assert_array_equal(p0, START)
    np.testing.assert_array_equal(v0, np.zeros(3))
    np.testing.assert_array_equal(a0, np.zeros(3))
    p1, v1, a1 = move.at(4.0)
    np.testing.assert_allclose(p1, END, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(v1, np.zeros(3))
    np.testing.assert_array_equal(a1, np.zeros(3))


def test_holds_before_and_after():
    move = StraightMove(START, END, 4.0)
    for t in (-1.0, -1e-9):
        p, v, a = move.at(t)
        np.testing.assert_array_equal(p, START)
        assert not v.any() and not a.any()
    for t in (4.0 + 1e-9, 5.0, 1e4):
        p, v, a = move.at(t)
        np.testing.assert_allclose(p, END, rtol=0, atol=1e-12)
        assert not v.any() and not a.any()


def test_motion_is_along_the_line_and_monotone():
    move = StraightMove(START, END, 3.0)
    u = (END - START) / np.linalg.norm(END - START)
    last = -1.0
    for t in np.linspace(0.0, 3.0, 61):
        p, v, a = move.at(t)
        rel = p - START
        along = float(rel @ u)
        np.testing.assert_allclose(rel, along * u, rtol=0, atol=1e-12)  # on the segment
        np.testing.assert_allclose(np.cross(v, u), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.cross(a, u), 0.0, atol=1e-12)
        assert along >= last - 1e-12
        last = along


def test_midway_is_half_way_at_peak_speed_and_zero_acceleration():
    T = 2.5
    move = StraightMove(START, END, T)
    d = float(np.linalg.norm(END - START))
    p, v, a = move.at(T / 2)
    np.testing.assert_allclose(p, 0.5 * (START + END), rtol=0, atol=1e-12)
    assert np.linalg.norm(v) == pytest.approx(1.875 * d / T, rel=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)


def test_velocity_and_acceleration_are_the_derivatives():
    move = StraightMove(START, END, 2.0)
    h = 1e-6
    for t in (0.1, 0.5, 0.9, 1.3, 1.77):
        pm, vm, _ = move.at(t - h)
        p, v, a = move.at(t)
        pp, vp, _ = move.at(t + h)
        np.testing.assert_allclose(v, (pp - pm) / (2 * h), rtol=0, atol=1e-6)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), rtol=0, atol=1e-6)


def test_peak_speed_and_acceleration_over_the_move():
    T = 3.0
    move = StraightMove(START, END, T)
    d = float(np.linalg.norm(END - START))
    ts = np.linspace(0.0, T, 3001)
    speeds = np.array([np.linalg.norm(move.at(t)[1]) for t in ts])
    accels = np.array([np.linalg.norm(move.at(t)[2]) for t in ts])
    assert speeds.max() == pytest.approx(1.875 * d / T, rel=1e-6)
    assert ts[speeds.argmax()] == pytest.approx(T / 2, abs=1e-9)
    assert accels.max() == pytest.approx(MIN_JERK_PEAK_ACCEL * d / T**2, rel=1e-4)


@pytest.mark.parametrize("peak", [0.5, 1.0, 2.0, 3.7])
def test_with_peak_speed_flies_at_the_requested_peak(peak):
    move = StraightMove.with_peak_speed(START, END, peak)
    d = float(np.linalg.norm(END - START))
    assert move.duration == pytest.approx(1.875 * d / peak, rel=1e-12)
    _, v, _ = move.at(move.duration / 2)
    assert np.linalg.norm(v) == pytest.approx(peak, rel=1e-12)
    np.testing.assert_allclose(move.at(move.duration)[0], END, rtol=0, atol=1e-12)


def test_with_peak_speed_respects_the_minimum_duration():
    start, end = [0.0, 0.0, -2.0], [0.3, 0.4, -2.0]  # 0.5 m
    move = StraightMove.with_peak_speed(start, end, peak_speed=5.0, min_duration=1.0)
    assert move.duration == 1.0  # 1.875 * 0.5 / 5 = 0.1875 s would be too abrupt
    _, v, _ = move.at(0.5)
    assert np.linalg.norm(v) == pytest.approx(1.875 * 0.5 / 1.0, rel=1e-12)  # slower than asked
    assert StraightMove.with_peak_speed(start, end, 5.0, min_duration=0.1).duration == pytest.approx(0.1875)


def test_with_peak_speed_zero_distance_holds():
    move = StraightMove.with_peak_speed([1.0, 2.0, -3.0], [1.0, 2.0, -3.0], 2.0, min_duration=1.5)
    assert move.duration == 1.5
    for t in (0.0, 0.7, 1.5, 3.0):
        p, v, a = move.at(t)
        np.testing.assert_array_equal(p, [1.0, 2.0, -3.0])
        assert not v.any() and not a.any()


# ----------------------------------------------------------------------------- monitors


def test_link_lost_threshold():
    assert link_lost(10.0, 9.6, 0.5) is None
    assert link_lost(10.0, 9.5, 0.5) is None  # exactly the timeout: not yet
    reason = link_lost(10.0, 9.49, 0.5)
    assert reason == "link lost: no message for 0.51 s (limit 0.5 s)"
    assert link_lost(100.0, 0.0, 0.5).startswith("link lost: no message for 100.00 s")
    assert link_lost(10.0, 10.2, 0.5) is None  # a message stamped after `now` (clock race)


def test_mode_changed_compares_the_numbers_not_the_names():
    assert mode_changed("OFFBOARD", "OFFBOARD", 6 << 16, 6 << 16) is None
    reason = mode_changed("POSCTL", "OFFBOARD", 3 << 16, 6 << 16)
    assert reason == "mode changed to POSCTL (expected OFFBOARD): pilot or autopilot took over"
    assert mode_changed("X", "X", 4, 5) is not None
    assert mode_changed("GUIDED", "BRAKE", 4, 4) is None


def test_tracking_error_threshold():
    sp = np.array([10.0, -5.0, -3.0])
    assert tracking_error(None, sp, 2.0) is None  # no position yet: no verdict
    assert tracking_error(sp.copy(), sp, 2.0) is None
    assert tracking_error(sp + [1.2, 1.6, 0.0], sp, 2.0) is None  # exactly 2.0 m
    assert tracking_error(sp + [0.0, 0.0, 1.999], sp, 2.0) is None
    reason = tracking_error(sp + [0.0, 2.001, 0.0], sp, 2.0)
    assert reason == "tracking error 2.00 m exceeds 2 m"
    assert tracking_error(sp + [3.0, 4.0, 0.0], sp, 2.0) == "tracking error 5.00 m exceeds 2 m"


def test_origin_moved_thresholds():
    anchored = GeoPoint(47.3977420, 8.5455940, 488.0)
    assert ORIGIN_TOLERANCE_DEG == 2e-7 and ORIGIN_TOLERANCE_M == 0.01
    assert origin_moved(None, (47.0, 8.0, 400.0)) is None
    assert origin_moved(anchored, None) is None
    assert origin_moved(anchored, (anchored.lat, anchored.lon, anchored.alt)) is None
    # degE7 / mm quantisation is not a move
    assert origin_moved(anchored, (anchored.lat + 1e-7, anchored.lon - 1.5e-7, anchored.alt + 0.009)) is None
    for moved in (
        (anchored.lat + 3e-7, anchored.lon, anchored.alt),
        (anchored.lat, anchored.lon - 3e-7, anchored.alt),
        (anchored.lat, anchored.lon, anchored.alt + 0.011),
        (anchored.lat, anchored.lon, anchored.alt - 5.0),
    ):
        reason = origin_moved(anchored, moved)
        assert reason is not None and reason.startswith(
            "local origin moved from (47.3977420, 8.5455940, 488.00)"
        )
    assert origin_moved(anchored, (47.3977430, 8.5455940, 488.0)).endswith(
        "to (47.3977430, 8.5455940, 488.00)"
    )


def test_an_executor_bug_becomes_a_fault_not_a_dead_loop():
    """An exception inside one tick is caught: the mission aborts (every vehicle holds) and the
    loop keeps ticking, so hold setpoints keep flowing."""
    from companion.daemon.executor import MissionExecutor, MissionState

    ex = MissionExecutor.__new__(MissionExecutor)  # only what _isolated and _fault touch
    ex.internal_errors = 0
    ex.state = MissionState.PREPARING
    ex.runs = {}
    faults = []
    ex._fault = lambda run, reason, now: faults.append(reason)
    for _ in range(3):
        with ex._isolated(None, 0.0):
            raise RuntimeError("boom")
    assert ex.internal_errors == 3
    assert faults == ["internal error: RuntimeError('boom')"]


def test_tracking_judged_against_the_nearest_recent_setpoint():
    # a setpoint stream moving at 3 m/s along x, 0.5 s of it: a report lagging by a round
    # trip is near an older setpoint, a GPS jump sideways is near none of them
    recent = np.array([[3.0 * t, 0.0, -3.0] for t in np.arange(0.0, 0.5, 0.02)])
    lagging = np.array([0.2, 0.1, -3.0])
    assert tracking_distance(lagging, recent) == pytest.approx(np.hypot(0.2 - 0.18, 0.1))
    assert tracking_error(lagging, recent, 1.0) is None
    jumped = recent[-1] + [0.0, 5.0, 0.0]
    assert tracking_error(jumped, recent, 2.0) == "tracking error 5.00 m exceeds 2 m"
