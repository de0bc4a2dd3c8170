"""The SCvx subproblem as a conic program (companion.scvx.convex.program): where each part
of it goes — the problem's convex rows, the linearised equalities and inequalities with their
virtual control, the trust region — and the slots every solve fills (Jacobian entries,
offsets, trust-region bounds). The module docstring of companion.scvx.convex.direct gives the
program's form."""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.scvx.convex.program import Block, Program, norm_cone_rows
from companion.scvx.problem import AffineRows, ConvexDescription, ScvxProblem, SparsityPattern, TrustGroup

#: One trust group's rows: (group, kind, z indices, lower block or the cone, upper block or the
#: cone's body rows, cap block)
TrustBlocks = tuple[TrustGroup, str, np.ndarray, Block, "Block | np.ndarray", "Block | None"]


class Layout:
    """Everything write() produced: the program and where the per-solve values go."""

    q_parts: list[tuple[np.ndarray, np.ndarray]]  # (variable index array, values)
    eq_slots: list[tuple[Block, float]]  # (block, sign) of the linearised equalities
    in_slots: list[tuple[Block, float]]
    nu_eq: slice | None  # the mirror form's nu_eq variables
    eq_penalty: np.ndarray  # variables penalised by lambda
    nu_in: slice | None
    in_penalty: np.ndarray
    # the program (see Program.finish)
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    b: np.ndarray
    cones: list[Any]
    n_x: int
    m: int
    q: np.ndarray
    # the blocks of the problem's convex rows (written first: their entries are the program's
    # first; row0 set by Program.finish), which are all a rebind changes (see instance_values)
    convex_blocks: list[Block]
    convex_rows: np.ndarray
    convex_cols: np.ndarray
    compact: bool
    # per-solve value slots, as global indices: (A's entries, sign, b's rows)
    jac_eq: list[tuple[np.ndarray, float, slice]]
    jac_in: list[tuple[np.ndarray, float, slice]]
    # (group, kind, z indices, lower/cone rows, upper rows, cap rows)
    trust_rows: list[tuple[TrustGroup, str, np.ndarray, slice | np.ndarray, slice | None, slice | None]]


def write(problem: ScvxProblem, d: ConvexDescription, norm: str, formulation: str) -> Layout:
    """The subproblem's conic program for this problem (positions: structure; values: instance;
    Jacobian, offset and trust-region slots: zeros, filled by every solve)."""
    eq_pat, in_pat = problem.equality_pattern, problem.inequality_pattern
    prog = Program(problem.n)
    lay = Layout()
    lay.q_parts = []  # (variable index array, values)
    lay.compact = formulation == "compact"
    _write_convex_rows(prog, lay, d, compact=lay.compact)
    lay.convex_blocks = list(prog.blocks)
    lay.convex_rows = np.concatenate([blk.rows for blk in prog.blocks])  # (local to each block)
    lay.convex_cols = np.concatenate([blk.cols for blk in prog.blocks])
    # linearised rows: (block, sign): the block's rows read  e + sign * (J z + offset)  (or, for
    # the mirror's zero rows and nu_in's, J z + offset - nu and nu - (J z + offset))
    lay.eq_slots, lay.in_slots = [], []
    _write_equalities(prog, lay, eq_pat, substitute=formulation != "mirror")
    _write_inequalities(prog, lay, in_pat)
    trust = [_write_trust_group(prog, group, norm) for group in problem.trust_groups()]
    _finish(prog, lay, eq_pat, in_pat, trust)
    return lay


