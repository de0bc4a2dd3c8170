"""Where each quantity of the trajectory problem lives: in the flat vector z (columns) and in
the stacked non-convex rows."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from companion.scvx.problem import Evaluation, SparsityPattern

#: The quantities of every vehicle and node, in their order in z.
QUANTITIES = {"p": 0, "v": 1, "a": 2}


@dataclass(frozen=True)
class Layout:
    """Where each quantity lives in the flat vector z: per vehicle k, the nodes' p, then v,
    then a (each N x 3, row-major); with a free final time, the time step last."""

    n_vehicles: int
    nodes: int
    free_time: bool

    @property
    def per_vehicle(self) -> int:
        return 9 * self.nodes

    @property
    def size(self) -> int:
        return self.n_vehicles * self.per_vehicle + (1 if self.free_time else 0)

    def block(self, k: int, what: str) -> np.ndarray:
        """Index array (N, 3) of vehicle k's 'p', 'v' or 'a' (read-only: one array serves
        every caller)."""
        return self._blocks[k, QUANTITIES[what]]

    @cached_property
    def _blocks(self) -> np.ndarray:
        """Every index of the vehicles' part of z as (K, quantity, N, 3), read-only."""
        idx = np.arange(self.n_vehicles * self.per_vehicle).reshape(self.n_vehicles, 3, self.nodes, 3)
        idx.flags.writeable = False
        return idx

    def states(self, z: np.ndarray) -> np.ndarray:
        """z's p, v and a as one (K, quantity, N, 3) view (QUANTITIES numbers the quantities)."""
        return z[: self.n_vehicles * self.per_vehicle].reshape(self.n_vehicles, 3, self.nodes, 3)

    @property
    def dt_index(self) -> int:
        """The index of the (scaled) time step dt^ in z."""
        if not self.free_time:
            raise ValueError("fixed-time layout has no dt variable")
        return self.size - 1


def stack_patterns(parts: list[SparsityPattern]) -> SparsityPattern:
    """The patterns' rows one after the other (columns unchanged)."""
    if not parts:
        return SparsityPattern.empty()
    offsets = np.cumsum([0] + [p.n_rows for p in parts])
    shared = [p.shared if p.shared is not None else np.full(p.nnz, -1) for p in parts]
    coef = [p.coef if p.coef is not None else np.zeros(p.nnz) for p in parts]
    # shared-group ids stay valid only if at most the first part declares groups
    assert all(sh.max(initial=-1) < 0 for sh in shared[1:]), "only the first part may share"
    return SparsityPattern(
        np.concatenate([p.rows + o for p, o in zip(parts, offsets)]).astype(int),
        np.concatenate([p.cols for p in parts]).astype(int),
        int(offsets[-1]),
        shared=np.concatenate(shared).astype(int),
        coef=np.concatenate(coef),
    )


def stack_evaluations(parts: list[Evaluation]) -> Evaluation:
    """The evaluations in the order of :func:`stack_patterns` (shared scalars: the first's)."""
    if not parts:
        return Evaluation.empty()
    return Evaluation(
        np.concatenate([p.values for p in parts]),
        np.concatenate([p.jacobian for p in parts]),
        shared=parts[0].shared,
    )
