"""Convex solver backends for the SCvx subproblem.

One subproblem, two ways to solve it, behind one small interface (:class:`ConvexBackend`):

* ``cvxpy`` (:mod:`.reference`): the subproblem as a DPP cvxpy problem, canonicalised once,
  every re-solve mapped through cvxpy's parameter machinery into Clarabel. The reference.
* ``direct`` (:mod:`.direct`): the same conic program assembled here as sparse Clarabel data
  (P, q, A, b, cones) from the problem's :meth:`~companion.scvx.problem.ScvxProblem.convex_description`;
  each re-solve overwrites only the values that changed (Jacobian entries, offsets, trust-region
  bounds, lambda) in one persistent Clarabel solver. No cvxpy object is built.

``companion.scvx.subproblem`` picks one (``subproblem_for``) and keeps the built ones.
"""

from companion.scvx.convex.base import BACKENDS, BUILDS, ConvexBackend, SubproblemSolution

__all__ = ["BUILDS", "BACKENDS", "ConvexBackend", "SubproblemSolution"]
