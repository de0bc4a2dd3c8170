"""The seed's rod-vs-cylinder constraint against the exact segment-to-axis distance."""

from __future__ import annotations

import numpy as np

from companion.scvx.geometry import rod_clearance, segment_point_distance


def _exact(p1, p2, c):
    """Brute force: the minimum over 20001 points of the segment."""
    t = np.linspace(0, 1, 20001)[:, None]
    return np.linalg.norm(p1 + t * (p2 - p1) - c, axis=1).min()


def test_segment_point_distance_is_exact():
    rng = np.random.default_rng(11)
    for _ in range(300):
        p1, p2, c = rng.uniform(-5, 5, (3, 2))
        assert abs(segment_point_distance(p1, p2, c) - _exact(p1, p2, c)) < 1e-6


def test_rod_constraint_is_exact_when_the_closest_point_is_on_the_segment():
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(2000):
        p1, p2, c = rng.uniform(-4, 4, (3, 2))
        r = rng.uniform(0.2, 3.0)
        s, _, _, x = rod_clearance(p1[None], p2[None], c, r)
        if 0.0 <= x[0] <= 1.0:
            checked += 1
            d = segment_point_distance(p1, p2, c)
            assert np.isclose(s[0], r * r - d * d, atol=1e-9)  # window = 1: r^2 - dist^2 exactly
            assert (s[0] <= 0) == (d >= r) or np.isclose(d, r)
    assert checked > 500


def test_rod_constraint_with_end_keep_outs_never_accepts_a_colliding_rod():
    """Closest point outside the segment included: if the windowed rod constraint and both end
    points' keep-outs hold, the exact segment distance is at least r."""
    rng = np.random.default_rng(13)
    outside, accepted = 0, 0
    for _ in range(5000):
        p1, p2, c = rng.uniform(-4, 4, (3, 2))
        r = rng.uniform(0.2, 2.0)
        s, _, _, x = rod_clearance(p1[None], p2[None], c, r)
        outside += not (0.0 <= x[0] <= 1.0)
        ends_clear = np.linalg.norm(p1 - c) >= r and np.linalg.norm(p2 - c) >= r
        if s[0] <= 0 and ends_clear:
            accepted += 1
            assert _exact(p1, p2, c) >= r - 1e-6
    assert outside > 1000 and accepted > 1000


def test_window_blends_the_line_constraint_into_the_end_constraint():
    """A rod pointing at the axis from outside: the line passes through the disc, the segment
    does not. Beyond the window the value is the nearer end's exact clearance."""
    c = np.zeros(2)
    p1, p2 = np.array([[3.0, 0.0]]), np.array([[2.0, 0.0]])  # x = 3: two lengths past p2
    s, _, _, x = rod_clearance(p1, p2, c, 1.0)
    assert x[0] == 3.0
    w = np.exp(-(2.0**2) / (2 * 0.2**2))
    assert np.isclose(s[0], w * 1.0 + (1 - w) * (1.0 - 4.0))  # line: r^2 - 0; end: r^2 - 2^2
    assert s[0] < 0  # the rod is clear and the constraint says so


def test_far_beyond_the_window_the_constraint_is_the_exact_segment_clearance():
    rng = np.random.default_rng(14)
    for _ in range(500):
        p1, p2, c = rng.uniform(-4, 4, (3, 2))
        r = rng.uniform(0.2, 2.0)
        s, _, _, x = rod_clearance(p1[None], p2[None], c, r)
        if x[0] < -1.5 or x[0] > 2.5:  # w < 1e-12
            d = segment_point_distance(p1, p2, c)
            assert np.isclose(s[0], r * r - d * d, atol=1e-9)
