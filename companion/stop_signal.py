"""SIGINT / SIGTERM as a stop flag that a signal handler can set safely (stdlib only: the
simulator's and the daemon's command lines both use it).

A Python signal handler runs in the main thread between two bytecodes, which can be inside
``threading.Event.wait()`` while that thread holds the Event's lock (a plain, non-reentrant
``Lock``: it is held around the wait itself). ``Event.set()`` from the handler then blocks for
ever on a lock its own thread holds: ``companion sim`` hung so on SIGTERM once in a full test
run under load. The handler here only stores the signal number; waiters poll for it.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterable
from typing import Any

#: How often a waiter looks at the flag (s): the longest a stop request waits to be seen.
POLL_S = 0.1


class StopSignal:
    """Set by the first of ``signals`` to arrive (``install``); ``signum`` says which."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> StopSignal:
        for s in signals:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        """Put the handlers that were there before ``install`` back."""
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def _handle(self, signum: int, _frame: object) -> None:
        # no lock, no logging, no I/O here: only a store (see the module docstring)
        if self.signum is None:
            self.signum = signum

    def is_set(self) -> bool:
        return self.signum is not None

    def wait(self, timeout: float | None = None) -> bool:
        """Until a signal has arrived (True) or ``timeout`` seconds have passed (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.signum is None:
            if deadline is None:
                time.sleep(POLL_S)
                continue
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            time.sleep(min(POLL_S, left))
        return True
