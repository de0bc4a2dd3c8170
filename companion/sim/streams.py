"""Per-link telemetry stream scheduling (message id -> interval), in simulated time.

Each link has its own table, seeded with the flavor's default rates for that kind of link
(PX4's onboard / normal MAVLink modes, ArduPilot's SRx defaults) and changed at run time by
SET_MESSAGE_INTERVAL (511) or, for ArduPilot, REQUEST_DATA_STREAM.
"""

from __future__ import annotations

import math
from collections.abc import Mapping


class StreamSchedule:
    """Which messages a link streams and when each is next due."""

    def __init__(self, default_rates_hz: Mapping[int, float], start: float = 0.0) -> None:
        self._defaults: dict[int, float | None] = {
            msg_id: (1.0 / hz if hz > 0 else None) for msg_id, hz in default_rates_hz.items()
        }
        self._interval: dict[int, float | None] = dict(self._defaults)
        self._next: dict[int, float] = {}
        # Stagger first emissions so that streams of equal rate do not all fire in one tick.
        for i, msg_id in enumerate(sorted(self._interval)):
            if self._interval[msg_id] is not None:
                self._next[msg_id] = start + 0.001 * (i % 20)
        self._earliest = min(self._next.values(), default=math.inf)

    def known(self, msg_id: int) -> bool:
        return msg_id in self._defaults

    def interval(self, msg_id: int) -> float | None:
        """Current interval in seconds, None if the stream is off."""
        return self._interval.get(msg_id)

    def set_interval(self, msg_id: int, interval_s: float | None, now: float) -> None:
        """Set a stream's interval: seconds, or None to stop it."""
        self._interval[msg_id] = interval_s
        if interval_s is None:
            self._next.pop(msg_id, None)
        else:
            self._next[msg_id] = now
        self._earliest = min(self._next.values(), default=math.inf)

    def reset_default(self, msg_id: int, now: float) -> None:
        self.set_interval(msg_id, self._defaults.get(msg_id), now)

    def due(self, now: float) -> list[int]:
        """Message ids due at ``now``; each is rescheduled one interval later."""
        if now < self._earliest:
            return []
        out: list[int] = []
        for msg_id, t_next in self._next.items():
            if t_next <= now:
                out.append(msg_id)
                interval = self._interval[msg_id]
                assert interval is not None
                t_next += interval
                # Do not build up a backlog after a pause: drop missed slots.
                self._next[msg_id] = t_next if t_next > now else now + interval
        self._earliest = min(self._next.values(), default=math.inf)
        return out
