"""The SCvx convex subproblem: built once per problem structure, re-solved every iteration.

Two backends solve it (``companion.scvx.convex``), behind one interface (``ConvexBackend``:
``bind(problem)``, ``solve(z_ref, eq, ineq, radius, weight)`` -> ``SubproblemSolution``):

* ``"direct"`` (the default): the conic program assembled here as Clarabel's sparse data and
  updated in place (only Jacobian values, offsets, trust-region bounds and lambda change per
  iteration); it never builds a cvxpy problem. Problems without a
  :meth:`~companion.scvx.problem.ScvxProblem.convex_description` (and solvers other than
  Clarabel) fall back to the reference.
* ``"cvxpy"``: the reference, one DPP cvxpy problem canonicalised once and re-solved through
  cvxpy's parameter mapping (:class:`ConvexSubproblem`).

Built subproblems are kept by structure key in a :class:`SubproblemCache`, an object its caller
holds (one per planning thread, say). ``subproblem_for`` / ``clear_cache`` work on a default cache
per thread, so two threads never share a built subproblem (it is state: its data is overwritten
by every solve). Which backend ``subproblem_for`` builds: its ``backend`` argument, else the one
set by :func:`use_backend` in the calling context, else ``DEFAULT_BACKEND`` (the environment
variable ``COMPANION_SCVX_BACKEND`` overrides it at import).
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import threading
import weakref
from collections import OrderedDict
from collections.abc import Iterator

from companion.scvx.convex.base import BACKENDS, BUILDS, ConvexBackend, SubproblemSolution
from companion.scvx.convex.direct import DirectSubproblem
from companion.scvx.convex.reference import SOLVER_OPTIONS, ConvexSubproblem
from companion.scvx.problem import ScvxProblem
from companion.scvx.settings import BACKEND_VARIABLE, SUBPROBLEM_CACHE_SIZE

__all__ = [
    "BACKENDS",
    "BUILDS",
    "CACHE_SIZE",
    "ConvexBackend",
    "ConvexSubproblem",
    "DEFAULT_BACKEND",
    "DirectSubproblem",
    "SOLVER_OPTIONS",
    "SubproblemCache",
    "SubproblemSolution",
    "build",
    "clear_cache",
    "current_backend",
    "default_cache",
    "subproblem_for",
    "use_backend",
]

DEFAULT_BACKEND = os.environ.get(BACKEND_VARIABLE, "direct")
if DEFAULT_BACKEND not in BACKENDS:
    raise ValueError(f"{BACKEND_VARIABLE}={DEFAULT_BACKEND!r}: expected one of {BACKENDS}")

_BACKEND: contextvars.ContextVar[str | None] = contextvars.ContextVar("scvx_backend", default=None)

CACHE_SIZE = SUBPROBLEM_CACHE_SIZE


def current_backend() -> str:
    """The backend ``subproblem_for`` builds when not told: use_backend's, else the default."""
    return _BACKEND.get() or DEFAULT_BACKEND


@contextlib.contextmanager
def use_backend(name: str) -> Iterator[None]:
    """Within the block (this thread / context), subproblems are built with backend ``name``."""
    if name not in BACKENDS:
        raise ValueError(f"unknown convex backend {name!r}: expected one of {BACKENDS}")
    token = _BACKEND.set(name)
    try:
        yield
    finally:
        _BACKEND.reset(token)


def build(
    problem: ScvxProblem, norm: str = "inf", solver: str = "CLARABEL", backend: str | None = None
) -> ConvexBackend:
    """A new subproblem for ``problem`` (no cache). ``direct`` falls back to the cvxpy reference
    for a problem without a convex description or a solver other than Clarabel."""
    backend = backend or current_backend()
    if backend not in BACKENDS:
        raise ValueError(f"unknown convex backend {backend!r}: expected one of {BACKENDS}")
    if backend == "direct" and solver == "CLARABEL":
        description = problem.convex_description()
        if description is not None:
            return DirectSubproblem(problem, norm=norm, solver=solver, description=description)
    return ConvexSubproblem(problem, norm=norm, solver=solver)


