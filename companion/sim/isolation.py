"""Fault isolation for the fleet loop: one bad message or one bad telemetry stream must not
stop the simulator.

Every vehicle is served by the one fleet thread, so an exception escaping a message handler
or a telemetry builder used to end the loop and silence every vehicle. A real autopilot
drops what it cannot use and carries on (PX4's mavlink_receiver and ArduPilot's GCS_MAVLINK
return early on bad input; neither can be crashed by a packet). :class:`FaultCounter`
records such a failure by kind -- the message type, the telemetry message name, the
vehicle -- logs the first one of each kind with its traceback and stays silent for that
kind afterwards (a setpoint stream at 50 Hz must not flood the log), and never raises.
The counts live in :class:`~companion.sim.fleet.FleetStats`, where tests and tools read them.
"""

from __future__ import annotations

import logging


class FaultCounter:
    """Counts failures of one category (e.g. "message handler") by kind, logs once per kind."""

    def __init__(self, category: str, counts: dict[str, int], logger: logging.Logger) -> None:
        self.category = category
        self.counts = counts  # shared with FleetStats: kind -> number of failures
        self._log = logger
        self._logged: set[str] = set()

    def record(self, kind: str, exc: BaseException, where: str = "") -> None:
        """Count one failure of ``kind``; log it (with traceback) if it is the first."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind in self._logged:
            return
        self._logged.add(kind)
        self._log.warning(
            "%s failed for %s%s: %r -- dropped; further %s failures of %s are only counted (FleetStats)",
            self.category,
            kind,
            f" ({where})" if where else "",
            exc,
            self.category,
            kind,
            exc_info=exc,
        )
