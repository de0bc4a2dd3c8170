"""Non-convex constraints that couple vehicles or keep them clear of obstacles (seed section 4
and appendix A, and fleet separation), imposed at the interior nodes 1..N-2 (the end nodes are
fixed by the boundary conditions, which the mission loader checks against every constraint).

Each constraint returns its values and Jacobian entries with respect to the *scaled* positions
p^ (p = centre + L p^), in a fixed sparsity pattern with local row numbers (RodMidLength, the
rod's length between the nodes, reads the velocities, thrusts and time step too). Values are divided
by L (metres -> scaled units), so a unit of violation weighs like a unit of position defect.

Inequalities are ``s <= 0`` when satisfied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.scvx import geometry


@dataclass(frozen=True)
class RodSpec:
    i: int
    j: int
    length: float  # m
    max_height_difference: float | None = None  # m: |z_i - z_j| <= length*sin(max_slope)


@dataclass(frozen=True)
class CylinderSpec:
    center: tuple[float, float]  # north, east
    keep_out: float  # radius + margin, m
    z_range: tuple[float, float] | None = None  # NED down-positive (z_min, z_max)


@dataclass(frozen=True)
class SeparationSpec:
    i: int
    j: int
    distance: float  # m


def _pattern(nodes: np.ndarray, blocks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Rows = one per node (in order), columns = the concatenated index blocks of each node."""
    cols = np.concatenate(blocks, axis=1)  # (n_nodes, entries per row)
    rows = np.repeat(np.arange(len(nodes)), cols.shape[1])
    return rows, cols.ravel()


class RodLength:
    """|p_i - p_j| - d = 0 (seed eqs (10)-(11))."""

    def __init__(self, rod: RodSpec, layout, L: float):
        self.rod, self.L = rod, L
        self.nodes = np.arange(1, layout.nodes - 1)
        self.Pi, self.Pj = layout.block(rod.i, "p")[self.nodes], layout.block(rod.j, "p")[self.nodes]
        self.rows, self.cols = _pattern(self.nodes, [self.Pi, self.Pj])
        self.n_rows = len(self.nodes)

    def evaluate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        diff = p[self.rod.i, self.nodes] - p[self.rod.j, self.nodes]
        dist = np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-9)
        u = diff / dist
        return (dist[:, 0] - self.rod.length) / self.L, np.concatenate([u, -u], axis=1).ravel()


