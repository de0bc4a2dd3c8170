#!/usr/bin/env python3
"""Benchmark the daemon's setpoint stream ON THE WIRE, for N simulated vehicles.

For each N: a generated mission (N vehicles in a row 3 m apart east, each flying ``--leg`` m
north at 3 m altitude, minimum time at ``max_speed = leg / --duration``, planned
independently: no separation constraint), a SimFleet (PX4 flavor, one vehicle on the ground below each start,
recording every message it receives to a .tlog) and a Daemon in this process over loopback
UDP. The daemon flies the mission, the vehicles hold, then land.

Measured from the SIMULATOR's tlogs (the receive time of every SET_POSITION_TARGET_LOCAL_NED)
during the FLYING phase, from the daemon's ``mission_start`` t0 to ``mission_complete``:
achieved rate per vehicle vs configured, inter-arrival jitter |dt - 1/rate|, the spread of one
tick's arrivals across vehicles, the spread of the first mission setpoints; from the daemon:
late ticks / ticks (whole run); CPU: the process (daemon + simulator, one process) over the
whole run and during the flight, the executor thread and the simulator thread.

    python tools/bench_daemon.py --vehicles 2 8 --rate 50 --duration 6

A benchmark (prints figures), not a test; ``sitl_tests/test_daemon_stream.py`` asserts.
The figures are as the simulator's select loop sees them: its receive stamps include the
time a datagram waits while the simulator thread runs a physics step (same process, GIL).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.daemon import wire_stats  # noqa: E402
from companion.daemon.config import DAEMON_COMPONENT_ID, DaemonConfig, VehicleConfig  # noqa: E402
from companion.daemon.executor import MissionState  # noqa: E402
from companion.daemon.service import Daemon  # noqa: E402
from companion.mavlink.ports import free_udp_ports  # noqa: E402
from companion.mavlink.setpoint import MASK_TRAJECTORY, MAV_FRAME_LOCAL_NED  # noqa: E402
from companion.mission import load_mission  # noqa: E402
from companion.sim.fleet import mission_specs  # noqa: E402

ORIGIN = (47.397742, 8.545594, 488.0)
FLIGHT_TIMEOUT_S = 60.0  # to COMPLETE (health, arming, takeoff, transfer, flight, settling)
LANDING_TIMEOUT_S = 40.0


def write_mission(
    folder: Path,
    vehicles: int,
    duration: float,
    leg: float = 10.0,
    spacing: float = 3.0,
    altitude: float = 3.0,
    max_thrust_accel: float = 15.0,
    back: bool = False,
) -> Path:
    """A mission YAML (docs/mission_format.md): ``vehicles`` in a row ``spacing`` m apart
    east, each flying ``leg`` m north at ``altitude`` (south, back to the row, with ``back``),
    planned for minimum time (free final time) with ``max_speed = leg / duration``, so the
    flight takes a little over ``duration``.

    Not a fixed final time: a fixed-time plan minimises thrust (the seed's CMETP) and for a
    level leg that means a climb and a ballistic arc (zero thrust), which nothing tracks well.
    """
    max_speed = leg / duration
    name = f"stream_{vehicles}" + ("_back" if back else "")
    north = (leg, 0.0) if back else (0.0, leg)  # start, goal
    lines = [
        f"name: {name}",
        f"origin: {{lat: {ORIGIN[0]}, lon: {ORIGIN[1]}, alt: {ORIGIN[2]}}}",
        "defaults:",
        f"  limits: {{max_speed: {max_speed:.6g}, max_thrust_accel: {max_thrust_accel:g}}}",
        "planner:",
        "  final_time: free",
        "  nodes: 30",
        "vehicles:",
    ]
    for i in range(vehicles):
        east = i * spacing
        lines += [
            f"  - name: v{i}",
            f"    start: {{position: [{north[0]:g}, {east:g}, {-altitude:g}], velocity: [0, 0, 0]}}",
            f"    goal:  {{position: [{north[1]:g}, {east:g}, {-altitude:g}], velocity: [0, 0, 0]}}",
        ]
    path = Path(folder) / f"{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _thread_cpu(native_id: int | None) -> float:
    """CPU seconds (user + system) of one thread of this process, from /proc (Linux)."""
    if native_id is None:
        return math.nan
    try:
        import os

        stat = Path(f"/proc/self/task/{native_id}/stat").read_text()
        fields = stat[stat.rindex(")") + 2 :].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


@dataclass
class FlightResult:
    vehicles: int
    rate_hz: float
    state: str  # the mission's state after the flight (COMPLETE expected)
    final: str  # after landing (FINISHED expected)
    reason: str
    report: wire_stats.StreamReport | None
    ticks: int
    late_ticks: int
    flight_s: float  # mission_start -> mission_complete (or the first fault)
    wall_s: float  # the whole run
    cpu_process: float  # process CPU / wall, whole run (daemon + simulator + this script)
    cpu_process_flight: float  # the same, t0 .. mission_complete
    cpu_executor_flight: float  # executor thread CPU / wall during the flight
    cpu_sim: float  # simulator thread CPU / wall, whole run
    sim_late_steps: int
    plan_time_s: float
    max_tracking_error_m: float
    tracking_limit_m: float
    #: the same figures from the daemon's own tlog (send stamps): what the sender did,
    #: without the receive side's scheduling
    sent: wire_stats.StreamReport | None = None
    setpoints_by_vehicle: dict[str, list[wire_stats.WireSetpoint]] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.state == MissionState.COMPLETE.value


def fly_and_measure(
    mission_path: Path,
    workdir: Path,
    rate_hz: float = 50.0,
    tracking_limit_m: float | None = None,
    flavor: str = "px4",
    land: bool = True,
    verbose: bool = False,
    flight_timeout_s: float = FLIGHT_TIMEOUT_S,
    landing_timeout_s: float = LANDING_TIMEOUT_S,
) -> FlightResult:
    """Fly a mission on a SimFleet with a Daemon (both in this process) and measure the
    setpoint stream from the simulator's tlogs."""
    from companion.sim import SimFleet

    mission = load_mission(mission_path)
    workdir = Path(workdir)
    tlog_dir = workdir / "sim_tlogs"
    origin, specs = mission_specs(mission, flavor)
    base = free_udp_ports(len(specs))
    extra = {} if tracking_limit_m is None else {"tracking_limit_m": tracking_limit_m}
    config = DaemonConfig(
        vehicles=tuple(
            VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", flavor)
            for i, v in enumerate(mission.vehicles)
        ),
        log_dir=workdir / "daemon",
        mission_dir=workdir,
        setpoint_rate_hz=rate_hz,
        hold_then_land_s=3.0,
        source="<bench_daemon>",
        **extra,
    )
    marks: dict[str, tuple] = {}

    def on_event(record) -> None:  # runs in the executor thread for these two events
        # The flight's end: mission_complete, or the first fault (both emitted by the executor).
        key = "end" if record["event"] in ("mission_complete", "fault") else record["event"]
        if key in ("mission_start", "end") and key not in marks:
            marks[key] = (time.monotonic(), time.process_time(), time.thread_time())
        if verbose and record["event"] in (
            "mission_start",
            "mission_complete",
            "fault",
            "landing",
            "plan_ready",
            "mission_ended",
        ):
            fields = {k: v for k, v in record.items() if k not in ("time", "mono", "event")}
            print(f"    {record['event']}: {fields}", file=sys.stderr, flush=True)

    wall0, cpu0 = time.monotonic(), time.process_time()
    with (
        SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin, tlog_dir=tlog_dir) as fleet,
        Daemon(config, run_name="bench") as daemon,
    ):
        daemon.events.subscribe(on_event)
        run = daemon.fly(mission)
        state = daemon.wait(timeout=flight_timeout_s)
        final = state
        if state is MissionState.COMPLETE and land:
            run.executor.land()
            final = daemon.wait(
                states=(MissionState.FINISHED, MissionState.FAILED), timeout=landing_timeout_s
            )
        elif state not in (MissionState.COMPLETE, MissionState.FINISHED, MissionState.FAILED):
            # A fault: the executor holds, then lands after hold_then_land_s.
            final = daemon.wait(
                states=(MissionState.FINISHED, MissionState.FAILED), timeout=landing_timeout_s
            )
        outcome = run.executor.outcome
        ticks, late = outcome.ticks, outcome.late_ticks
        starts = daemon.events.find("mission_start")
        completes = daemon.events.find("mission_complete")
        faults = daemon.events.find("fault")
        sim_stats = fleet.stats
        system_ids = {r["vehicle"]: r["system_id"] for r in daemon.events.find("vehicle_origin")}
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    # The fleet is stopped: its tlogs are closed and complete.
    setpoints = {
        v.name: wire_stats.read_setpoints(tlog_dir / f"{v.name}_api.tlog", DAEMON_COMPONENT_ID)
        for v in mission.vehicles
    }
    report = sent = None
    flight_s = cpu_pf = cpu_ef = math.nan
    if starts:
        t0_unix, t0_mono = starts[0]["t0_unix"], starts[0]["t0_mono"]
        end_unix = completes[0]["time"] if completes else (faults[0]["time"] if faults else None)
        report = wire_stats.stream_report(
            setpoints,
            rate_hz,
            t0_unix,
            end_unix,
            t0_mono,
            expected_mask=MASK_TRAJECTORY,
            expected_frame=MAV_FRAME_LOCAL_NED,
        )
        # Daemon side: its tlog holds every link; a setpoint's target_system names the vehicle.
        outgoing = wire_stats.read_setpoints(daemon.tlog_path, DAEMON_COMPONENT_ID)
        by_target = {
            name: [s for s in outgoing if s.target_system == sid] for name, sid in system_ids.items()
        }
        if len(by_target) == len(setpoints):
            sent = wire_stats.stream_report(
                by_target,
                rate_hz,
                t0_unix,
                end_unix,
                t0_mono,
                expected_mask=MASK_TRAJECTORY,
                expected_frame=MAV_FRAME_LOCAL_NED,
            )
        if "mission_start" in marks and "end" in marks:
            (m0, p0, th0), (m1, p1, th1) = marks["mission_start"], marks["end"]
            flight_s = m1 - m0
            cpu_pf, cpu_ef = (p1 - p0) / flight_s, (th1 - th0) / flight_s
    return FlightResult(
        vehicles=len(mission.vehicles),
        rate_hz=rate_hz,
        state=state.value,
        final=final.value,
        reason=outcome.reason,
        report=report,
        ticks=ticks,
        late_ticks=late,
        flight_s=flight_s,
        wall_s=wall,
        cpu_process=cpu / wall,
        cpu_process_flight=cpu_pf,
        cpu_executor_flight=cpu_ef,
        cpu_sim=(sim_stats.thread_cpu / sim_stats.wall) if sim_stats.wall else math.nan,
        sim_late_steps=sim_stats.late_steps,
        plan_time_s=run.plan.plan_time_s,
        max_tracking_error_m=outcome.max_tracking_error_m,
        tracking_limit_m=config.tracking_limit_m,
        sent=sent,
        setpoints_by_vehicle=setpoints,
    )


