"""The daemon's setpoint stream as measured on the wire (from the receiver's .tlog).

Used by ``tools/bench_daemon.py`` (figures) and ``sitl_tests/test_daemon_stream.py``
(assertions). Reading a tlog needs pymavlink; everything else here is pure arithmetic on
arrival times, so it can be checked without a network.

Definitions (``period = 1 / rate``):

* **tick** of a setpoint: the executor's tick it was sent on, ``k`` in ``t0 + k * period``
  (``t0``: the mission's shared start, on the tick grid). It is read from the message itself:
  the daemon stamps ``time_boot_ms`` with its ``time.monotonic()`` in ms at send time, and a
  tick is sent within one period of its grid time, so ``k = floor((boot_ms + 1 ms - t0_mono)
  / period)``. Without that clock (``t0_mono`` None) the tick is the nearest grid point to the
  arrival time, which is right as long as latency + lateness stays under half a period. A
  tick sent nearly a period late and the next one sent right after it look like one tick by
  time: :func:`by_tick` gives the earlier one the tick before.
* **achieved rate** of one vehicle: ``(n - 1) / (last - first arrival)`` within the window.
* **jitter**: ``|dt - period|`` over consecutive arrivals of one vehicle.
* **tick spread**: for each tick every vehicle received, the latest minus the earliest arrival.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

SETPOINT_TYPE = "SET_POSITION_TARGET_LOCAL_NED"
_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")


@dataclass(frozen=True)
class WireSetpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as recorded by the receiver."""

    arrival: float  # Unix s: the receiver's .tlog stamp
    time_boot_ms: int
    src_system: int
    src_component: int
    target_system: int
    frame: int
    type_mask: int
    values: tuple  # x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate

    @property
    def finite(self) -> bool:
        return all(math.isfinite(v) for v in self.values)


def read_setpoints(tlog_path, src_component: int | None = None) -> list[WireSetpoint]:
    """Every SET_POSITION_TARGET_LOCAL_NED in a .tlog (one record per message), in file order;
    only those from ``src_component`` if given (the daemon is 191)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    out: list[WireSetpoint] = []
    conn = mavutil.mavlink_connection(str(tlog_path), robust_parsing=True)
    try:
        while True:
            msg = conn.recv_match(type=SETPOINT_TYPE)
            if msg is None:
                break
            if src_component is not None and msg.get_srcComponent() != src_component:
                continue
            out.append(
                WireSetpoint(
                    float(msg._timestamp),
                    int(msg.time_boot_ms),
                    msg.get_srcSystem(),
                    msg.get_srcComponent(),
                    int(msg.target_system),
                    int(msg.coordinate_frame),
                    int(msg.type_mask),
                    tuple(float(getattr(msg, f)) for f in _FIELDS),
                )
            )
    finally:
        conn.close()
    return out


# ------------------------------------------------------------------------------ pure figures
def quantile(values: Sequence[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default); NaN for no values."""
    xs = sorted(values)
    if not xs:
        return math.nan
    pos = q * (len(xs) - 1)
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


@dataclass(frozen=True)
class Summary:
    """median / p99 / max of a set of non-negative values (s), and how many."""

    n: int
    median: float
    p99: float
    max: float

    @classmethod
    def of(cls, values: Iterable[float]) -> Summary:
        xs = list(values)
        return cls(len(xs), quantile(xs, 0.5), quantile(xs, 0.99), max(xs) if xs else math.nan)

    def ms(self) -> str:
        return f"{self.median * 1e3:.2f} / {self.p99 * 1e3:.2f} / {self.max * 1e3:.2f}"


def in_window(setpoints: Sequence[WireSetpoint], start: float, end: float | None) -> list[WireSetpoint]:
    return [s for s in setpoints if s.arrival >= start and (end is None or s.arrival <= end)]


def achieved_rate(arrivals: Sequence[float]) -> float:
    if len(arrivals) < 2 or arrivals[-1] <= arrivals[0]:
        return math.nan
    return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])


def jitter(arrivals: Sequence[float], period: float) -> list[float]:
    return [abs((b - a) - period) for a, b in zip(arrivals, arrivals[1:])]


def _sent(sp: WireSetpoint, t0_mono: float) -> float:
    """The daemon's monotonic send time of a setpoint, s (time_boot_ms, modulo 2**32 ms,
    unwrapped next to t0)."""
    diff_ms = (sp.time_boot_ms - int(t0_mono * 1000)) % (1 << 32)
    if diff_ms >= 1 << 31:
        diff_ms -= 1 << 32
    return int(t0_mono * 1000) / 1000.0 + diff_ms / 1000.0


def tick_of(sp: WireSetpoint, period: float, t0_unix: float, t0_mono: float | None) -> int:
    """The executor tick a setpoint was sent on, from its own time alone (see module
    docstring; :func:`by_tick` settles the one case this cannot)."""
    if t0_mono is None:
        return int(round((sp.arrival - t0_unix) / period))
    return int(math.floor((_sent(sp, t0_mono) + 0.001 - t0_mono) / period + 1e-9))


