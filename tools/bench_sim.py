#!/usr/bin/env python3
"""Benchmark the built-in simulator: N vehicles in one process, in real time, on one core.

The fleet runs in this process (one thread for all vehicles, as ``companion sim`` does).
A separate client process plays the companion computer for every vehicle: it arms, takes
off, streams 50 Hz position/velocity/acceleration setpoints along a circle in OFFBOARD
(PX4) or GUIDED (ArduPilot), and counts the telemetry it receives.

Reported: CPU share of the simulator process (process CPU time / wall time, 1.0 = one core)
and of its fleet thread, physics steps achieved vs due, the worst lateness of a physics
step ("overrun") and how many steps started more than one period late, telemetry sent and
received per vehicle, and the tracking error of the circle.

    python tools/bench_sim.py --vehicles 10 --duration 20
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import selectors
import socket
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.mavlink.ports import free_udp_ports  # noqa: E402
from companion.sim import SimFleet, VehicleSpec  # noqa: E402

NAN = float("nan")


def _host_jitter(seconds: float, period: float = 0.004) -> tuple[float, int]:
    """Worst wake-up lateness of an empty select() loop: the host's own timing noise."""
    sel = selectors.DefaultSelector()
    a, b = socket.socketpair()
    sel.register(a, selectors.EVENT_READ)
    t0 = time.monotonic()
    k, worst, late = 0, 0.0, 0
    while time.monotonic() - t0 < seconds:
        k += 1
        due = t0 + k * period
        while (now := time.monotonic()) < due:
            sel.select(due - now)
        lateness = time.monotonic() - due
        worst = max(worst, lateness)
        late += lateness > period
    sel.close()
    a.close()
    b.close()
    return worst, late