# ------------------------------------------------------------------------------ printing
def table(res: FlightResult) -> str:
    r = res.report
    out = [
        f"== {res.vehicles} vehicles @ {res.rate_hz:g} Hz: mission {res.state}"
        f"{' (' + res.reason + ')' if res.reason else ''}, then {res.final}; "
        f"plan {res.plan_time_s:.2f} s, flight {res.flight_s:.2f} s, run {res.wall_s:.1f} s"
    ]
    if r is None:
        out.append("   no mission_start: nothing to measure")
        return "\n".join(out)
    out.append(
        f"   {'vehicle':<8} {'setpoints':>9} {'rate Hz':>9} {'error':>8} {'missing':>7}"
        f"   jitter |dt-1/rate| ms: median / p99 / max"
    )
    for v in r.vehicles.values():
        out.append(
            f"   {v.name:<8} {v.count:>9d} {v.rate_hz:>9.3f} {v.rate_error * 100:>7.3f}% "
            f"{v.missing_ticks:>7d}   {v.jitter.ms()}"
        )
    out.append(
        f"   same-tick spread across vehicles ms (median / p99 / max over {r.spread.n} ticks): "
        f"{r.spread.ms()}"
    )
    out.append(
        f"   first mission setpoints: spread {r.first_spread * 1e3:.3f} ms, "
        f"{'same tick' if r.first_ticks_equal else 'DIFFERENT ticks'} (tick clock: {r.tick_clock})"
    )
    out.append(
        f"   whole flight: {r.all_setpoints} setpoints, non-finite {r.non_finite}, "
        f"type_mask != MASK_TRAJECTORY {r.wrong_mask}, frame != LOCAL_NED {r.wrong_frame}"
    )
    if res.sent is not None:
        s = res.sent
        jit = max(v.jitter.p99 for v in s.vehicles.values())
        jmax = max(v.jitter.max for v in s.vehicles.values())
        out.append(
            f"   send side (daemon tlog): rate within {s.worst_rate_error * 100:.3f} %, jitter p99 "
            f"{jit * 1e3:.2f} ms (max {jmax * 1e3:.2f}), same-tick spread {s.spread.ms()} ms"
        )
    out.append(
        f"   daemon: late ticks {res.late_ticks} / {res.ticks}; max tracking error in flight "
        f"{res.max_tracking_error_m:.2f} m (fault limit {res.tracking_limit_m:g} m)"
    )
    out.append(
        f"   CPU (1.0 = one core): process {res.cpu_process:.2f} whole run, "
        f"{res.cpu_process_flight:.2f} in flight; executor thread {res.cpu_executor_flight:.3f} "
        f"in flight; simulator thread {res.cpu_sim:.2f} (late physics steps {res.sim_late_steps})"
    )
    return "\n".join(out)