class RodMidLength:
    """The rod's length at the middle of every interval within ``length x (1 +- band)``: two
    inequalities per interval, ``length (1 - band) - |d| <= 0`` and ``|d| - length (1 + band)
    <= 0``, where ``d`` is the ends' offset at the midpoint of the zero-order hold,

        d = dp[i-1] + dv[i-1] dt/2 + da[i] dt^2/8     (dp = p_i - p_j, ...; g cancels)

    At the nodes the rod's length is an equality (:class:`RodLength`); between them its ends fly
    parabolas, and where the relative thrust is much more than the rod's turn needs, they bend
    inward or outward by a centimetre (a random rod pair, bench sweep seed 1, rod_047: 1.1 %
    between nodes that met the length to 0.1 %). A problem has these rows only when the
    planner's dense check found a rod off by more than the band between the nodes
    (TrajectoryProblem.with_rod_bands, companion.plan.repair): an ordinary flight is off by 0.1 %
    or less, and held to the band from the first step, the inner side's linearisation lets a
    rod turn only acos(1 - band) per step at the midpoints (one rod pair 12 -> 28 iterations);
    present but switched off, the rows cost the rod-pair benchmark 11 % of its plan time.

    Unlike the position terms it reads v, a and dt too (:meth:`evaluate_states`): its Jacobian
    is with respect to the scaled p^, v^, a^ and dt^ (p = centre + L p^, v = Vs v^, a = As a^,
    dt = tau dt^); values are divided by L. NED, SI; ``a`` is the specific thrust, and the
    kinematic accelerations a + g of the two ends differ by da alone."""

    #: The rows' feasibility tolerance, as a fraction of the band (x length): the band's edge is
    #: a margin (half what the verifier allows), not a limit to meet to the micrometre.
    EDGE_TOLERANCE = 0.1

    def __init__(self, rod: RodSpec, band: float, layout, L: float, scales: tuple[float, float, float]):
        self.rod, self.band, self.L = rod, band, L
        self.Vs, self.As, self.tau = scales
        self.inflation = 0.0  # (carried with the other terms'; unused)
        self.free_time = layout.free_time
        n = layout.nodes
        before, thrust = np.arange(0, n - 1), np.arange(1, n)
        blocks = [
            layout.block(rod.i, "p")[before],
            layout.block(rod.j, "p")[before],
            layout.block(rod.i, "v")[before],
            layout.block(rod.j, "v")[before],
            layout.block(rod.i, "a")[thrust],
            layout.block(rod.j, "a")[thrust],
        ]
        if self.free_time:
            blocks.append(np.full((n - 1, 1), layout.dt_index))
        rows, cols = _pattern(before, blocks)
        m = n - 1
        self.rows = np.concatenate([rows, rows + m])  # the lower bounds, then the upper ones
        self.cols = np.concatenate([cols, cols])
        self.n_rows = 2 * m
        self._before, self._thrust = before, thrust

    def evaluate_states(self, x: dict) -> tuple[np.ndarray, np.ndarray]:
        """Values and Jacobian entries at the physical state ``x`` (TrajectoryProblem.unpack)."""
        i, j, dt = self.rod.i, self.rod.j, x["dt"]
        dp = x["p"][i, self._before] - x["p"][j, self._before]
        dv = x["v"][i, self._before] - x["v"][j, self._before]
        da = x["a"][i, self._thrust] - x["a"][j, self._thrust]
        d = dp + dv * (dt / 2) + da * (dt * dt / 8)
        dist = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        u = d / dist
        per_row = [u, -u, u * (dt / 2 * self.Vs / self.L), -u * (dt / 2 * self.Vs / self.L)]
        per_row += [u * (dt * dt / 8 * self.As / self.L), -u * (dt * dt / 8 * self.As / self.L)]
        if self.free_time:
            ddt = np.sum(u * (dv / 2 + da * (dt / 4)), axis=1, keepdims=True) * (self.tau / self.L)
            per_row.append(ddt)
        grad = np.concatenate(per_row, axis=1)  # d|d|/dz^ / L, one row per interval
        length = self.rod.length
        low = (length * (1 - self.band) - dist[:, 0]) / self.L
        high = (dist[:, 0] - length * (1 + self.band)) / self.L
        return np.concatenate([low, high]), np.concatenate([-grad, grad]).ravel()


class KeepOut:
    """One vehicle clear of one vertical cylinder: keep_out - |p_ne - c| <= 0."""

    def __init__(self, cyl: CylinderSpec, vehicle: int, layout, L: float):
        self.cyl, self.k, self.L = cyl, vehicle, L
        self.inflation = 0.0  # m, added by the planner when the dense check finds a chord cut
        self.nodes = np.arange(1, layout.nodes - 1)
        self.P = layout.block(vehicle, "p")[self.nodes][:, :2]
        self.rows, self.cols = _pattern(self.nodes, [self.P])
        self.n_rows = len(self.nodes)

    def active(self, z_down: np.ndarray) -> np.ndarray:
        if self.cyl.z_range is None:
            return np.ones(z_down.shape, bool)
        pad = self.cyl.keep_out  # engage a little before entering the height band
        return (z_down >= self.cyl.z_range[0] - pad) & (z_down <= self.cyl.z_range[1] + pad)

    def evaluate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pk = p[self.k, self.nodes]
        rel = pk[:, :2] - np.asarray(self.cyl.center)
        dist = np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-9)
        on = self.active(pk[:, 2])[:, None]
        value = np.where(on[:, 0], (self.cyl.keep_out + self.inflation - dist[:, 0]) / self.L, -1.0)
        return value, (np.where(on, -rel / dist, 0.0)).ravel()