def client_process(base: int, n: int, flavor: str, duration: float, fly_at: float, result_queue) -> None:
    """Companion-computer stand-in for every vehicle (runs in its own process)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from companion.mavlink.modes import PX4_OFFBOARD, CopterMode
    from companion.mavlink.setpoint import MASK_POS_VEL_ACC

    class Sink:
        def write(self, b):
            pass

    sel = selectors.DefaultSelector()
    socks, mavs, addrs = [], [], [None] * n
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, i)
        socks.append(s)
        m = mav.MAVLink(Sink(), srcSystem=245, srcComponent=190)
        m.robust_parsing = True
        mavs.append(m)
    counts = [Counter() for _ in range(n)]
    last_pos = [None] * n
    errors = [[] for _ in range(n)]

    def send(i, msg):
        if addrs[i] is not None:
            socks[i].sendto(msg.pack(mavs[i]), addrs[i])

    def command(i, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        send(i, mav.MAVLink_command_long_message(i + 1, 1, cmd, 0, *p))

    radius, speed = 5.0, 2.0
    omega = speed / radius
    t0 = time.monotonic()
    phase = "wait"
    next_sp = 0.0
    center = [None] * n
    while True:
        now = time.monotonic() - t0
        if now > duration:
            break
        for key, _ in sel.select(0.005):
            i = key.data
            while True:
                try:
                    data, addr = socks[i].recvfrom(65535)
                except BlockingIOError:
                    break
                addrs[i] = addr
                for msg in mavs[i].parse_buffer(data) or []:
                    mtype = msg.get_type()
                    counts[i][mtype] += 1
                    if mtype == "LOCAL_POSITION_NED":
                        last_pos[i] = (msg.x, msg.y, msg.z)
        if phase == "wait" and now > 1.0 and all(a is not None for a in addrs):
            for i in range(n):
                if flavor == "ardupilot":
                    command(i, mav.MAV_CMD_DO_SET_MODE, 1, int(CopterMode.GUIDED))
                command(i, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if flavor == "ardupilot":
                    command(i, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 3.0)
                else:
                    command(i, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
            phase = "takeoff"
        if phase in ("takeoff", "stream", "fly") and now > fly_at - 2.0 and phase == "takeoff":
            for i in range(n):
                p = last_pos[i] or (0.0, 0.0, -2.5)
                center[i] = (p[0] - radius, p[1], p[2])
            phase = "stream"
            t_stream = now
        if phase in ("stream", "fly") and now >= next_sp:
            next_sp = now + 0.02  # 50 Hz
            t = max(0.0, now - fly_at) if phase == "fly" else 0.0
            for i in range(n):
                c = center[i]
                ang = omega * t
                pos = (c[0] + radius * math.cos(ang), c[1] + radius * math.sin(ang), c[2])
                vel = (
                    (-speed * math.sin(ang), speed * math.cos(ang), 0.0)
                    if phase == "fly"
                    else (0.0, 0.0, 0.0)
                )
                acc = (
                    (-speed * omega * math.cos(ang), -speed * omega * math.sin(ang), 0.0)
                    if phase == "fly"
                    else (0.0, 0.0, 0.0)
                )
                send(
                    i,
                    mav.MAVLink_set_position_target_local_ned_message(
                        int(now * 1000), i + 1, 1, 1, MASK_POS_VEL_ACC, *pos, *vel, *acc, 0.0, 0.0
                    ),
                )
                if phase == "fly" and t > 3.0 and last_pos[i] is not None:
                    errors[i].append(math.dist(last_pos[i], pos))
            if phase == "stream" and now - t_stream > 1.5:
                for i in range(n):
                    if flavor == "px4":
                        command(i, mav.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main, 0)
                phase = "fly"
    result_queue.put(
        {
            "counts": [dict(c) for c in counts],
            "errors": [statistics.fmean(e) if e else NAN for e in errors],
            "wall": time.monotonic() - t0,
        }
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--duration", type=float, default=20.0, help="wall seconds")
    ap.add_argument("--flavor", default="px4", choices=["px4", "ardupilot"])
    ap.add_argument("--no-gcs", action="store_true", help="API links only (no GCS links)")
    ap.add_argument("--physics-rate", type=float, default=250.0)
    args = ap.parse_args(argv)

    baseline_worst, baseline_late = _host_jitter(3.0)
    n = args.vehicles
    base = free_udp_ports(n)
    gcs_base = free_udp_ports(1)
    gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a GCS that just listens
    gcs_sink.bind(("127.0.0.1", gcs_base))
    gcs_sink.setblocking(False)
    fleet = SimFleet(
        [VehicleSpec(flavor=args.flavor) for _ in range(n)],
        api_port_base=base,
        gcs_port=None if args.no_gcs else gcs_base,
        physics_rate=args.physics_rate,
    )
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    fly_at = 8.0
    proc = ctx.Process(
        target=client_process, args=(base, n, args.flavor, args.duration, fly_at, queue), daemon=True
    )
    proc.start()

    cpu0, wall0 = time.process_time(), time.monotonic()
    fleet.start()
    gcs_bytes = 0
    try:
        end = wall0 + args.duration
        while time.monotonic() < end:
            time.sleep(0.05)
            try:
                while True:
                    gcs_bytes += len(gcs_sink.recv(65535))
            except BlockingIOError:
                pass
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        stats = fleet.stats
        sent = [sum(vl.link.stats.messages_out for vl in v.links) for v in fleet.vehicles]
        datagrams = [sum(vl.link.stats.datagrams_out for vl in v.links) for v in fleet.vehicles]
        modes = [v.mode_name for v in fleet.vehicles]
    finally:
        fleet.stop()
    result = queue.get(timeout=30)
    proc.join(10)
    gcs_sink.close()

    steps_due = stats.wall * args.physics_rate
    print(
        f"simulator benchmark: {n} {args.flavor} vehicles, {args.duration:.0f} s wall, "
        f"physics {args.physics_rate:.0f} Hz, GCS links {'off' if args.no_gcs else 'on'}"
    )
    print(f"  host: {os.cpu_count()} CPUs, Python {sys.version.split()[0]}")
    print(
        f"  CPU share of the simulator process: {cpu / wall:.1%} of one core "
        f"(fleet thread alone {stats.thread_cpu / stats.wall:.1%})"
    )
    print(
        f"  physics steps: {stats.steps} done / {steps_due:.0f} due "
        f"({stats.steps / stats.wall:.1f} Hz achieved), skipped {stats.skipped_steps}"
    )
    print(
        f"  worst physics-step lateness (overrun): {stats.worst_lateness * 1e3:.2f} ms; "
        f"steps more than one period ({1e3 / args.physics_rate:.0f} ms) late: "
        f"{stats.late_steps} ({stats.late_steps / max(stats.steps, 1):.2%})"
    )
    rates = [s / wall for s in sent]
    hist = stats.lateness_histogram
    edges = ["<=1 ms", "1-4 ms", "4-10 ms", "10-50 ms", ">50 ms"]
    print(
        "  step lateness histogram: "
        + ", ".join(f"{label} {count}" for label, count in zip(edges, hist.values()))
    )
    print(
        f"  host scheduling jitter with no load (empty 4 ms select loop, 3 s): worst "
        f"{baseline_worst * 1e3:.1f} ms, {baseline_late} wake-ups > 4 ms late"
    )
    print(
        f"  telemetry sent per vehicle: {statistics.fmean(rates):.0f} msg/s "
        f"(min {min(rates):.0f}, max {max(rates):.0f}) in "
        f"{statistics.fmean(d / wall for d in datagrams):.0f} datagrams/s"
    )
    counts = result["counts"]
    cw = result["wall"]
    for name in (
        "HEARTBEAT",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "SYS_STATUS",
        "POSITION_TARGET_LOCAL_NED",
    ):
        per = [c.get(name, 0) / cw for c in counts]
        print(f"  received by the client, {name:<26} {statistics.fmean(per):6.1f} Hz (min {min(per):.1f})")
    total = [sum(c.values()) / cw for c in counts]
    print(
        f"  received by the client, all API-link messages {statistics.fmean(total):6.0f} /s "
        f"per vehicle; GCS link {gcs_bytes / wall / 1024:.0f} KiB/s in total"
    )
    errs = [e for e in result["errors"] if e == e]
    if errs:
        print(
            f"  circle tracking (r 5 m, 2 m/s, pos+vel+acc at 50 Hz), mean error per "
            f"vehicle: {statistics.fmean(errs):.3f} m (worst {max(errs):.3f} m), measured "
            f"on the received LOCAL_POSITION_NED, so it includes the telemetry's age"
        )
    print(f"  final modes: {Counter(modes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
