"""The fleet loop's health counters: step timing, messages, and the isolated faults by kind."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class FleetStats:
    """Loop health, updated by the fleet thread."""

    steps: int = 0
    late_steps: int = 0  # steps that started more than one physics period late
    worst_lateness: float = 0.0  # s, worst start delay of a physics step (the "overrun")
    skipped_steps: int = 0  # steps dropped after falling more than max_catchup behind
    thread_cpu: float = 0.0  # s of CPU used by the fleet thread
    wall: float = 0.0  # s since start
    messages_in: int = 0
    #: step lateness histogram: upper bucket edges in s -> number of steps
    lateness_histogram: dict[float, int] = field(
        default_factory=lambda: {0.001: 0, 0.004: 0, 0.010: 0, 0.050: 0, math.inf: 0}
    )
    #: inbound messages whose handling raised (each one dropped), by message type
    handler_errors: dict[str, int] = field(default_factory=dict)
    #: telemetry messages not sent because building or packing raised, by message name
    telemetry_errors: dict[str, int] = field(default_factory=dict)
    #: vehicle steps (physics, mode logic) that raised, by vehicle name
    step_errors: dict[str, int] = field(default_factory=dict)
    #: link receive / service calls that raised, by link name
    link_errors: dict[str, int] = field(default_factory=dict)

    @property
    def faults(self) -> int:
        """All isolated failures so far (0 on a healthy run)."""
        return sum(
            sum(d.values())
            for d in (self.handler_errors, self.telemetry_errors, self.step_errors, self.link_errors)
        )

    def record_lateness(self, lateness: float) -> None:
        for edge in self.lateness_histogram:
            if lateness <= edge:
                self.lateness_histogram[edge] += 1
                return
