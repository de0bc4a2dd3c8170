"""The vehicles' dynamics as defects h(z) = 0, and their Jacobian from one declarative table.

Per vehicle k and interval i = 1..N-1 (zero-order hold on a[i]: the seed's discrete dynamics are
exact), six rows, in the scaled variables p = centre + L p^, v = Vs v^, a = As a^, dt = tau dt^::

    "pos" (3 rows): (p[i] - p[i-1] - v[i-1] dt - (a[i] + g) dt^2/2) / pos_row
    "vel" (3 rows): (v[i] - v[i-1] - (a[i] + g) dt) / vel_row

:data:`JACOBIAN` lists the derivative blocks of one interval, in pattern order: the row family,
the variable and its node, a constant coefficient and the name of the value. A block of p, v or
a is diagonal and equals coef times a scalar of :data:`SHARED`, the same in every interval (the
subproblem spends one cvxpy parameter on it, see ``SparsityPattern.shared``); the dt column has
values of its own per interval (:data:`OWN`). From the table come the sparsity pattern with its
groups and coefficients (:func:`pattern`), the Jacobian's values at a point (:func:`evaluate`)
and, with a fixed time step dt = tau (then the dynamics are linear and imposed exactly as convex
constraints), the coefficients (:func:`fixed_time_data`) and the rows themselves, for cvxpy
(:func:`fixed_time_constraints`) and for the direct path (:func:`fixed_time_rows`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Protocol

import cvxpy as cp
import numpy as np

from companion.constants import GRAVITY
from companion.scvx.problem import AffineRows, Evaluation, SparsityPattern
from companion.scvx.problems.layout import Layout
from companion.scvx.settings import SUBPROBLEM_CACHE_SIZE

G_NED = np.array([0.0, 0.0, GRAVITY])

#: The row families of one interval, in row order; each has one row per axis (x, y, z).
FAMILIES = ("pos", "vel")
ROWS_PER_INTERVAL = 3 * len(FAMILIES)


class Scales(Protocol):
    """The scales the dynamics' rows and variables are measured in (TrajectoryProblem's)."""

    L: float  # position scale, m
    Vs: float  # velocity scale, m/s
    As: float  # thrust scale, m/s^2
    tau: float  # time step scale, s
    pos_row: float  # a position defect row is divided by this (m)
    vel_row: float  # a velocity defect row is divided by this (m/s)


@dataclass(frozen=True)
class Intervals:
    """The physical state at the nodes, (K, N, 3) each, seen interval by interval."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    dt: float

    @cached_property
    def acc(self) -> np.ndarray:
        """The kinematic acceleration a[i] + g held over interval i, (K, N-1, 3)."""
        return self.a[:, 1:] + G_NED

    @property
    def v_prev(self) -> np.ndarray:
        return self.v[:, :-1]


@dataclass(frozen=True)
class Entry:
    """One block of 3 entries of an interval's Jacobian: d(rows of ``family``) / d(``var``)."""

    family: str  # the rows: "pos" or "vel" (one per axis)
    var: str  # "p", "v", "a" (a diagonal block at node i + offset) or "dt" (a column)
    offset: int  # 0: node i, -1: node i-1 (0 for dt)
    coef: float  # constant factor: the entries are coef * value
    value: str  # a name in SHARED (one scalar for every interval) or in OWN (one per interval)


#: The defects' values, (K, N-1, 3) per family.
DEFECTS: dict[str, Callable[[Scales, Intervals], np.ndarray]] = {
    "pos": lambda s, x: (x.p[:, 1:] - x.p[:, :-1] - x.v_prev * x.dt - x.acc * x.dt * x.dt / 2) / s.pos_row,
    "vel": lambda s, x: (x.v[:, 1:] - x.v_prev - x.acc * x.dt) / s.vel_row,
}

#: Values shared by every interval: functions of the scales and the physical time step dt.
SHARED: dict[str, Callable[[Scales, float], float]] = {
    "pos_p": lambda s, dt: s.L / s.pos_row,
    "pos_v": lambda s, dt: dt * s.Vs / s.pos_row,
    "pos_a": lambda s, dt: dt * dt * s.As / (2 * s.pos_row),
    "vel_v": lambda s, dt: s.Vs / s.vel_row,
    "vel_a": lambda s, dt: dt * s.As / s.vel_row,
}

