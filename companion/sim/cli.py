"""``companion sim``: run simulated vehicles until SIGINT / SIGTERM.

    companion sim [--vehicles N | --mission MISSION.yaml] [--flavor px4|ardupilot] [options]

Vehicle i (0-based) gets system id i+1 and sends its API / offboard link to
127.0.0.1:14540+i (from local port 14580+i) and its ground-station link to 127.0.0.1:14550
(from 18570+i), like PX4 SITL. See docs/sim.md.

Exit codes: 0 clean shutdown, 1 could not start (e.g. a port in use), 2 bad usage / input.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence

from companion.mavlink.impairment import Impairment
from companion.stop_signal import StopSignal

from .environment import NoiseSpec, WindSpec
from .fleet import (
    API_LOCAL_PORT_BASE,
    API_PORT_BASE,
    DEFAULT_HOME,
    FLAVORS,
    GCS_LOCAL_PORT_BASE,
    GCS_PORT,
    SimFleet,
    VehicleSpec,
    mission_specs,
)
from .geo import GeoPoint


class UsageError(ValueError):
    pass


class BadMission(Exception):
    """The --mission file was refused by the mission loader; str() is its problem lines."""


def _load_mission(path: str):
    """The mission at ``path``, read by THE mission loader (:func:`companion.mission.load_mission`:
    the daemon's schema, YAML 1.2 rules, size limit and ``FILE:LINE: FIELD: REASON`` messages).

    Imported here, only for ``--mission``: the simulator itself needs no mission, and the
    mission package brings numpy and the mission schema's scvx settings with it (no cvxpy, no
    planner)."""
    from companion.mission import MissionError, load_mission

    try:
        return load_mission(path)
    except MissionError as err:
        raise BadMission(str(err)) from None  # already one escaped line per problem


def _floats(text: str, n: Sequence[int], what: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if len(values) not in n:
        raise UsageError(f"{what}: expected {' or '.join(map(str, n))} numbers, got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="companion sim",
        description="Simulated PX4 / ArduPilot quadcopters, one MAVLink UDP endpoint each. "
        "Runs until Ctrl-C / SIGTERM.",
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--vehicles",
        type=int,
        default=None,
        metavar="N",
        help="number of vehicles (default 1), placed in a row",
    )
    which.add_argument(
        "--mission",
        metavar="MISSION.yaml",
        help="one vehicle per mission vehicle, on the ground below its start",
    )
    p.add_argument(
        "--flavor", default="px4", help="px4 or ardupilot; a comma list assigns flavors to vehicles in turn"
    )
    _port_options(p)
    _placement_options(p)
    _environment_options(p)
    _simulation_options(p)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    return p


def _port_options(p: argparse.ArgumentParser) -> None:
    """Where each vehicle's links go (PX4 SITL's port convention)."""
    ports = p.add_argument_group("ports (PX4 SITL convention)")
    ports.add_argument(
        "--base-port",
        type=int,
        default=API_PORT_BASE,
        help="vehicle i sends its API link to BASE+i (default %(default)s)",
    )
    ports.add_argument(
        "--local-port-base",
        type=int,
        default=API_LOCAL_PORT_BASE,
        help="... from local port BASE+i; 0 = any (default %(default)s)",
    )
    ports.add_argument(
        "--gcs-port",
        type=int,
        default=GCS_PORT,
        help="ground-station link target; 0 = none (default %(default)s)",
    )
    ports.add_argument(
        "--gcs-local-port-base",
        type=int,
        default=GCS_LOCAL_PORT_BASE,
        help="local port base of the GCS links; 0 = any (default %(default)s)",
    )
    ports.add_argument("--host", default="127.0.0.1", help="address the vehicles send to")
    ports.add_argument("--bind", default="127.0.0.1", help="address the vehicles bind to")


def _placement_options(p: argparse.ArgumentParser) -> None:
    """Where the vehicles stand."""
    place = p.add_argument_group("placement")
    place.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        help=f"home of vehicle 0 (default {DEFAULT_HOME.lat},{DEFAULT_HOME.lon},"
        f"{DEFAULT_HOME.alt}); others are --spacing m east of it",
    )
    place.add_argument("--spacing", type=float, default=3.0, help="m between vehicles (east)")


def _environment_options(p: argparse.ArgumentParser) -> None:
    """Wind, navigation noise and link impairments."""
    env = p.add_argument_group("environment and impairments")
    env.add_argument("--wind", metavar="N,E,D", help="mean wind velocity, m/s (NED)")
    env.add_argument("--gust", type=float, default=0.0, help="gust standard deviation, m/s")
    env.add_argument(
        "--noise", metavar="POS[,VEL]", help="navigation estimate error std: position m [, velocity m/s]"
    )
    env.add_argument("--loss", type=float, default=0.0, help="packet loss probability per link")
    env.add_argument("--latency", type=float, default=0.0, help="one-way latency, s")
    env.add_argument("--jitter", type=float, default=0.0, help="latency std deviation, s")
    env.add_argument("--duplicate", type=float, default=0.0, help="probability a datagram arrives twice")
    env.add_argument(
        "--reorder",
        type=float,
        default=0.0,
        help="probability a datagram is held back 50 ms (later ones overtake it)",
    )
    env.add_argument(
        "--gps-delay", type=float, default=0.0, help="seconds until GPS fix (no home / arming refused before)"
    )
    env.add_argument(
        "--manual-control",
        action="store_true",
        help="PX4: a pilot's RC is connected, sticks centred (position/altitude modes can run; "
        "without it offboard loss falls back to RTL, as in PX4 SITL without a joystick)",
    )


def _simulation_options(p: argparse.ArgumentParser) -> None:
    """Speed, physics rate, parameters, logs and duration."""
    sim = p.add_argument_group("simulation")
    sim.add_argument("--speedup", type=float, default=1.0, help="x real time (default 1)")
    sim.add_argument("--physics-rate", type=float, default=250.0, help="Hz, >= 200")
    sim.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set an autopilot parameter on every vehicle (repeatable)",
    )
    sim.add_argument("--tlog", metavar="DIR", help="record every link to DIR/<name>_<link>.tlog")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many seconds (default: run until signalled)",
    )


def _specs_from_args(args: argparse.Namespace) -> tuple[list[VehicleSpec], GeoPoint | None]:
    flavors = [f.strip().lower() for f in args.flavor.split(",") if f.strip()]
    for f in flavors:
        if f not in FLAVORS:
            raise UsageError(f"--flavor: unknown flavor {f!r} (px4 or ardupilot)")
    params = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"--param: expected NAME=VALUE, got {item!r}")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--param {name}: not a number: {value!r}") from None
    origin = None
    if args.mission:
        origin, specs = mission_specs(_load_mission(args.mission))
    else:
        n = 1 if args.vehicles is None else args.vehicles
        if n < 1 or n > 250:
            raise UsageError("--vehicles: expected 1..250")
        specs = [VehicleSpec() for _ in range(n)]
    for i, spec in enumerate(specs):
        spec.flavor = flavors[i % len(flavors)]
        spec.params = dict(params)
        spec.gps_delay = args.gps_delay
        spec.manual_control = args.manual_control
    return specs, origin


def _stop(fleet: SimFleet, log: logging.Logger) -> bool:
    """Stop the fleet; True if its thread had crashed (the traceback is already logged)."""
    try:
        fleet.stop()
    except RuntimeError as exc:
        log.error("%s: %r", exc, exc.__cause__)
        return True
    return False


def _fleet_from_args(args: argparse.Namespace) -> SimFleet:
    """The SimFleet the options describe (raises BadMission, ValueError or OSError)."""
    specs, origin = _specs_from_args(args)
    home = DEFAULT_HOME
    if args.home:
        lat, lon, alt = _floats(args.home, (3,), "--home")
        home = GeoPoint(lat, lon, alt)
    wind = WindSpec(
        mean=tuple(_floats(args.wind, (3,), "--wind")) if args.wind else (0.0, 0.0, 0.0),
        gust_std=args.gust,
    )
    noise = NoiseSpec()
    if args.noise:
        nv = _floats(args.noise, (1, 2), "--noise")
        noise = NoiseSpec(position_std=nv[0], velocity_std=nv[1] if len(nv) > 1 else 0.0)
    impairment = Impairment(
        loss=args.loss,
        latency=args.latency,
        jitter=args.jitter,
        duplicate=args.duplicate,
        reorder=args.reorder,
    )
    return SimFleet(
        specs,
        physics_rate=args.physics_rate,
        speedup=args.speedup,
        api_port_base=args.base_port,
        api_local_port_base=args.local_port_base or None,
        gcs_port=args.gcs_port or None,
        gcs_local_port_base=args.gcs_local_port_base or None,
        remote_host=args.host,
        bind_host=args.bind,
        wind=wind,
        noise=noise,
        impairment=impairment,
        spacing=args.spacing,
        default_home=home,
        mission_origin=origin,
        tlog_dir=args.tlog,
        seed=args.seed,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        fleet = _fleet_from_args(args)
    except BadMission as exc:
        print(exc, file=sys.stderr)
        return 2
    except ValueError as exc:  # UsageError, bad parameter names ...
        print(f"companion sim: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(
            f"companion sim: cannot open UDP endpoints: {exc} (is another simulator or "
            f"PX4 SITL running? try --local-port-base 0)",
            file=sys.stderr,
        )
        return 1
    log = logging.getLogger("companion.sim")
    if _run(fleet, args, log):
        return 1
    _report(fleet, log)
    return 0


def _run(fleet: SimFleet, args: argparse.Namespace, log: logging.Logger) -> bool:
    """Run the fleet until SIGINT/SIGTERM, --duration or its own end; True if it crashed."""
    stop = StopSignal().install()
    try:
        fleet.start()
        for line in fleet.describe():
            log.info("%s", line)
        log.info(
            "simulating %d vehicle(s) at %.0f Hz, %.3gx real time; Ctrl-C to stop",
            len(fleet.vehicles),
            args.physics_rate,
            args.speedup,
        )
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set() and fleet.running:
            if deadline is not None and time.monotonic() >= deadline:
                break
            stop.wait(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))
        if stop.signum is not None:
            log.info("signal %d: shutting down", stop.signum)
    finally:
        crashed = _stop(fleet, log)
        stop.restore()
    return crashed


def _report(fleet: SimFleet, log: logging.Logger) -> None:
    """The run's statistics, and its isolated faults if there were any."""
    st = fleet.stats
    log.info(
        "stopped after %.1f s: %d physics steps, worst step lateness %.1f ms, fleet thread CPU %.0f%%",
        st.wall,
        st.steps,
        st.worst_lateness * 1e3,
        100.0 * st.thread_cpu / max(st.wall, 1e-9),
    )
    if st.faults:  # isolated failures (each logged once when it first happened)
        log.warning(
            "isolated faults: handlers %s, telemetry %s, vehicle steps %s, links %s",
            st.handler_errors,
            st.telemetry_errors,
            st.step_errors,
            st.link_errors,
        )


if __name__ == "__main__":  # python -m companion.sim.cli
    sys.exit(main())