class SegmentKeepOut:
    """A segment between two position nodes clear of a vertical cylinder: the seed's windowed
    appendix-A constraint, in the horizontal plane, divided by 2*R*L so that near the boundary it
    reads like a distance. Row r constrains the segment from vehicle ``ka`` at node
    ``nodes_a[r]`` to vehicle ``kb`` at node ``nodes_b[r]``."""

    def __init__(
        self, cyl: CylinderSpec, ka: int, nodes_a: np.ndarray, kb: int, nodes_b: np.ndarray, layout, L: float
    ):
        self.cyl, self.ka, self.kb, self.L = cyl, ka, kb, L
        self.nodes_a, self.nodes_b = np.asarray(nodes_a), np.asarray(nodes_b)
        self.inflation = 0.0
        Pa = layout.block(ka, "p")[self.nodes_a][:, :2]
        Pb = layout.block(kb, "p")[self.nodes_b][:, :2]
        self.rows, self.cols = _pattern(self.nodes_a, [Pa, Pb])
        self.n_rows = len(self.nodes_a)

    def evaluate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pa, pb = p[self.ka, self.nodes_a], p[self.kb, self.nodes_b]
        R = self.cyl.keep_out + self.inflation
        centre = np.asarray(self.cyl.center)
        s, d1, d2, _ = geometry.rod_clearance(pa[:, :2], pb[:, :2], centre, R)
        # A segment lies within its length of each end: if an end is farther than R + length
        # from the axis, the segment cannot touch the keep-out and the row is switched off.
        reach = R + np.linalg.norm(pb[:, :2] - pa[:, :2], axis=1)
        on = (
            np.minimum(np.linalg.norm(pa[:, :2] - centre, axis=1), np.linalg.norm(pb[:, :2] - centre, axis=1))
            < reach
        )
        if self.cyl.z_range is not None:
            lo, hi = np.minimum(pa[:, 2], pb[:, 2]), np.maximum(pa[:, 2], pb[:, 2])
            pad = self.cyl.keep_out
            on &= (hi >= self.cyl.z_range[0] - pad) & (lo <= self.cyl.z_range[1] + pad)
        scale = 2 * R * self.L
        value = np.where(on, s / scale, -1.0)
        jac = np.where(on[:, None], np.concatenate([d1, d2], axis=1) * self.L / scale, 0.0)
        return value, jac.ravel()


class RodKeepOut(SegmentKeepOut):
    """A rod clear of a cylinder at every interior node (seed section 4, appendix A)."""

    def __init__(self, cyl: CylinderSpec, rod: RodSpec, layout, L: float):
        nodes = np.arange(1, layout.nodes - 1)
        super().__init__(cyl, rod.i, nodes, rod.j, nodes, layout, L)
        self.rod = rod


class PathKeepOut(SegmentKeepOut):
    """The chord a vehicle flies between consecutive nodes clear of a cylinder. Used when the
    nodes are coarse next to the keep-out (a node-only constraint would let a long chord cut
    straight through); the parabola between nodes stays within a few cm of its chord."""

    def __init__(self, cyl: CylinderSpec, vehicle: int, layout, L: float):
        super().__init__(
            cyl, vehicle, np.arange(0, layout.nodes - 1), vehicle, np.arange(1, layout.nodes), layout, L
        )
        self.k = vehicle


class Separation:
    """Two vehicles not joined by a rod at least `distance` apart: d - |p_i - p_j| <= 0."""

    def __init__(self, sep: SeparationSpec, layout, L: float):
        self.sep, self.L = sep, L
        self.inflation = 0.0
        self.nodes = np.arange(1, layout.nodes - 1)
        Pi, Pj = layout.block(sep.i, "p")[self.nodes], layout.block(sep.j, "p")[self.nodes]
        self.rows, self.cols = _pattern(self.nodes, [Pi, Pj])
        self.n_rows = len(self.nodes)

    def evaluate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        diff = p[self.sep.i, self.nodes] - p[self.sep.j, self.nodes]
        dist = np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-9)
        u = diff / dist
        value = (self.sep.distance + self.inflation - dist[:, 0]) / self.L
        return value, np.concatenate([-u, u], axis=1).ravel()