#: Values of their own, (K, N-1, 3): functions of the scales and the point.
OWN: dict[str, Callable[[Scales, Intervals], np.ndarray]] = {
    "pos_dt": lambda s, x: -(x.v_prev + x.acc * x.dt) * s.tau / s.pos_row,
    "vel_dt": lambda s, x: -x.acc * s.tau / s.vel_row,
}

#: The gravity part of each family's rows (the defect's constant at a fixed dt), per axis.
GRAVITY_TERMS: dict[str, Callable[[Scales, float], np.ndarray]] = {
    "pos": lambda s, dt: dt * dt / (2 * s.pos_row) * G_NED,
    "vel": lambda s, dt: dt / s.vel_row * G_NED,
}

#: The Jacobian of one interval's defects, in pattern order.
JACOBIAN: tuple[Entry, ...] = (
    #     rows    wrt  node  coef   value
    Entry("pos", "p", 0, +1.0, "pos_p"),
    Entry("pos", "p", -1, -1.0, "pos_p"),
    Entry("pos", "v", -1, -1.0, "pos_v"),
    Entry("pos", "a", 0, -1.0, "pos_a"),
    Entry("pos", "dt", 0, +1.0, "pos_dt"),
    Entry("vel", "v", 0, +1.0, "vel_v"),
    Entry("vel", "v", -1, -1.0, "vel_v"),
    Entry("vel", "a", 0, -1.0, "vel_a"),
    Entry("vel", "dt", 0, +1.0, "vel_dt"),
)

#: Shared group ids: the shared values in the order the table first uses them.
GROUPS: dict[str, int] = {
    name: g for g, name in enumerate(dict.fromkeys(e.value for e in JACOBIAN if e.value in SHARED))
}


def _check_table() -> None:
    for e in JACOBIAN:
        if e.family not in FAMILIES or e.var not in ("p", "v", "a", "dt"):
            raise AssertionError(f"dynamics table: bad entry {e}")
        if (e.value in SHARED) == (e.value in OWN):
            raise AssertionError(f"dynamics table: {e.value!r} must be in exactly one of SHARED, OWN")
        if e.var == "dt" and e.value in SHARED:
            raise AssertionError("dynamics table: the dt column varies per interval (OWN)")
        if e.offset not in (0, -1) or (e.var == "dt" and e.offset != 0):
            raise AssertionError(f"dynamics table: bad node offset in {e}")
    if set(DEFECTS) != set(FAMILIES) or set(GRAVITY_TERMS) != set(FAMILIES):
        raise AssertionError("dynamics table: one defect and one gravity term per family")


_check_table()


def _node_range(entry: Entry, nodes: int) -> slice:
    """The nodes of ``entry``'s variable for intervals i = 1..N-1."""
    return slice(1 + entry.offset, nodes + entry.offset)


def _columns(lay: Layout, entry: Entry) -> np.ndarray:
    """z indices of ``entry`` for every interval, (K*(N-1), 3), vehicle-major."""
    m = lay.n_vehicles * (lay.nodes - 1)
    if entry.var == "dt":
        return np.full((m, 3), lay.dt_index)
    index = np.stack([lay.block(k, entry.var) for k in range(lay.n_vehicles)])  # (K, N, 3)
    return index[:, _node_range(entry, lay.nodes)].reshape(m, 3)


@lru_cache(maxsize=SUBPROBLEM_CACHE_SIZE)
def pattern(lay: Layout) -> SparsityPattern:
    """The free-time dynamics' pattern. Rows: for each vehicle k, interval i = 1..N-1, the
    families' rows in FAMILIES order; entries: per interval, the table's blocks in order.
    One per layout, read-only: every plan builds its problem anew, and the planner keeps the
    subproblems of as many shapes (SUBPROBLEM_CACHE_SIZE)."""
    m = lay.n_vehicles * (lay.nodes - 1)
    first = ROWS_PER_INTERVAL * np.arange(m)[:, None]
    rows = np.stack([first + 3 * FAMILIES.index(e.family) + np.arange(3) for e in JACOBIAN], axis=1)
    cols = np.stack([_columns(lay, e) for e in JACOBIAN], axis=1)
    shared = np.repeat([GROUPS.get(e.value, -1) for e in JACOBIAN], 3)
    coef = np.repeat([e.coef if e.value in SHARED else 0.0 for e in JACOBIAN], 3)
    arrays = (rows.ravel(), cols.ravel(), np.tile(shared, m), np.tile(coef, m))
    for array in arrays:
        array.flags.writeable = False
    return SparsityPattern(arrays[0], arrays[1], m * ROWS_PER_INTERVAL, shared=arrays[2], coef=arrays[3])


