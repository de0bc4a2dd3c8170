"""Link impairments: loss, latency, jitter, duplication and reordering of whole datagrams.

An :class:`Impairment` describes one direction of a link; a :class:`DelayLine` applies it,
holding each surviving datagram until its release time. Times are in seconds on whatever
monotonic clock the caller passes (the link uses ``time.monotonic``: network delay is wall
time, even when a simulator runs faster than real time).

These are the faults of real radio and IP links (SiK radios drop and burst, Wi-Fi and LTE
delay, jitter and reorder, a mesh or a mis-configured router forwards a datagram twice), so
the daemon is tested against each of them; the bound it flies within is in the README.
"""

from __future__ import annotations

import heapq
import itertools
import random
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Impairment:
    """Per-direction link impairment.

    loss:      probability in [0, 1] that a datagram is dropped (1: the link is cut).
    latency:   fixed one-way delay added to every datagram, s.
    jitter:    standard deviation of a Gaussian added to the delay, s (the total delay is
               clipped at 0), which reorders datagrams closer together than the jitter.
    duplicate: probability in [0, 1] that a datagram is delivered twice (the copy with its
               own delay draw).
    reorder:   probability in [0, 1] that a datagram is held back ``reorder_delay`` s longer,
               so that datagrams sent after it overtake it.
    """

    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay: float = 0.05

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # also refuses NaN
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        for name in ("latency", "jitter", "reorder_delay"):
            value = getattr(self, name)
            if not 0.0 <= value < float("inf"):
                raise ValueError(f"{name} must be a finite value >= 0, got {value}")


NO_IMPAIRMENT = Impairment()


class DelayLine(Generic[T]):
    """Drops, delays, duplicates and reorders items according to an :class:`Impairment`."""

    def __init__(self, impairment: Impairment, rng: random.Random | None = None) -> None:
        self.impairment = impairment
        self._rng = rng or random.Random()
        self._heap: list[tuple[float, int, T]] = []
        self._counter = itertools.count()
        self.dropped = 0
        self.duplicated = 0
        self.reordered = 0

    def push(self, item: T, now: float) -> T | None:
        """Offer an item at time ``now``.

        Returns the item itself when it passes with no delay (the common unimpaired case,
        so callers avoid a queue round trip), None when it was dropped or queued.
        """
        imp, rng = self.impairment, self._rng
        if imp.loss > 0.0 and rng.random() < imp.loss:
            self.dropped += 1
            return None
        copies = 1
        if imp.duplicate > 0.0 and rng.random() < imp.duplicate:
            self.duplicated += 1
            copies = 2
        delays = [self._delay() for _ in range(copies)]
        if copies == 1 and delays[0] <= 0.0 and not self._heap:
            return item
        for delay in delays:
            heapq.heappush(self._heap, (now + delay, next(self._counter), item))
        return None

    def _delay(self) -> float:
        imp, rng = self.impairment, self._rng
        delay = imp.latency
        if imp.jitter > 0.0:
            delay = max(0.0, delay + rng.gauss(0.0, imp.jitter))
        if imp.reorder > 0.0 and rng.random() < imp.reorder:
            self.reordered += 1
            delay += imp.reorder_delay
        return delay

    def pop_due(self, now: float) -> list[T]:
        """Items whose release time has come, in release order."""
        out: list[T] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def next_release(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)
