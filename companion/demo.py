"""`companion demo`: the main job end to end on this machine, headless.

Starts one simulated vehicle per mission vehicle (each on the ground below its start point,
so each has its own home and its own local NED origin), starts the daemon with a config that
points at them over loopback UDP, uploads the mission as a ground station does (`companion
upload --start`: MAVLink FTP, MAV_CMD_MISSION_START), follows it, lands it (MAV_CMD_NAV_LAND),
and then measures the
flight from the telemetry the daemon recorded: planned final time, SCvx iterations, plan time,
flight time, worst tracking error, worst rod-length error, minimum obstacle clearance. It
writes into one folder: the .tlog, the event log, and PNG plots.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.daemon.config import DaemonConfig, VehicleConfig
from companion.daemon.executor import MissionState
from companion.daemon.flight_report import flight_report, read_tracks, summary_lines
from companion.daemon.service import Daemon
from companion.mavlink.ports import free_udp_ports
from companion.mission import GeoPoint, Mission, MissionError, load_mission
from companion.upload import DaemonSession, UploadFailed, upload_mission

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
DEFAULT_MISSION = Path(__file__).resolve().parent.parent / "mission_configs" / "rod_around_pillar.yaml"


def _sim_drag() -> float:
    from companion.sim import AirframeParams

    return AirframeParams().drag


#: The simulated airframe's linear drag (PX4 SIH's), given to the daemon as a real airframe's
#: identified drag would be (config `drag_per_s`).
SIM_DRAG_PER_S = _sim_drag()
#: The demo's limits on each stage (s): generous against the ~25 s a flight takes.
LANDING_TIMEOUT_S = 45.0


def _progress(record) -> None:
    event = record["event"]
    if event == "vehicle_phase":
        print(f"  {record['vehicle']}: {record['phase']}", file=sys.stderr, flush=True)
    elif event in ("mission_start", "mission_complete", "fault", "landing", "plan_ready", "plan_rejected"):
        fields = {k: v for k, v in record.items() if k not in ("time", "mono", "event")}
        print(f"{event}: {fields}", file=sys.stderr, flush=True)


def run_demo(mission_path: Path, flavor: str, out: Path) -> int:
    try:
        mission = load_mission(mission_path)
    except MissionError as err:
        print(err, file=sys.stderr)
        return EXIT_BAD_INPUT
    from companion.sim import SimFleet
    from companion.sim.fleet import mission_specs

    out.mkdir(parents=True, exist_ok=True)
    origin, specs = mission_specs(mission, flavor)
    base = free_udp_ports(len(specs))
    gcs_port = free_udp_ports(1)
    config = _demo_config(mission, flavor, base, gcs_port, out)
    ground_url = f"udpin:127.0.0.1:{gcs_port}"
    print(
        f"demo: {mission.name} on {len(specs)} simulated {flavor} vehicle(s), output in {out}/",
        file=sys.stderr,
    )
    with (
        SimFleet(specs, api_port_base=base, gcs_port=0, mission_origin=origin) as _fleet,
        Daemon(config, run_name="flight") as daemon,
    ):
        # The ground station's path: upload by MAVLink FTP, MISSION_START, follow, then land.
        try:
            upload_mission(mission_path, ground_url, start=True, key=None)
            completed = True
        except UploadFailed as err:
            print(f"demo: {err}", file=sys.stderr)
            completed = False
        run = daemon.current
        if run is None:
            return EXIT_FAILED
        if completed:
            land_over_mavlink(ground_url)
        final = daemon.wait(states=(MissionState.FINISHED, MissionState.FAILED), timeout=LANDING_TIMEOUT_S)
        outcome = run.executor.outcome
        state = run.executor.state
    _report(daemon, mission, run, out, completed, final, outcome.reason or state.value)
    return EXIT_OK if completed and final is MissionState.FINISHED else EXIT_FAILED


def _demo_config(mission, flavor: str, base: int, gcs_port: int, out: Path) -> DaemonConfig:
    """The daemon's configuration for the demo: one loopback link per simulated vehicle, the
    ground link, logs and missions under ``out``."""
    return DaemonConfig(
        vehicles=tuple(
            VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", flavor, drag_per_s=SIM_DRAG_PER_S)
            for i, v in enumerate(mission.vehicles)
        ),
        gcs=f"udpout:127.0.0.1:{gcs_port}",
        log_dir=out,
        mission_dir=out / "missions",
        hold_then_land_s=3.0,
        source="<demo>",
    )


def _report(daemon, mission, run, out: Path, completed: bool, final, why_not: str) -> None:
    """The summary (printed and written to summary.txt) and the flight plots."""
    lines = [
        f"mission {mission.name}: {'completed' if completed else 'NOT completed: ' + why_not}"
        f", {'landed' if final is MissionState.FINISHED else 'not landed'}",
        f"plan: final time {run.plan.final_time:.3f} s, {run.plan.iterations} SCvx iterations, "
        f"plan time {run.plan.plan_time_s * 1e3:.0f} ms",
    ]
    measured = _measure(daemon, mission, run)
    if measured is not None:
        report, tracks = measured
        lines += summary_lines(report)
        from companion.plots import write_flight_plots

        for path in write_flight_plots(mission, run.plan.trajectories, tracks, report, out):
            print(f"wrote {path}", file=sys.stderr)
    lines += [f"tlog: {daemon.tlog_path}", f"events: {daemon.events_path}"]
    text = "\n".join(lines)
    print(text)
    (out / "summary.txt").write_text(text + "\n")


def land_over_mavlink(url: str) -> None:
    """MAV_CMD_NAV_LAND to the daemon, as a ground station sends it."""
    session = DaemonSession(url, None, lambda s: print(s, file=sys.stderr, flush=True))
    try:
        session.find_daemon()
        for _ in range(3):
            session.command(mav.MAV_CMD_NAV_LAND)
            event = session.next_event(1.0)
            while event is not None and not (event[0] == "ack" and event[1].command == mav.MAV_CMD_NAV_LAND):
                event = session.next_event(1.0)
            if event is not None:
                return
    finally:
        session.close()


def _measure(daemon: Daemon, mission: Mission, run):
    """(report, tracks): the flight measured from the tlog, between the shared start and the
    mission's end (complete, or the first fault); None if it never started."""
    events = daemon.events
    starts = events.find("mission_start")
    if not starts:
        return None
    ends = events.find("mission_complete") or events.find("fault")
    system_ids = {r["vehicle"]: r["system_id"] for r in events.find("vehicle_origin")}
    origins = {r["vehicle"]: GeoPoint(**r["origin"]) for r in events.find("vehicle_origin")}
    tracks = read_tracks(
        daemon.tlog_path,
        system_ids,
        mission.origin,
        starts[0]["t0_unix"],
        origins=origins,
        t_end_unix=ends[0]["time"] if ends else None,
    )
    return flight_report(mission, run.plan.trajectories, tracks), tracks


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="companion demo", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--mission", type=Path, default=DEFAULT_MISSION, help="mission YAML (default: %(default)s)"
    )
    parser.add_argument("--flavor", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--out", type=Path, help="output folder (default: ./demo-YYYYmmdd-HHMMSS)")
    args = parser.parse_args(argv)
    out = args.out or Path(time.strftime("demo-%Y%m%d-%H%M%S"))
    return run_demo(args.mission, args.flavor, out)
