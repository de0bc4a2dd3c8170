"""Flight-mode encodings of PX4 and ArduPilot Copter, as carried in HEARTBEAT.custom_mode.

PX4 packs its mode into ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``
(px4_custom_mode.h: a union whose bytes 2 and 3 are main and sub mode). Only the AUTO main
mode uses sub modes. ArduPilot Copter puts its plain mode number in ``custom_mode``.

Both autopilots set MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in ``base_mode`` whenever
``custom_mode`` is meaningful; DO_SET_MODE (176) carries the same numbers: PX4 as
param1 = base mode, param2 = main mode, param3 = sub mode; ArduPilot as param1 = base mode,
param2 = mode number.

The mode numbers themselves are pymavlink's tables (``mavutil.PX4_CUSTOM_*``,
``mavutil.mode_mapping_acm``), not copies.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, auto
from typing import TYPE_CHECKING

from pymavlink import mavutil


def _enum_from_prefix(name: str, prefix: str) -> type[IntEnum]:
    """An IntEnum of pymavlink's ``PREFIX_NAME = value`` constants, named without the prefix."""
    members = {key[len(prefix) :]: getattr(mavutil, key) for key in dir(mavutil) if key.startswith(prefix)}
    return IntEnum(name, members)  # type: ignore[return-value]  # typeshed: the functional API returns a class


if TYPE_CHECKING:
    # What the type checker sees: the members' names. The enums themselves (values, order,
    # any further member) are built from pymavlink's tables below, which mypy cannot read.
    class Px4MainMode(IntEnum):
        ACRO = auto()
        ALTCTL = auto()
        AUTO = auto()
        MANUAL = auto()
        OFFBOARD = auto()
        POSCTL = auto()
        RATTITUDE = auto()
        STABILIZED = auto()

    class Px4AutoSubMode(IntEnum):
        FOLLOW_TARGET = auto()
        LAND = auto()
        LOITER = auto()
        MISSION = auto()
        READY = auto()
        RTGS = auto()
        RTL = auto()
        TAKEOFF = auto()

    class CopterMode(IntEnum):
        STABILIZE = auto()
        ACRO = auto()
        ALT_HOLD = auto()
        AUTO = auto()
        GUIDED = auto()
        LOITER = auto()
        RTL = auto()
        CIRCLE = auto()
        POSITION = auto()
        LAND = auto()
        OF_LOITER = auto()
        DRIFT = auto()
        SPORT = auto()
        FLIP = auto()
        AUTOTUNE = auto()
        POSHOLD = auto()
        BRAKE = auto()
        THROW = auto()
        AVOID_ADSB = auto()
        GUIDED_NOGPS = auto()
        SMART_RTL = auto()
        FLOWHOLD = auto()
        FOLLOW = auto()
        ZIGZAG = auto()
        SYSTEMID = auto()
        AUTOROTATE = auto()
        AUTO_RTL = auto()
        TURTLE = auto()
        RATE_ACRO = auto()

else:
    #: PX4 main modes (MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED, RATTITUDE),
    #: from pymavlink's PX4_CUSTOM_MAIN_MODE_* constants.
    Px4MainMode = _enum_from_prefix("Px4MainMode", "PX4_CUSTOM_MAIN_MODE_")
    #: PX4 AUTO sub modes (READY, TAKEOFF, LOITER, MISSION, RTL, LAND, RTGS, FOLLOW_TARGET,
    #: ...), from pymavlink's PX4_CUSTOM_SUB_MODE_AUTO_* constants.
    Px4AutoSubMode = _enum_from_prefix("Px4AutoSubMode", "PX4_CUSTOM_SUB_MODE_AUTO_")
    #: ArduPilot Copter flight-mode numbers (HEARTBEAT.custom_mode, DO_SET_MODE param2), from
    #: pymavlink's ``mode_mapping_acm`` (STABILIZE 0, ..., GUIDED 4, LOITER 5, LAND 9, BRAKE
    #: 17, ...).
    CopterMode = IntEnum(
        "CopterMode", {name: number for number, name in sorted(mavutil.mode_mapping_acm.items())}
    )


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode pair."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def px4_decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) from a PX4 HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode as a (main, sub) pair; ``sub`` is 0 except for AUTO modes."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(self.main, self.sub)

    @property
    def name(self) -> str:
        """QGC-style name: ``OFFBOARD``, ``POSCTL``, ``AUTO.LOITER`` ..."""
        try:
            main = Px4MainMode(self.main)
        except ValueError:
            return f"UNKNOWN({self.main},{self.sub})"
        if main is Px4MainMode.AUTO:
            try:
                return f"AUTO.{Px4AutoSubMode(self.sub).name}"
            except ValueError:
                return f"AUTO.UNKNOWN({self.sub})"
        return main.name

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        main, sub = px4_decode_custom_mode(custom_mode)
        return cls(main, sub if main == Px4MainMode.AUTO else 0)

    @classmethod
    def from_name(cls, name: str) -> Px4Mode:
        """Inverse of :attr:`name` (case-insensitive); raises KeyError for unknown names."""
        key = name.strip().upper()
        if key.startswith("AUTO."):
            return cls(Px4MainMode.AUTO, Px4AutoSubMode[key[5:]])
        return cls(Px4MainMode[key], 0)


# The PX4 modes a companion computer usually needs, by name.
PX4_OFFBOARD = Px4Mode(Px4MainMode.OFFBOARD)
PX4_POSCTL = Px4Mode(Px4MainMode.POSCTL)
PX4_ALTCTL = Px4Mode(Px4MainMode.ALTCTL)
PX4_HOLD = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
PX4_TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
PX4_LAND = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
PX4_RTL = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL)
PX4_MISSION = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION)


def copter_mode_name(number: int) -> str:
    try:
        return CopterMode(number).name
    except ValueError:
        return f"UNKNOWN({number})"