def summary_line(results: list[FlightResult]) -> str:
    parts = []
    for res in results:
        r = res.report
        if r is None:
            parts.append(f"{res.vehicles} vehicles: not flown ({res.reason or res.state})")
            continue
        jit = max(v.jitter.p99 for v in r.vehicles.values())
        parts.append(
            f"{res.vehicles} vehicles: rate within {r.worst_rate_error * 100:.2f} %, "
            f"jitter p99 {jit * 1e3:.1f} ms, same-tick spread p99 {r.spread.p99 * 1e3:.2f} ms "
            f"(max {r.spread.max * 1e3:.2f}), {res.late_ticks}/{res.ticks} late ticks, "
            f"CPU {res.cpu_process_flight:.2f} core"
        )
    rate = results[0].rate_hz if results else 0
    return (
        f"Setpoint stream on the wire ({rate:g} Hz, daemon + simulator in one process, "
        f"`tools/bench_daemon.py`): " + "; ".join(parts) + "."
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, nargs="+", default=[2, 8])
    parser.add_argument("--rate", type=float, default=50.0, help="setpoint_rate_hz (default 50)")
    parser.add_argument(
        "--duration",
        type=float,
        default=6.0,
        help="the streaming part, s: each vehicle's max_speed is leg / duration (default 6)",
    )
    parser.add_argument("--leg", type=float, default=10.0, help="distance each vehicle flies north, m")
    parser.add_argument(
        "--tracking-limit",
        type=float,
        default=None,
        help="the daemon's tracking_limit_m (default: DaemonConfig's, 2 m)",
    )
    parser.add_argument(
        "--switch-interval",
        type=float,
        default=None,
        help="sys.setswitchinterval for this process, s (Python's default 0.005)",
    )
    parser.add_argument("--keep", type=Path, help="keep the logs in this folder")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)
    results = []
    for n in args.vehicles:
        with tempfile.TemporaryDirectory(prefix=f"bench_daemon_{n}_") as tmp:
            work = (args.keep / f"n{n}") if args.keep else Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            mission = write_mission(work, n, args.duration, leg=args.leg)
            print(f"flying {n} vehicles ...", file=sys.stderr, flush=True)
            res = fly_and_measure(mission, work, args.rate, args.tracking_limit, verbose=args.verbose)
            results.append(res)
            print(table(res), flush=True)
    print()
    print(summary_line(results))
    return 0 if all(r.completed and r.report is not None for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
