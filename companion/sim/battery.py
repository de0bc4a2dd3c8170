"""The simulated flight battery: a LiPo whose charge drains with thrust (telemetry and arming
checks only)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Battery:
    """A 4S LiPo whose charge drains with thrust. It only feeds telemetry and arming
    checks: it does not reduce the thrust available."""

    cells: int = 4
    capacity_mah: float = 5000.0
    hover_current: float = 18.0  # A at hover thrust
    consumed_mah: float = 0.0
    current: float = 0.0
    voltage: float = 16.8

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    def step(self, thrust_fraction_of_hover: float, armed: bool, dt: float) -> None:
        self.current = (0.5 + self.hover_current * thrust_fraction_of_hover) if armed else 0.3
        self.consumed_mah += self.current * dt / 3.6
        # Linear 4.2 V .. 3.5 V per cell with a small sag under load.
        self.voltage = self.cells * (3.5 + 0.7 * self.remaining) - 0.01 * self.current
