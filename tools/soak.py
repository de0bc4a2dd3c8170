#!/usr/bin/env python3
"""Soak: one daemon process flies many consecutive missions on a simulated fleet.

The simulator runs as its own process (``companion sim``), as the autopilots would be other
computers: the daemon's process holds only the daemon, so its memory and its stream are its
own. The missions alternate between a row of ``--vehicles`` PX4 vehicles flying ``--leg`` m
north and flying back (``tools/bench_daemon.py``'s generator); after each the vehicles land
at their goals, PX4 disarms them, and the next mission takes off from there.

Measured per mission and printed:

* the daemon process's resident memory (VmRSS) after the mission, and its growth from the
  second mission to the last (the first one pays for imports and the planner's first build);
* the setpoint stream ON THE WIRE, from the simulator's tlogs (receive stamps) between the
  mission's shared start and ``mission_complete``: achieved rate vs configured, jitter
  |dt - 1/rate| p99; the same from the daemon's tlog (send stamps);
* every vehicle at its goal: the distance of its own position estimate (LOCAL_POSITION_NED;
  the simulator's estimate is its true state, no noise) to the goal when the mission completed.

    python tools/soak.py --vehicles 8 --missions 10

Targets (issue 9): memory flat, rate within 2 %, p99 jitter <= 5 ms at 50 Hz, every mission at
its goals. Exit status 1 if a mission failed or a target was missed. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import numpy as np  # noqa: E402
from bench_daemon import write_mission  # noqa: E402

from companion.daemon import wire_stats  # noqa: E402
from companion.daemon.config import DAEMON_COMPONENT_ID, DaemonConfig, VehicleConfig  # noqa: E402
from companion.daemon.executor import MissionState  # noqa: E402
from companion.daemon.service import Daemon  # noqa: E402
from companion.demo import SIM_DRAG_PER_S  # noqa: E402
from companion.mavlink.ports import free_udp_ports  # noqa: E402
from companion.mission import load_mission  # noqa: E402

RATE_TARGET = 0.02  # |achieved / configured - 1|
JITTER_P99_TARGET_S = 0.005
GOAL_TOLERANCE_M = 0.3
MEMORY_GROWTH_TARGET_MB = 20.0  # second mission to the last


def rss_mb() -> float:
    """This process's resident set size, MB (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


@dataclass
class MissionResult:
    index: int
    name: str
    state: str
    reason: str
    goal_error_m: float  # worst vehicle
    rss_mb: float
    plan_s: float
    wall_s: float
    late_ticks: int
    ticks: int
    max_tracking_m: float
    t0_unix: float | None = None
    t0_mono: float | None = None
    end_unix: float | None = None
    wire: wire_stats.StreamReport | None = None
    sent: wire_stats.StreamReport | None = None

    @property
    def ok(self) -> bool:
        return (
            self.state == MissionState.FINISHED.value
            and not self.reason
            and self.goal_error_m <= GOAL_TOLERANCE_M
        )


def _jitter_p99(report: wire_stats.StreamReport | None) -> float:
    if report is None:
        return float("nan")
    return max(v.jitter.p99 for v in report.vehicles.values())


def start_simulator(mission_path: Path, base_port: int, tlog_dir: Path, log_path: Path) -> subprocess.Popen:
    log = log_path.open("w")
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "sim",
            "--mission",
            str(mission_path),
            "--flavor",
            "px4",
            "--base-port",
            str(base_port),
            "--local-port-base",
            "0",
            "--gcs-port",
            "0",
            "--tlog",
            str(tlog_dir),
            "--quiet",
        ],
        stdout=log,
        stderr=log,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        cwd=ROOT,
    )


def fly_one(daemon: Daemon, mission, index: int, timeout_s: float) -> MissionResult:
    wall0 = time.monotonic()
    run = daemon.fly(mission)
    state = daemon.wait(timeout=timeout_s)
    goal_error = float("inf")
    reason = run.executor.outcome.reason
    if state is MissionState.COMPLETE:
        errors = []
        for r in run.executor.runs.values():
            tel = r.link.snapshot()
            errors.append(
                float(np.linalg.norm(tel.position - r.goal_local))
                if tel.position is not None
                else float("inf")
            )
        goal_error = max(errors)
        run.executor.land()
    state = daemon.wait(states=(MissionState.FINISHED, MissionState.FAILED), timeout=60.0)
    outcome = run.executor.outcome
    result = MissionResult(
        index,
        mission.name,
        state.value,
        reason,
        goal_error,
        rss_mb(),
        run.plan.plan_time_s,
        time.monotonic() - wall0,
        outcome.late_ticks,
        outcome.ticks,
        outcome.max_tracking_error_m,
        outcome.t0_unix,
        outcome.t0_mono,
        outcome.completed_unix,
    )
    return result


