"""Parameter store and its MAVLink wire encoding.

PARAM_VALUE / PARAM_SET carry every value in a float field. Autopilots disagree on how an
integer travels in it, and AUTOPILOT_VERSION.capabilities says which way:

* PX4 (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the int32's four bytes are copied
  into the float unchanged (so 1 travels as the float with bit pattern 0x00000001).
* ArduPilot (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST): the integer is cast to float.

MAVSDK honours both, so getting this right is what makes ``param.get_param_int`` work.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import IntEnum

Number = int | float


class ParamType(IntEnum):
    """MAV_PARAM_TYPE."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    REAL32 = 9


class ParamEncoding(IntEnum):
    BYTEWISE = 1  # PX4
    C_CAST = 2  # ArduPilot


_INT_RANGES = {
    ParamType.UINT8: (0, 0xFF),
    ParamType.INT8: (-0x80, 0x7F),
    ParamType.UINT16: (0, 0xFFFF),
    ParamType.INT16: (-0x8000, 0x7FFF),
    ParamType.UINT32: (0, 0xFFFFFFFF),
    ParamType.INT32: (-0x80000000, 0x7FFFFFFF),
}
_PACK = {
    ParamType.UINT8: "<B",
    ParamType.INT8: "<b",
    ParamType.UINT16: "<H",
    ParamType.INT16: "<h",
    ParamType.UINT32: "<I",
    ParamType.INT32: "<i",
}


@dataclass(frozen=True)
class ParamDef:
    name: str  # at most 16 characters (MAVLink param_id)
    default: Number
    type: ParamType = ParamType.REAL32
    min: float | None = None
    max: float | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter name too long: {self.name}")


class ParamStore:
    """Ordered, typed parameters with MAVLink encoding; notifies listeners on change."""

    def __init__(self, defs: Iterable[ParamDef], encoding: ParamEncoding) -> None:
        self._defs: dict[str, ParamDef] = {}
        self._values: dict[str, Number] = {}
        for d in defs:
            self._defs[d.name] = d
            self._values[d.name] = self._coerce(d, d.default)
        self._order: list[str] = list(self._defs)
        self.encoding = encoding
        self._listeners: list[Callable[[str, Number], None]] = []

    # ------------------------------------------------------------------ access
    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __getitem__(self, name: str) -> Number:
        return self._values[name]

    def get(self, name: str, default: Number | None = None) -> Number | None:
        return self._values.get(name, default)

    def names(self) -> list[str]:
        return list(self._order)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def __len__(self) -> int:
        return len(self._order)

    def on_change(self, listener: Callable[[str, Number], None]) -> None:
        self._listeners.append(listener)

    def set(self, name: str, value: Number) -> bool:
        """Set a value (clamped to its range); False if unknown or not a finite number."""
        d = self._defs.get(name)
        if d is None or not math.isfinite(float(value)):
            return False
        new = self._coerce(d, value)
        old = self._values[name]
        self._values[name] = new
        if new != old:
            for listener in self._listeners:
                listener(name, new)
        return True

    @staticmethod
    def _coerce(d: ParamDef, value: Number) -> Number:
        v = float(value)
        if d.min is not None:
            v = max(v, d.min)
        if d.max is not None:
            v = min(v, d.max)
        if d.type == ParamType.REAL32:
            return struct.unpack("<f", struct.pack("<f", v))[0]  # as a float32 would hold it
        lo, hi = _INT_RANGES[d.type]
        return int(min(max(round(v), lo), hi))

    # ------------------------------------------------------------------ wire format
    def encode(self, name: str) -> tuple[float, int]:
        """(param_value float, param_type) for PARAM_VALUE."""
        d = self._defs[name]
        value = self._values[name]
        if d.type == ParamType.REAL32:
            return float(value), int(d.type)
        if self.encoding == ParamEncoding.BYTEWISE:
            raw = struct.pack(_PACK[d.type], int(value)).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0], int(d.type)
        return float(value), int(d.type)

    def decode(self, name: str, wire_value: float, wire_type: int) -> Number | None:
        """Python value of a PARAM_SET for ``name``; None when it cannot be interpreted."""
        d = self._defs.get(name)
        if d is None:
            return None
        try:
            wtype = ParamType(wire_type)
        except ValueError:
            wtype = d.type
        if wtype == ParamType.REAL32:
            return float(wire_value)
        if self.encoding == ParamEncoding.BYTEWISE:
            raw = struct.pack("<f", wire_value)
            fmt = _PACK[wtype]
            return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]
        return int(round(wire_value)) if math.isfinite(wire_value) else None