def evaluate(s: Scales, x: Intervals) -> Evaluation:
    """The defects and the Jacobian's entries (pattern order) and shared scalars at x."""
    values = np.concatenate([DEFECTS[f](s, x) for f in FAMILIES], axis=2).ravel()
    m = x.p.shape[0] * (x.p.shape[1] - 1)
    scalars = {name: SHARED[name](s, x.dt) for name in GROUPS}

    def block(e: Entry) -> np.ndarray:
        value = np.full((m, 3), scalars[e.value]) if e.value in SHARED else OWN[e.value](s, x).reshape(m, 3)
        return e.coef * value

    jacobian = np.stack([block(e) for e in JACOBIAN], axis=1).ravel()
    return Evaluation(values, jacobian, shared=np.array([scalars[name] for name in GROUPS]))


def row_tolerances(s: Scales, position_m: float, velocity_mps: float, intervals: int) -> np.ndarray:
    """Per-row tolerances of the defects (scaled), from SI tolerances per interval."""
    per_family = {"pos": position_m / s.pos_row, "vel": velocity_mps / s.vel_row}
    return np.tile(np.concatenate([np.full(3, per_family[f]) for f in FAMILIES]), intervals)


# --- fixed final time: the same rows at dt = tau, linear ----------------------------------------
def fixed_time_data(s: Scales, dt: float) -> dict[str, np.ndarray]:
    """The coefficients of the linear dynamics at time step dt, as data() entries: the table's
    shared values by name, and each family's gravity term as "<family>_g"."""
    out = {name: np.array(SHARED[name](s, dt)) for name in GROUPS}
    out.update({f"{f}_g": GRAVITY_TERMS[f](s, dt) for f in FAMILIES})
    return out


def _fixed_entries(family: str) -> list[Entry]:
    entries = [e for e in JACOBIAN if e.family == family and e.var != "dt"]
    if any(e.value not in SHARED for e in entries):
        raise AssertionError("a fixed-time dynamics block has no shared coefficient")
    return entries


def fixed_time_constraints(
    mat: Callable[[str], cp.Expression], nodes: int, data: Mapping
) -> list[cp.Constraint]:
    """One vehicle's exact dynamics at a fixed time step, as cvxpy constraints (one per family:
    every interval's rows). ``mat(var)`` is the vehicle's (N, 3) expression of p, v or a;
    ``data`` holds the Parameters of :func:`fixed_time_data`."""
    ones = np.ones((nodes - 1, 1))
    out = []
    for family in FAMILIES:
        lhs = None
        for e in _fixed_entries(family):
            term = (e.coef * data[e.value]) * mat(e.var)[_node_range(e, nodes)]
            lhs = term if lhs is None else lhs + term
        out.append(lhs == ones @ cp.reshape(data[f"{family}_g"], (1, 3), order="C"))
    return out


def fixed_time_rows(lay: Layout, k: int, data: Mapping[str, np.ndarray]) -> list[AffineRows]:
    """The same constraints as :func:`fixed_time_constraints`, as affine rows (== 0), with the
    numbers of :func:`fixed_time_data`."""
    out = []
    for family in FAMILIES:
        rows = None
        for e in _fixed_entries(family):
            term = AffineRows.of(lay.block(k, e.var)[_node_range(e, lay.nodes)], e.coef * data[e.value])
            rows = term if rows is None else rows + term
        assert rows is not None
        gravity = np.tile(data[f"{family}_g"], lay.nodes - 1)
        out.append(rows + AffineRows.constant(-gravity))
    return out