def measure_streams(
    results: list[MissionResult],
    sim_tlogs: Path,
    daemon_tlog: Path,
    names: list[str],
    system_ids: dict,
    rate_hz: float,
) -> None:
    received = {n: wire_stats.read_setpoints(sim_tlogs / f"{n}_api.tlog", DAEMON_COMPONENT_ID) for n in names}
    outgoing = wire_stats.read_setpoints(daemon_tlog, DAEMON_COMPONENT_ID)
    sent = {n: [s for s in outgoing if s.target_system == system_ids[n]] for n in names}
    for res in results:
        if res.t0_unix is None or res.end_unix is None:
            continue
        res.wire = wire_stats.stream_report(received, rate_hz, res.t0_unix, res.end_unix, res.t0_mono)
        res.sent = wire_stats.stream_report(sent, rate_hz, res.t0_unix, res.end_unix, res.t0_mono)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--missions", type=int, default=10)
    parser.add_argument("--rate", type=float, default=50.0, help="setpoint_rate_hz (default 50)")
    parser.add_argument("--duration", type=float, default=5.0, help="each flight's streaming part, s")
    parser.add_argument("--leg", type=float, default=8.0, help="m flown north (and back)")
    parser.add_argument("--keep", type=Path, help="keep the logs in this folder")
    parser.add_argument(
        "--switch-interval",
        type=float,
        default=None,
        help="sys.setswitchinterval for the daemon's process, s (default: the daemon's own)",
    )
    args = parser.parse_args(argv)
    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)

    with tempfile.TemporaryDirectory(prefix="soak_") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        out = load_mission(write_mission(work, args.vehicles, args.duration, leg=args.leg))
        back = load_mission(write_mission(work, args.vehicles, args.duration, leg=args.leg, back=True))
        base = free_udp_ports(args.vehicles)
        sim = start_simulator(Path(out.source), base, work / "sim_tlogs", work / "sim.log")
        config = DaemonConfig(
            vehicles=tuple(
                VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", "px4", drag_per_s=SIM_DRAG_PER_S)
                for i, v in enumerate(out.vehicles)
            ),
            log_dir=work / "daemon",
            mission_dir=work,
            setpoint_rate_hz=args.rate,
            source="<soak>",
        )
        results: list[MissionResult] = []
        try:
            with Daemon(config, run_name="soak") as daemon:
                for k in range(args.missions):
                    mission = out if k % 2 == 0 else back
                    res = fly_one(daemon, mission, k + 1, timeout_s=90.0)
                    results.append(res)
                    print(
                        f"mission {k + 1:2d} {mission.name}: {res.state}{' (' + res.reason + ')' if res.reason else ''}"
                        f", worst goal error {res.goal_error_m:.3f} m, RSS {res.rss_mb:.1f} MB, "
                        f"{res.wall_s:.1f} s",
                        file=sys.stderr,
                        flush=True,
                    )
                    if not res.ok:
                        break
                system_ids = {r["vehicle"]: r["system_id"] for r in daemon.events.find("vehicle_origin")}
                daemon_tlog = daemon.tlog_path
        finally:
            sim.send_signal(signal.SIGINT)  # the simulator closes its tlogs on the way out
            try:
                sim.wait(timeout=15)
            except subprocess.TimeoutExpired:
                sim.kill()
        measure_streams(
            results, work / "sim_tlogs", daemon_tlog, [v.name for v in out.vehicles], system_ids, args.rate
        )

    print(
        f"soak: {args.vehicles} PX4 vehicles, {len(results)}/{args.missions} missions, one daemon process, "
        f"{args.rate:g} Hz"
    )
    print(
        f"{'#':>3} {'state':<9} {'goal m':>7} {'RSS MB':>7} {'plan s':>7} {'rate err':>9} "
        f"{'p99 wire':>9} {'p99 sent':>9} {'late':>6} {'track m':>8}"
    )
    for r in results:
        rate = r.wire.worst_rate_error * 100 if r.wire else float("nan")
        print(
            f"{r.index:>3} {r.state:<9} {r.goal_error_m:>7.3f} {r.rss_mb:>7.1f} {r.plan_s:>7.2f} "
            f"{rate:>8.3f}% {_jitter_p99(r.wire) * 1e3:>7.2f}ms {_jitter_p99(r.sent) * 1e3:>7.2f}ms "
            f"{r.late_ticks:>6d} {r.max_tracking_m:>8.2f}"
        )
    flown = [r for r in results if r.wire is not None]
    growth = results[-1].rss_mb - results[1].rss_mb if len(results) >= 2 else float("nan")
    worst_rate = max((r.wire.worst_rate_error for r in flown), default=float("nan"))
    worst_p99 = max((_jitter_p99(r.wire) for r in flown), default=float("nan"))
    checks = {
        f"every mission at its goals (<= {GOAL_TOLERANCE_M} m) and landed": len(results) == args.missions
        and all(r.ok for r in results),
        f"memory growth mission 2 -> {len(results)}: {growth:+.1f} MB (<= {MEMORY_GROWTH_TARGET_MB:g})": growth
        <= MEMORY_GROWTH_TARGET_MB,
        f"rate within {worst_rate * 100:.3f} % (<= {RATE_TARGET * 100:g} %)": worst_rate <= RATE_TARGET,
        f"wire jitter p99 {worst_p99 * 1e3:.2f} ms (<= {JITTER_P99_TARGET_S * 1e3:g} ms)": worst_p99
        <= JITTER_P99_TARGET_S,
    }
    for text, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
