"""The daemon's setpoint stream on the wire: 2 simulated PX4 vehicles, real UDP on loopback.

Flies the benchmark's mission (``tools/bench_daemon.py``: two vehicles 3 m apart, 10 m north
at 3 m, minimum time) with a SimFleet and a Daemon in this process, and checks, from what the
SIMULATOR received (its .tlogs) and what the daemon sent (its .tlog):

* the configured rate is achieved within 2 % during the flight (mission_start t0 to
  mission_complete, or the first fault);
* the first mission setpoints of all vehicles are of the same tick and arrive within 20 ms;
* every SET_POSITION_TARGET_LOCAL_NED is finite, with type_mask MASK_TRAJECTORY in
  MAV_FRAME_LOCAL_NED.

No other timing bound (jitter, spread) is asserted: those are the benchmark's figures.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

from companion.daemon import wire_stats

RATE_HZ = 50.0
DURATION_S = 4.0  # the streaming part (max_speed = 10 m / 4 s)


def _bench():
    path = Path(__file__).resolve().parents[1] / "tools" / "bench_daemon.py"
    name = "companion_tools_bench_daemon"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def test_two_vehicle_stream_on_the_wire(tmp_path):
    bench = _bench()
    mission = bench.write_mission(tmp_path, 2, DURATION_S)
    res = bench.fly_and_measure(mission, tmp_path, RATE_HZ, flight_timeout_s=35.0, landing_timeout_s=15.0)
    r = res.report
    assert r is not None, f"the mission never started: {res.state} {res.reason}"
    context = f"(mission {res.state} {res.reason}; late ticks {res.late_ticks}/{res.ticks})"
    flight = r.window[1] - r.window[0] if r.window[1] is not None else math.nan
    assert flight >= 2.0, f"only {flight:.2f} s of flight to measure {context}"
    for v in r.vehicles.values():
        assert v.count >= 0.9 * flight * RATE_HZ, f"{v.name}: {v.count} setpoints in {flight:.2f} s {context}"
        assert abs(v.rate_error) <= 0.02, (
            f"{v.name}: {v.rate_hz:.3f} Hz vs {RATE_HZ:g} Hz configured {context}"
        )
    assert r.first_ticks_equal, f"first mission setpoints of different ticks {context}"
    assert r.first_spread <= 0.020, f"first mission setpoints {r.first_spread * 1e3:.1f} ms apart {context}"
    # Every setpoint of the whole run, as received and as sent.
    for side, report in (("received", r), ("sent", res.sent)):
        assert report is not None and report.all_setpoints > 0, side
        assert report.non_finite == 0, f"{side}: {report.non_finite} setpoints with non-finite values"
        assert report.wrong_mask == 0, (
            f"{side}: {report.wrong_mask} setpoints with type_mask != MASK_TRAJECTORY"
        )
        assert report.wrong_frame == 0, f"{side}: {report.wrong_frame} setpoints not in MAV_FRAME_LOCAL_NED"
    assert res.sent.all_setpoints == r.all_setpoints, "setpoints lost on loopback"


def _sp(arrival, boot_ms, values=(0.0,) * 11):
    return wire_stats.WireSetpoint(arrival, boot_ms, 1, 191, 1, 1, 0, tuple(values))


def test_wire_stats_on_synthetic_arrivals():
    """The measuring functions on a made-up stream: 3 vehicles, one arriving 1 ms late,
    one tick missing, one NaN."""
    period, t0_unix, t0_mono = 0.02, 1000.0, 50.0
    streams = {}
    for j, name in enumerate("abc"):
        sps = []
        for k in range(-20, 101):  # ticks before t0 are outside the window
            if name == "c" and k == 40:
                continue  # lost
            sent = t0_mono + k * period + 0.0002 * j
            arrival = t0_unix + k * period + 0.0005 + 0.001 * (name == "b")
            values = (math.nan,) + (0.0,) * 10 if (name == "a" and k == 7) else (0.0,) * 11
            sps.append(_sp(arrival, int(sent * 1000) & 0xFFFFFFFF, values))
        streams[name] = sps
    rep = wire_stats.stream_report(
        streams,
        1 / period,
        t0_unix,
        t0_unix + 100 * period + 0.005,
        t0_mono,
        expected_mask=0,
        expected_frame=1,
    )
    assert rep.tick_clock == "time_boot_ms"
    assert rep.vehicles["a"].count == 101 and rep.vehicles["c"].missing_ticks == 1
    assert abs(rep.vehicles["a"].rate_error) < 1e-9
    assert rep.first_ticks_equal and abs(rep.first_spread - 0.001) < 1e-9
    assert rep.spread.n == 100 and abs(rep.spread.max - 0.001) < 1e-9
    assert rep.non_finite == 1 and rep.wrong_mask == 0 and rep.wrong_frame == 0
    assert wire_stats.quantile([1, 2, 3, 4], 0.5) == 2.5


def test_a_tick_sent_late_and_the_next_sent_at_once_are_two_ticks():
    """Seen in one CI run: the executor sent tick 170 nearly a period late and tick 171 at once
    after it (it keeps its grid); by time alone both were tick 171, and the report raised."""
    period, t0_unix, t0_mono = 0.02, 1000.0, 50.0
    sps = []
    for k in range(0, 10):
        late = 0.0197 if k == 4 else 0.0  # tick 4 sent 19.7 ms late: next to tick 5
        sent = t0_mono + k * period + late
        sps.append(_sp(t0_unix + k * period + late + 0.0003, int(sent * 1000), (float(k),) + (0.0,) * 10))
    sps[7], sps[8] = sps[8], sps[7]  # and two that arrived in the other order
    for clock in (t0_mono, None):
        ticks = wire_stats.by_tick(sps, period, t0_unix, clock)
        assert sorted(ticks) == list(range(10))
        assert all(ticks[k].values[0] == k for k in ticks)  # each setpoint on the tick it was sent for
    rep = wire_stats.stream_report({"a": sps}, 1 / period, t0_unix, None, t0_mono)
    assert rep.tick_clock == "time_boot_ms" and rep.vehicles["a"].missing_ticks == 0
