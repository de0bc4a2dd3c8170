"""Every analytic Jacobian against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from companion.mission.model import Cylinder, Link
from companion.plan.planner import build_problem
from companion.scvx import geometry
from tests.helpers import mission, vehicle


def _jacobian(pattern, ev, n):
    return sp.csr_matrix((ev.jacobian, (pattern.rows, pattern.cols)), shape=(pattern.n_rows, n)).toarray()


def _fd(fn, z, eps=1e-7):
    cols = []
    for j in range(z.size):
        dz = np.zeros_like(z)
        dz[j] = eps
        cols.append((fn(z + dz).values - fn(z - dz).values) / (2 * eps))
    return np.stack(cols, axis=1)


PROBLEMS = {
    "free_time_single": mission([vehicle("a", (0, 0, -2), (20, 8, -6), v0=(1, 0, 0))], nodes=8),
    "rod_pillar_separation": mission(
        [
            vehicle("a", (0, -1, -3), (20, -1, -3)),
            vehicle("b", (0, 1, -3), (20, 1, -3)),
            vehicle("c", (0, 5, -3), (20, 5, -3)),
        ],
        nodes=8,
        links=[Link(("a", "b"), 2.0, 15.0)],
        obstacles=[Cylinder((10.0, 0.0), 1.5, 0.3), Cylinder((6.0, 4.0), 1.0, 0.2, (-5.0, 0.0))],
        separation=1.0,
    ),
    "fixed_time_rod": mission(
        [vehicle("a", (0, -1, -3), (10, -1, -3)), vehicle("b", (0, 1, -3), (10, 1, -3))],
        nodes=8,
        final_time=6.0,
        links=[Link(("a", "b"), 2.0, None)],
    ),
}


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_constraint_jacobians_match_finite_differences(name):
    m = PROBLEMS[name]
    problem = build_problem(m, m.vehicles)
    rng = np.random.default_rng(7)
    z = problem.initial_guess() + 0.05 * rng.standard_normal(problem.n)
    for fn, pattern in (
        (problem.equalities, problem.equality_pattern),
        (problem.inequalities, problem.inequality_pattern),
    ):
        if pattern.n_rows == 0:
            continue
        ev = fn(z)
        J = _jacobian(pattern, ev, problem.n)
        assert np.abs(J - _fd(fn, z)).max() < 1e-6 * max(1.0, np.abs(J).max())
        if pattern.n_shared:  # shared entries are coef * scalar, as declared
            shared = pattern.shared >= 0
            expected = pattern.coef[shared] * ev.shared[pattern.shared[shared]]
            assert np.allclose(ev.jacobian[shared], expected, rtol=1e-12, atol=1e-15)


def test_seed_equation_9_uses_a_i_not_a_i_minus_1():
    """d p[i] / d a[i] = dt^2/2 and d p[i] / d a[i-1] = 0: the dynamics use a[i]."""
    m = PROBLEMS["free_time_single"]
    problem = build_problem(m, m.vehicles)
    z = problem.initial_guess()
    J = _jacobian(problem.equality_pattern, problem.equalities(z), problem.n)
    lay = problem.layout
    i = 3
    row_p = (i - 1) * 6  # first position-defect row of interval i
    a_i, a_prev = lay.block(0, "a")[i][0], lay.block(0, "a")[i - 1][0]
    dt = problem.unpack(z)["dt"]
    assert J[row_p, a_i] == pytest.approx(-dt * dt / 2 * problem.As / problem.pos_row)
    assert J[row_p, a_prev] == 0.0


def test_rod_clearance_gradient_matches_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(200):
        p1, p2, c = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2), rng.uniform(-1, 1, 2)
        s, d1, d2, _ = geometry.rod_clearance(p1[None], p2[None], c, 1.3)
        for grad, which in ((d1[0], 0), (d2[0], 1)):
            fd = np.zeros(2)
            for k in range(2):
                e = np.zeros(2)
                e[k] = 1e-7
                args_p = [p1 + e, p2] if which == 0 else [p1, p2 + e]
                args_m = [p1 - e, p2] if which == 0 else [p1, p2 - e]
                fd[k] = (
                    geometry.rod_clearance(args_p[0][None], args_p[1][None], c, 1.3)[0][0]
                    - geometry.rod_clearance(args_m[0][None], args_m[1][None], c, 1.3)[0][0]
                ) / 2e-7
            assert np.allclose(grad, fd, rtol=1e-5, atol=1e-6)


def test_window_is_one_inside_gaussian_outside_and_smooth():
    x = np.array([-0.4, -0.2, 0.0, 0.5, 1.0, 1.2, 1.4])
    w, dw = geometry.window(x)
    assert np.allclose(w[2:5], 1.0) and np.allclose(dw[2:5], 0.0)
    assert w[1] == pytest.approx(np.exp(-0.5)) and w[5] == pytest.approx(np.exp(-0.5))  # one sigma = 0.2
    assert w[0] == pytest.approx(np.exp(-2.0)) and w[6] == pytest.approx(np.exp(-2.0))
    h = 1e-7
    for xi in (-0.3, 0.0, 1.0, 1.3):  # derivative continuous across the plateau edges
        assert geometry.window(np.array([xi + h]))[0][0] - geometry.window(np.array([xi - h]))[0][
            0
        ] == pytest.approx(2 * h * geometry.window(np.array([xi]))[1][0], abs=1e-12)
