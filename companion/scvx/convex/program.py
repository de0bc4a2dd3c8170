"""A conic program for Clarabel, written in blocks: ``min q'x  s.t.  A x + s = b, s in K``,
every row ``M x + c in K`` (A = -M, b = c), numbered in the order Clarabel wants the cones
(zero, non-negative, second-order). Knows nothing of SCvx: companion.scvx.convex.assembly
writes the subproblem with it."""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np

from companion.scvx.problem import AffineRows

#: Clarabel's cone order: every row of a kind comes before the next kind's.
CONE_ORDER = {"zero": 0, "nonneg": 1, "soc": 2}


@dataclass
class Block:
    """Rows ``M x + c`` of one cone kind: local row numbers, COO entries, constants."""

    cone: str
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    const: np.ndarray
    soc_dims: tuple = ()
    row0: int = 0  # first row in A (set by Program.finish)
    entry0: int = 0  # first entry in the program's entry list

    @property
    def row_slice(self) -> slice:
        return slice(self.row0, self.row0 + self.const.size)

    def entries(self, first: int, count: int) -> np.ndarray:
        return self.entry0 + first + np.arange(count)


class Program:
    """The conic program being written: variables allocated in blocks, rows in blocks."""

    def __init__(self, n: int) -> None:
        self.n_x = n
        self.blocks: list[Block] = []

    def variables(self, count: int) -> int:
        first = self.n_x
        self.n_x += count
        return first

    def rows(self, cone: str, rows, cols, vals, const, soc_dims=()) -> Block:
        const = np.asarray(const, float).ravel()
        rows = np.asarray(rows, np.int64).ravel()
        vals = np.full(rows.shape, vals, dtype=float)  # (broadcast, and a copy of its own)
        block = Block(cone, rows, np.asarray(cols, np.int64).ravel(), vals, const, tuple(soc_dims))
        self.blocks.append(block)
        return block

    def affine(self, cone: str, a: AffineRows, extra=None) -> Block:
        """Rows of ``a`` (its entries first), plus extra (rows, cols, vals)."""
        if extra is None:
            return self.rows(cone, a.rows, a.cols, a.vals, a.const)
        r, c, v = extra
        return self.rows(
            cone,
            np.concatenate((a.rows, r)),
            np.concatenate((a.cols, c)),
            np.concatenate((a.vals, v)),
            a.const,
        )

    def finish(self):
        """Rows numbered in cone order; returns (rows, cols, vals, b, cones)."""
        ordered = sorted(self.blocks, key=lambda blk: CONE_ORDER[blk.cone])  # stable
        row = 0
        for blk in ordered:
            blk.row0 = row
            row += blk.const.size
        entry = 0
        for blk in self.blocks:  # entries keep the writing order
            blk.entry0 = entry
            entry += blk.rows.size
        self.m = row
        rows = (
            np.concatenate([blk.rows + blk.row0 for blk in self.blocks])
            if self.blocks
            else np.zeros(0, np.int64)
        )
        cols = np.concatenate([blk.cols for blk in self.blocks]) if self.blocks else np.zeros(0, np.int64)
        vals = np.concatenate([blk.vals for blk in self.blocks]) if self.blocks else np.zeros(0)
        b = np.zeros(self.m)
        for blk in self.blocks:
            b[blk.row_slice] = blk.const
        n_zero = sum(blk.const.size for blk in ordered if blk.cone == "zero")
        n_nonneg = sum(blk.const.size for blk in ordered if blk.cone == "nonneg")
        cones = (
            ([clarabel.ZeroConeT(n_zero)] if n_zero else [])
            + ([clarabel.NonnegativeConeT(n_nonneg)] if n_nonneg else [])
            + [clarabel.SecondOrderConeT(k) for blk in ordered if blk.cone == "soc" for k in blk.soc_dims]
        )
        return rows, cols, vals, b, cones


def norm_cone_rows(nr, head_rows: AffineRows):
    """Entries and constants of the cones (head_r, block_r), r = 0..count-1, head a row each."""
    v, dim = nr.vector, nr.dim
    k = nr.count
    if head_rows.n_rows != k:
        raise ValueError("a norm bound needs one bound row per norm")
    local_v = (v.rows // dim) * (dim + 1) + v.rows % dim + 1
    const = np.zeros(k * (dim + 1))
    at = np.arange(v.n_rows)
    const[(at // dim) * (dim + 1) + at % dim + 1] = v.const
    const[np.arange(k) * (dim + 1)] = head_rows.const
    rows = np.concatenate((local_v, head_rows.rows * (dim + 1)))
    return (
        rows,
        np.concatenate((v.cols, head_rows.cols)),
        np.concatenate((v.vals, head_rows.vals)),
        const,
        (dim + 1,) * k,
    )
