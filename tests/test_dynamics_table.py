"""The dynamics' one table (companion.scvx.problems.dynamics.JACOBIAN) and what it generates: the
free-time pattern, its shared groups and the values, and the fixed-time convex rows."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from companion.plan.planner import build_problem
from companion.scvx.problems import dynamics
from companion.scvx.problems.layout import Layout
from tests.helpers import mission, vehicle

PAIR = [vehicle("a", (0, 0, -2), (20, 8, -6), v0=(1, 0, 0)), vehicle("b", (0, 4, -2), (18, -6, -3))]


def _problem(**kw):
    m = mission(PAIR, nodes=6, **kw)
    return build_problem(m, m.vehicles)


def _point(problem, seed=5):
    rng = np.random.default_rng(seed)
    return problem.initial_guess() + 0.05 * rng.standard_normal(problem.n)


def test_the_pattern_is_the_table_entry_by_entry():
    problem = _problem()
    lay, N, K = problem.layout, problem.N, problem.K
    pat = dynamics.pattern(lay)
    E = len(dynamics.JACOBIAN)
    assert pat.nnz == K * (N - 1) * E * 3 and pat.n_rows == K * (N - 1) * dynamics.ROWS_PER_INTERVAL
    rows = pat.rows.reshape(K, N - 1, E, 3)
    cols = pat.cols.reshape(K, N - 1, E, 3)
    shared = pat.shared.reshape(K, N - 1, E, 3)
    for k in range(K):
        for i in range(1, N):
            first = (k * (N - 1) + i - 1) * dynamics.ROWS_PER_INTERVAL
            for n, e in enumerate(dynamics.JACOBIAN):
                family_rows = first + 3 * dynamics.FAMILIES.index(e.family) + np.arange(3)
                assert np.array_equal(rows[k, i - 1, n], family_rows)
                want = [lay.dt_index] * 3 if e.var == "dt" else lay.block(k, e.var)[i + e.offset]
                assert np.array_equal(cols[k, i - 1, n], want)
                assert (shared[k, i - 1, n] == dynamics.GROUPS.get(e.value, -1)).all()


def test_values_are_coef_times_the_named_value():
    problem = _problem()
    x = problem.unpack(_point(problem))
    at = dynamics.Intervals(x["p"], x["v"], x["a"], x["dt"])
    ev = dynamics.evaluate(problem, at)
    M, E = problem.K * (problem.N - 1), len(dynamics.JACOBIAN)
    jac = ev.jacobian.reshape(M, E, 3)
    assert ev.shared is not None
    for n, e in enumerate(dynamics.JACOBIAN):
        if e.value in dynamics.SHARED:
            expected = np.full((M, 3), e.coef * dynamics.SHARED[e.value](problem, x["dt"]))
            assert ev.shared[dynamics.GROUPS[e.value]] == dynamics.SHARED[e.value](problem, x["dt"])
        else:
            expected = e.coef * dynamics.OWN[e.value](problem, at).reshape(M, 3)
        assert np.array_equal(jac[:, n], expected)


def test_the_table_jacobian_matches_finite_differences_of_the_defects():
    problem = _problem()
    pat, z = dynamics.pattern(problem.layout), _point(problem)

    def defects(z):
        x = problem.unpack(z)
        return dynamics.evaluate(problem, dynamics.Intervals(x["p"], x["v"], x["a"], x["dt"]))

    J = sp.csr_matrix((defects(z).jacobian, (pat.rows, pat.cols)), shape=(pat.n_rows, problem.n)).toarray()
    eps = 1e-7
    fd = np.stack(
        [(defects(z + eps * e).values - defects(z - eps * e).values) / (2 * eps) for e in np.eye(problem.n)],
        axis=1,
    )
    assert np.abs(J - fd).max() < 1e-6 * max(1.0, np.abs(J).max())


def test_fixed_time_rows_are_the_defects_at_the_fixed_time_step():
    """The exact linear dynamics of a fixed final time are the free-time defects at dt = tau."""
    problem = _problem(final_time=7.0)
    lay, z = problem.layout, _point(problem)
    x = problem.unpack(z)
    at = dynamics.Intervals(x["p"], x["v"], x["a"], problem.tau)
    d = problem.data()
    for k in range(problem.K):
        rows = dynamics.fixed_time_rows(lay, k, d)
        assert len(rows) == len(dynamics.FAMILIES)
        for family, r in zip(dynamics.FAMILIES, rows):
            value = np.bincount(r.rows, weights=r.vals * z[r.cols], minlength=r.n_rows) + r.const
            expected = dynamics.DEFECTS[family](problem, at)[k].ravel()
            assert np.allclose(value, expected, rtol=0, atol=1e-12)


def test_the_time_step_index_is_named_an_index():
    assert Layout(2, 5, True).dt_index == 2 * 9 * 5
    assert not hasattr(Layout(2, 5, True), "dt")
    with pytest.raises(ValueError):
        _ = Layout(2, 5, False).dt_index
