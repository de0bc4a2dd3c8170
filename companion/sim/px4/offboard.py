"""PX4's offboard signal (is a recent setpoint there?) and the behaviour that flies the last
received offboard setpoint."""

import math

from ..behaviours import Behaviour, Estimate, ExternalSetpoint
from ..controller import Setpoint


class OffboardSignal:
    """PX4's offboard availability (HealthAndArmingChecks/checks/offboardCheck.cpp): the last
    setpoint arrived less than COM_OF_LOSS_T ago, and the estimate its fields need is valid
    (position -> local position, velocity -> local velocity; acceleration -> attitude,
    always valid here). One setpoint is enough: there is no minimum rate or duration."""

    def __init__(self) -> None:
        self.last = -math.inf
        self.uses_position = self.uses_velocity = False

    def received(self, t: float, uses_position: bool, uses_velocity: bool) -> None:
        self.last = t
        self.uses_position, self.uses_velocity = uses_position, uses_velocity

    def available(self, t: float, loss_timeout: float, position_valid: bool) -> bool:
        if t >= self.last + loss_timeout:
            return False
        return position_valid or not (self.uses_position or self.uses_velocity)


class _Offboard(Behaviour):
    """Feeds the last received offboard setpoint to the controller."""

    name = "offboard"

    def __init__(self, external: ExternalSetpoint) -> None:
        self._external = external

    def setpoint(self, est: Estimate, dt: float) -> Setpoint:
        return self._external.setpoint