def instance_values(
    problem: ScvxProblem, d: ConvexDescription, lay: Layout
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vals, b, q) of ``lay``'s program for another problem of the same structure, with
    description ``d``: only the convex rows' entries and constants and the cost come from an
    instance (the rest of the program is ±1 and zeros, or filled by every solve), so only those
    are written again, by the same _write_convex_rows, into a scratch program. Raises
    ValueError if the sparsity is not ``lay``'s (write() from scratch would give another
    program)."""
    scratch, parts = Program(problem.n), Layout()
    parts.q_parts = []
    _write_convex_rows(scratch, parts, d, compact=lay.compact)
    old_blocks = lay.convex_blocks
    if (
        [(blk.cone, blk.soc_dims, blk.rows.size) for blk in scratch.blocks]
        != [(blk.cone, blk.soc_dims, blk.rows.size) for blk in old_blocks]
        or not np.array_equal(np.concatenate([blk.rows for blk in scratch.blocks]), lay.convex_rows)
        or not np.array_equal(np.concatenate([blk.cols for blk in scratch.blocks]), lay.convex_cols)
    ):
        raise ValueError("the convex description's sparsity differs within one structure_key")
    vals, b = lay.vals.copy(), lay.b.copy()
    for new, old in zip(scratch.blocks, lay.convex_blocks):
        vals[old.entry0 : old.entry0 + new.vals.size] = new.vals
        b[old.row_slice] = new.const
    q = np.zeros(lay.n_x)
    for index, values in parts.q_parts:
        np.add.at(q, index, values)
    return vals, b, q


def _write_convex_rows(prog: Program, lay: Layout, d: ConvexDescription, compact: bool) -> None:
    """The problem's convex rows; a norm bound as cvxpy writes it, or ``compact`` as the cone
    of its bound."""
    for a in d.zero:
        prog.affine("zero", a)
    for a in d.nonneg:
        prog.affine("nonneg", a)
    for nr, bound in d.norm_bounds:
        if compact:  # (bound, u) in SOC
            prog.rows("soc", *norm_cone_rows(nr, bound))
        else:  # (t, u) in SOC, bound - t >= 0
            t = prog.variables(nr.count)
            k = np.arange(nr.count)
            prog.affine("nonneg", bound, (k, t + k, -np.ones(nr.count)))
            prog.rows("soc", *norm_cone_rows(nr, AffineRows.of(t + k)))
    for nr, weight in d.cost_norms:  # weight * t, (t, u) in SOC
        t = prog.variables(nr.count)
        prog.rows("soc", *norm_cone_rows(nr, AffineRows.of(t + np.arange(nr.count))))
        lay.q_parts.append((t + np.arange(nr.count), np.full(nr.count, weight)))
    lay.q_parts.append((d.cost_linear.cols, d.cost_linear.vals))


def _write_equalities(prog: Program, lay: Layout, eq_pat: SparsityPattern, substitute: bool) -> None:
    """Linearised equalities with their virtual control nu_eq, penalised through ``e >= |nu_eq|``:
    nu_eq a variable (mirror), or substituted (``e -+ (J z + offset) >= 0``)."""
    me = eq_pat.n_rows
    lay.nu_eq = None
    if me:
        r = np.arange(me)
        if substitute:
            e = prog.variables(me)
            for sign in (-1.0, 1.0):  # e + sign * (J z + off) >= 0
                blk = prog.rows(
                    "nonneg",
                    np.concatenate((eq_pat.rows, r)),
                    np.concatenate((eq_pat.cols, e + r)),
                    np.concatenate((np.zeros(eq_pat.nnz), np.ones(me))),
                    np.zeros(me),
                )
                lay.eq_slots.append((blk, sign))
        else:
            nu = prog.variables(me)
            e = prog.variables(me)
            blk = prog.rows(
                "zero",
                np.concatenate((eq_pat.rows, r)),
                np.concatenate((eq_pat.cols, nu + r)),
                np.concatenate((np.zeros(eq_pat.nnz), -np.ones(me))),
                np.zeros(me),
            )
            lay.eq_slots.append((blk, 1.0))
            prog.rows(
                "nonneg",
                np.concatenate((r, r)),
                np.concatenate((e + r, nu + r)),
                np.concatenate((np.ones(me), -np.ones(me))),
                np.zeros(me),
            )
            prog.rows(
                "nonneg",
                np.concatenate((r, r)),
                np.concatenate((e + r, nu + r)),
                np.ones(2 * me),
                np.zeros(me),
            )
            lay.nu_eq = slice(nu, nu + me)
        lay.eq_penalty = e + r
    else:
        lay.eq_penalty = np.zeros(0, np.int64)


def _write_inequalities(prog: Program, lay: Layout, in_pat: SparsityPattern) -> None:
    """Linearised inequalities ``nu_in - (J z + offset) >= 0`` with ``nu_in >= 0`` penalised."""
    mi = in_pat.n_rows
    lay.nu_in = None
    if mi:
        r = np.arange(mi)
        nu = prog.variables(mi)
        blk = prog.rows(
            "nonneg",
            np.concatenate((in_pat.rows, r)),
            np.concatenate((in_pat.cols, nu + r)),
            np.concatenate((np.zeros(in_pat.nnz), np.ones(mi))),
            np.zeros(mi),
        )
        lay.in_slots.append((blk, -1.0))
        prog.rows("nonneg", r, nu + r, np.ones(mi), np.zeros(mi))
        lay.nu_in = slice(nu, nu + mi)
        lay.in_penalty = nu + r
    else:
        lay.in_penalty = np.zeros(0, np.int64)


def _write_trust_group(prog: Program, group: TrustGroup, norm: str) -> TrustBlocks:
    """One trust group's rows, whose constants are r +- zr (filled by every solve)."""
    idx = group.blocks.ravel()
    m = idx.size
    r = np.arange(m)
    nb, bs = group.blocks.shape
    if norm == "inf" or bs == 1:
        lo = prog.rows("nonneg", r, idx, -np.ones(m), np.zeros(m))  # r + zr - z >= 0
        hi = prog.rows("nonneg", r, idx, np.ones(m), np.zeros(m))  # r - zr + z >= 0
        return (group, "box", idx, lo, hi, None)
    elif norm == "1":
        w = prog.variables(m)
        lo = prog.rows(
            "nonneg",
            np.concatenate((r, r)),
            np.concatenate((w + r, idx)),
            np.concatenate((np.ones(m), -np.ones(m))),
            np.zeros(m),
        )
        hi = prog.rows(
            "nonneg", np.concatenate((r, r)), np.concatenate((w + r, idx)), np.ones(2 * m), np.zeros(m)
        )
        cap = prog.rows("nonneg", np.repeat(np.arange(nb), bs), w + r, -np.ones(m), np.zeros(nb))
        return (group, "l1", idx, lo, hi, cap)
    elif norm == "2":
        t = prog.variables(nb)
        cap = prog.rows("nonneg", np.arange(nb), t + np.arange(nb), -np.ones(nb), np.zeros(nb))
        heads = np.arange(nb) * (bs + 1)
        body = (r // bs) * (bs + 1) + r % bs + 1
        cone = prog.rows(
            "soc",
            np.concatenate((heads, body)),
            np.concatenate((t + np.arange(nb), idx)),
            np.ones(nb + m),
            np.zeros(nb * (bs + 1)),
            (bs + 1,) * nb,
        )
        return (group, "l2", idx, cone, body, cap)
    else:
        raise ValueError(f"unknown trust-region norm {norm!r}")


def _finish(
    prog: Program, lay: Layout, eq_pat: SparsityPattern, in_pat: SparsityPattern, trust: list[TrustBlocks]
) -> None:
    """Number the rows, sum the cost vector, and turn every slot into global indices."""
    lay.rows, lay.cols, lay.vals, lay.b, lay.cones = prog.finish()
    lay.n_x, lay.m = prog.n_x, prog.m
    q = np.zeros(prog.n_x)
    for index, values in lay.q_parts:
        np.add.at(q, index, values)
    lay.q = q
    # per-solve value slots, as global indices
    lay.jac_eq = [(blk.entries(0, eq_pat.nnz), sign, blk.row_slice) for blk, sign in lay.eq_slots]
    lay.jac_in = [(blk.entries(0, in_pat.nnz), sign, blk.row_slice) for blk, sign in lay.in_slots]
    lay.trust_rows = []
    for group, kind, idx, first, second, cap_blk in trust:
        cap_rows = cap_blk.row_slice if cap_blk is not None else None  # l1, l2 (box: none)
        if isinstance(second, Block):  # box, l1: the lower and upper blocks
            lay.trust_rows.append((group, kind, idx, first.row_slice, second.row_slice, cap_rows))
        else:  # l2: the cone and its body rows
            lay.trust_rows.append((group, kind, idx, first.row0 + second, None, cap_rows))
