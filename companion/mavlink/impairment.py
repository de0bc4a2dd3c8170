"""Link impairments: packet loss, latency and jitter applied to whole datagrams.

An :class:`Impairment` describes one direction of a link; a :class:`DelayLine` applies it,
holding each surviving datagram until its release time. Times are in seconds on whatever
monotonic clock the caller passes (the link uses ``time.monotonic``: network delay is wall
time, even when a simulator runs faster than real time).
"""

from __future__ import annotations

import heapq
import itertools
import random
from dataclasses import dataclass
from typing import Generic, List, Optional, Tuple, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Impairment:
    """Per-direction link impairment.

    loss:    probability in [0, 1] that a datagram is dropped (1: the link is cut).
    latency: fixed one-way delay added to every datagram, s.
    jitter:  standard deviation of a Gaussian added to the delay, s (the total delay is
             clipped at 0). Datagrams can therefore be reordered, as on a real network.
    """

    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {self.loss}")
        if self.latency < 0.0 or self.jitter < 0.0:
            raise ValueError("latency and jitter must be >= 0")

    @property
    def is_null(self) -> bool:
        return self.loss == 0.0 and self.latency == 0.0 and self.jitter == 0.0


NO_IMPAIRMENT = Impairment()


class DelayLine(Generic[T]):
    """Drops and delays items according to an :class:`Impairment`."""

    def __init__(self, impairment: Impairment, rng: Optional[random.Random] = None) -> None:
        self.impairment = impairment
        self._rng = rng or random.Random()
        self._heap: List[Tuple[float, int, T]] = []
        self._counter = itertools.count()
        self.dropped = 0

    def push(self, item: T, now: float) -> Optional[T]:
        """Offer an item at time ``now``.

        Returns the item itself when it passes with no delay (the common unimpaired case,
        so callers avoid a queue round trip), None when it was dropped or queued.
        """
        imp = self.impairment
        if imp.loss > 0.0 and self._rng.random() < imp.loss:
            self.dropped += 1
            return None
        delay = imp.latency
        if imp.jitter > 0.0:
            delay = max(0.0, delay + self._rng.gauss(0.0, imp.jitter))
        if delay <= 0.0 and not self._heap:
            return item
        heapq.heappush(self._heap, (now + delay, next(self._counter), item))
        return None

    def pop_due(self, now: float) -> List[T]:
        """Items whose release time has come, in release order."""
        out: List[T] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def next_release(self) -> Optional[float]:
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)


def parse_impairment(loss: float = 0.0, latency: float = 0.0, jitter: float = 0.0) -> Impairment:
    """Build an impairment from CLI-style values (latency and jitter in seconds)."""
    return Impairment(loss=float(loss), latency=float(latency), jitter=float(jitter))