class SubproblemCache:
    """Built subproblems by (structure key, norm, solver, backend), most recently used last.

    A re-plan of a mission of the same shape (the daemon's case) skips the build. The cache's
    own bookkeeping is locked; the subproblems it hands out are not shareable between threads
    while they solve: hold one cache per planning thread.
    """

    def __init__(self, size: int = CACHE_SIZE, backend: str | None = None):
        self.size = size
        self.backend = backend  # None: current_backend() at each call
        self._items: OrderedDict[tuple, ConvexBackend] = OrderedDict()
        self._lock = threading.Lock()
        self.builds = 0

    def subproblem_for(
        self, problem: ScvxProblem, norm: str = "inf", solver: str = "CLARABEL", backend: str | None = None
    ) -> ConvexBackend:
        """The subproblem for ``problem``: a cached one rebound to it, or a new one (then cached)."""
        backend = backend or self.backend or current_backend()
        full = self._key(problem, norm, solver, backend)
        if full is None:
            sub = build(problem, norm, solver, backend)
            with self._lock:
                self.builds += 1
            return sub
        with self._lock:
            cached = self._items.get(full)
            if cached is not None:
                self._items.move_to_end(full)
        if cached is not None:
            return cached.bind(problem)
        sub = build(problem, norm, solver, backend)
        with self._lock:
            self.builds += 1
            self._items[full] = sub
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return sub

    def discard(
        self, problem: ScvxProblem, norm: str = "inf", solver: str = "CLARABEL", backend: str | None = None
    ) -> None:
        """Forget the subproblem of ``problem``'s structure, if one is kept (its holder's stays
        valid): for a caller about to build one of another structure for the same group, so
        that the two are not kept at once (the loader's memory check counts one per group)."""
        full = self._key(problem, norm, solver, backend or self.backend or current_backend())
        if full is not None:
            with self._lock:
                self._items.pop(full, None)

    @staticmethod
    def _key(problem: ScvxProblem, norm: str, solver: str, backend: str) -> tuple | None:
        """Where the subproblem of ``problem``'s structure is kept (None: it is never cached)."""
        key = problem.structure_key()
        return None if key is None else (key, norm, solver, backend)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


_local = threading.local()
_all_defaults: weakref.WeakSet[SubproblemCache] = weakref.WeakSet()
_defaults_lock = threading.Lock()


def default_cache() -> SubproblemCache:
    """This thread's default cache (the one ``subproblem_for`` uses)."""
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = SubproblemCache()
        with _defaults_lock:
            _all_defaults.add(cache)
    return cache


def subproblem_for(
    problem: ScvxProblem, norm: str = "inf", solver: str = "CLARABEL", backend: str | None = None
) -> ConvexBackend:
    """The subproblem for ``problem`` from this thread's default cache."""
    return default_cache().subproblem_for(problem, norm=norm, solver=solver, backend=backend)


def discard(
    problem: ScvxProblem, norm: str = "inf", solver: str = "CLARABEL", backend: str | None = None
) -> None:
    """Forget the subproblem of ``problem``'s structure in this thread's default cache
    (SubproblemCache.discard)."""
    default_cache().discard(problem, norm=norm, solver=solver, backend=backend)


def clear_cache() -> None:
    """Empty every thread's default cache (a subproblem in use stays valid for its holder)."""
    with _defaults_lock:
        caches = list(_all_defaults)
    for cache in caches:
        cache.clear()


def __getattr__(name: str):
    # BUILD_COUNT: how many subproblems have been built (every backend, every thread); tests
    # use it to prove that a plan builds its subproblem exactly once.
    if name == "BUILD_COUNT":
        return BUILDS.subproblems
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