def by_tick(
    setpoints: Sequence[WireSetpoint], period: float, t0_unix: float, t0_mono: float | None
) -> dict[int, WireSetpoint]:
    """tick -> setpoint for one vehicle.

    A tick sent late by nearly a period is followed at once by the next, on time (the executor
    keeps its grid): the two are sent microseconds apart, and by their time alone both are the
    later tick (seen in one CI run: arrivals 33 us apart on one tick). The executor sends its
    ticks in order, one setpoint each, so the setpoints are put in order of their tick by time
    (and their time within it), and the ticks assigned from the last back: each its own tick,
    or one below the next setpoint's if that is earlier."""

    def when(sp: WireSetpoint) -> float:
        return _sent(sp, t0_mono) if t0_mono is not None else sp.arrival

    timed = sorted(
        ((tick_of(sp, period, t0_unix, t0_mono), when(sp), sp) for sp in setpoints), key=lambda e: e[:2]
    )
    out: dict[int, WireSetpoint] = {}
    below = math.inf
    for k, _, sp in reversed(timed):
        k = int(min(k, below - 1))
        out[k], below = sp, k
    return out


def tick_spreads(ticks: dict[str, dict[int, WireSetpoint]]) -> dict[int, float]:
    """tick -> max - min arrival over vehicles, for the ticks every vehicle received."""
    names = list(ticks)
    if not names:
        return {}
    common = set.intersection(*(set(ticks[n]) for n in names))
    return {
        k: max(ticks[n][k].arrival for n in names) - min(ticks[n][k].arrival for n in names)
        for k in sorted(common)
    }


@dataclass
class VehicleStream:
    name: str
    count: int
    rate_hz: float
    rate_error: float  # relative: achieved / configured - 1
    jitter: Summary
    missing_ticks: int  # ticks in [first, last] of the window that never arrived
    first_arrival: float
    first_tick: int


@dataclass
class StreamReport:
    rate_hz: float
    window: tuple  # (start, end) Unix s
    vehicles: dict[str, VehicleStream]
    spread: Summary  # same-tick spread across vehicles
    first_spread: float  # spread of the first mission setpoints (arrival times)
    first_ticks_equal: bool  # every vehicle's first mission setpoint is of the same tick
    tick_clock: str  # "time_boot_ms" or "arrival"
    all_setpoints: int  # over the whole flight, not just the window
    non_finite: int
    wrong_mask: int
    wrong_frame: int
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def worst_rate_error(self) -> float:
        return max((abs(v.rate_error) for v in self.vehicles.values()), default=math.nan)


def stream_report(
    setpoints: dict[str, Sequence[WireSetpoint]],
    rate_hz: float,
    t0_unix: float,
    end_unix: float | None,
    t0_mono: float | None = None,
    expected_mask: int | None = None,
    expected_frame: int | None = None,
) -> StreamReport:
    """Figures for the stream between ``t0_unix`` (the mission's shared start; a setpoint
    arriving up to half a period before it still counts) and ``end_unix``."""
    period = 1.0 / rate_hz
    start = t0_unix - period / 2
    windows = {n: in_window(sps, start, end_unix) for n, sps in setpoints.items()}
    clock = "time_boot_ms" if t0_mono is not None else "arrival"
    ticks = {n: by_tick(w, period, t0_unix, t0_mono) for n, w in windows.items()}
    vehicles = {}
    for n, w in windows.items():
        arrivals = [s.arrival for s in w]
        rate = achieved_rate(arrivals)
        ks = sorted(ticks[n])
        vehicles[n] = VehicleStream(
            n,
            len(w),
            rate,
            rate / rate_hz - 1 if math.isfinite(rate) else math.nan,
            Summary.of(jitter(arrivals, period)),
            (ks[-1] - ks[0] + 1 - len(ks)) if ks else 0,
            arrivals[0] if arrivals else math.nan,
            ks[0] if ks else 0,
        )
    firsts = [v.first_arrival for v in vehicles.values()]
    everything = [s for sps in setpoints.values() for s in sps]
    return StreamReport(
        rate_hz=rate_hz,
        window=(start, end_unix),
        vehicles=vehicles,
        spread=Summary.of(tick_spreads(ticks).values()),
        first_spread=(max(firsts) - min(firsts)) if firsts else math.nan,
        first_ticks_equal=len({v.first_tick for v in vehicles.values()}) == 1,
        tick_clock=clock,
        all_setpoints=len(everything),
        non_finite=sum(not s.finite for s in everything),
        wrong_mask=0 if expected_mask is None else sum(s.type_mask != expected_mask for s in everything),
        wrong_frame=0 if expected_frame is None else sum(s.frame != expected_frame for s in everything),
    )
