"""A fleet of simulated vehicles served by ONE thread: fixed-step physics, telemetry and
all UDP links multiplexed with ``select`` (no busy waiting).

Ports and ids follow PX4 SITL's multi-vehicle convention. Vehicle ``i`` (0-based):

* system id ``i + 1``, autopilot component 1;
* API / offboard link: sends to ``127.0.0.1:14540+i`` (so MAVSDK's
  ``udpin://0.0.0.0:14540`` sees vehicle 0 with no configuration); bound locally to
  ``14580+i`` by the CLI (ephemeral by default in the Python API);
* ground-station link: sends to ``127.0.0.1:14550`` (all vehicles), bound to ``18570+i``.

Each link answers whoever last sent to it, so a client may also talk first from any port.

Time: simulated time advances by ``dt = 1 / physics_rate`` per step, with steps scheduled
on the wall clock at ``dt / speedup`` (real time by default). Telemetry schedules and all
timeouts (COM_OF_LOSS_T, GUID_TIMEOUT, ...) run on simulated time; link latency is wall time.

Faults: the loop never dies from vehicle code. A message whose handling raises is dropped,
a telemetry stream whose builder (or packing) raises is skipped that tick, a vehicle step
that raises is abandoned for that tick; each is counted in :class:`FleetStats` by kind and
logged once per kind (:mod:`.isolation`), and every other message, stream and vehicle goes
on. The flavors refuse bad input before it gets that far, so the counters stay at zero
unless the simulator has a bug.
"""

from __future__ import annotations

import logging
import math
import random
import selectors
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from companion.mavlink.impairment import NO_IMPAIRMENT, Impairment
from companion.mavlink.link import UdpLink
from companion.mavlink.tlog import TlogWriter

from .ardupilot import ArduPilotVehicle
from .environment import NoiseSpec, WindSpec
from .geo import GeoPoint, LocalProjection, offset
from .isolation import FaultCounter
from .physics import AirframeParams
from .px4 import Px4Vehicle
from .vehicle import SimVehicle, TruthState, VehicleConfig, VehicleLink

log = logging.getLogger("companion.sim")

#: PX4 SITL's default home (Zurich, Irchel park), used when no home is given.
DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)
API_PORT_BASE = 14540  # the vehicle sends its API/offboard link here (+ index)
API_LOCAL_PORT_BASE = 14580  # ... from this local port (+ index), as PX4 SITL does
GCS_PORT = 14550  # the ground-station link goes here (all vehicles)
GCS_LOCAL_PORT_BASE = 18570
FLAVORS = {"px4": Px4Vehicle, "ardupilot": ArduPilotVehicle}

T = TypeVar("T")


@dataclass
class VehicleSpec:
    """What to simulate for one vehicle; unset fields take the fleet's defaults."""

    name: str | None = None
    flavor: str = "px4"
    home: GeoPoint | None = None  # where it stands at start = its local NED origin
    system_id: int | None = None  # default index + 1
    api_port: int | None = None  # UDP port it sends its API link to (default base + i)
    api_local_port: int | None = None  # local port of that link (None = fleet default)
    gcs_port: int | None = None  # None = fleet default; 0 = no GCS link
    gps_delay: float = 0.0  # s of simulated time before GPS fix / home / origin
    yaw_deg: float = 0.0
    params: dict[str, float] = field(default_factory=dict)
    airframe: AirframeParams | None = None
    wind: WindSpec | None = None
    noise: NoiseSpec | None = None
    impairment: Impairment | None = None  # applied to both directions of both links


def mission_specs(mission: Any, flavor: str = "px4") -> tuple[GeoPoint, list[VehicleSpec]]:
    """(mission origin, one VehicleSpec per mission vehicle) for a loaded mission.

    ``mission`` is a :class:`companion.mission.Mission` (from ``load_mission``), read only
    through ``origin``, ``vehicles[i].name`` and ``vehicles[i].start.position``: the simulator
    does not import the mission package. Each vehicle stands ON THE GROUND below its start
    point: its home is the start's north/east offset from the origin, at the origin's
    altitude, so every vehicle has its own home and local NED origin, as real vehicles do.
    """
    origin = mission.origin
    specs = [
        VehicleSpec(
            name=v.name,
            flavor=flavor,
            home=offset(origin, north=float(v.start.position[0]), east=float(v.start.position[1])),
        )
        for v in mission.vehicles
    ]
    return origin, specs


@dataclass
class FleetStats:
    """Loop health, updated by the fleet thread."""

    steps: int = 0
    late_steps: int = 0  # steps that started more than one physics period late
    worst_lateness: float = 0.0  # s, worst start delay of a physics step (the "overrun")
    skipped_steps: int = 0  # steps dropped after falling more than max_catchup behind
    thread_cpu: float = 0.0  # s of CPU used by the fleet thread
    wall: float = 0.0  # s since start
    messages_in: int = 0
    #: step lateness histogram: upper bucket edges in s -> number of steps
    lateness_histogram: dict[float, int] = field(
        default_factory=lambda: {0.001: 0, 0.004: 0, 0.010: 0, 0.050: 0, math.inf: 0}
    )
    #: inbound messages whose handling raised (each one dropped), by message type
    handler_errors: dict[str, int] = field(default_factory=dict)
    #: telemetry messages not sent because building or packing raised, by message name
    telemetry_errors: dict[str, int] = field(default_factory=dict)
    #: vehicle steps (physics, mode logic) that raised, by vehicle name
    step_errors: dict[str, int] = field(default_factory=dict)
    #: link receive / service calls that raised, by link name
    link_errors: dict[str, int] = field(default_factory=dict)

    @property
    def faults(self) -> int:
        """All isolated failures so far (0 on a healthy run)."""
        return sum(
            sum(d.values())
            for d in (self.handler_errors, self.telemetry_errors, self.step_errors, self.link_errors)
        )

    def record_lateness(self, lateness: float) -> None:
        for edge in self.lateness_histogram:
            if lateness <= edge:
                self.lateness_histogram[edge] += 1
                return


class SimFleet:
    """Simulated vehicles in a background thread (or in the caller's, see :meth:`run`).

    Use as a context manager::

        with SimFleet([VehicleSpec(flavor="px4")], api_port_base=24540) as fleet:
            ...  # connect a client to udpin://127.0.0.1:24540
            print(fleet.truth(0).position)
    """

    def __init__(
        self,
        specs: Sequence[VehicleSpec],
        *,
        physics_rate: float = 250.0,
        speedup: float = 1.0,
        api_port_base: int = API_PORT_BASE,
        api_local_port_base: int | None = None,
        gcs_port: int | None = None,
        gcs_local_port_base: int | None = None,
        remote_host: str = "127.0.0.1",
        bind_host: str = "127.0.0.1",
        wind: WindSpec = WindSpec(),
        noise: NoiseSpec = NoiseSpec(),
        impairment: Impairment = NO_IMPAIRMENT,
        spacing: float = 3.0,
        default_home: GeoPoint = DEFAULT_HOME,
        mission_origin: GeoPoint | None = None,
        tlog_dir: str | Path | None = None,
        seed: int = 0,
        max_catchup: float = 0.25,
        follow_sender: str = "first",
    ) -> None:
        if physics_rate < 200.0:
            raise ValueError("physics_rate must be at least 200 Hz")
        if speedup <= 0:
            raise ValueError("speedup must be > 0")
        if not specs:
            raise ValueError("a fleet needs at least one vehicle")
        self.dt = 1.0 / physics_rate
        self.speedup = float(speedup)
        self.max_catchup = max_catchup
        self.mission_origin = mission_origin
        self.stats = FleetStats()
        stats = self.stats
        self._handler_faults = FaultCounter("message handler", stats.handler_errors, log)
        self._telemetry_faults = FaultCounter("telemetry", stats.telemetry_errors, log)
        self._step_faults = FaultCounter("vehicle step", stats.step_errors, log)
        self._link_faults = FaultCounter("link", stats.link_errors, log)
        self.vehicles: list[SimVehicle] = []
        self._by_name: dict[str, SimVehicle] = {}
        self._links: list[tuple[SimVehicle, VehicleLink]] = []
        self._tlogs: list[TlogWriter] = []
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._loop_active = False  # run() is executing in some caller's thread
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self.t = 0.0
        try:
            for i, spec in enumerate(specs):
                self._add_vehicle(
                    i,
                    spec,
                    api_port_base,
                    api_local_port_base,
                    gcs_port,
                    gcs_local_port_base,
                    remote_host,
                    bind_host,
                    wind,
                    noise,
                    impairment,
                    spacing,
                    default_home,
                    tlog_dir,
                    seed,
                    follow_sender,
                )
        except Exception:
            self._close_links()
            raise

    # ------------------------------------------------------------------ construction
    def _add_vehicle(
        self,
        i: int,
        spec: VehicleSpec,
        api_port_base: int,
        api_local_port_base: int | None,
        gcs_port: int | None,
        gcs_local_port_base: int | None,
        remote_host: str,
        bind_host: str,
        wind: WindSpec,
        noise: NoiseSpec,
        impairment: Impairment,
        spacing: float,
        default_home: GeoPoint,
        tlog_dir,
        seed: int,
        follow_sender: str = "first",
    ) -> None:
        flavor = spec.flavor.lower()
        if flavor not in FLAVORS:
            raise ValueError(f"unknown flavor {spec.flavor!r} (px4 or ardupilot)")
        name = spec.name or f"vehicle{i}"
        if name in self._by_name:
            raise ValueError(f"duplicate vehicle name {name!r}")
        home = spec.home or offset(default_home, north=0.0, east=i * spacing)
        cfg = VehicleConfig(
            index=i,
            name=name,
            system_id=spec.system_id or i + 1,
            home=home,
            gps_delay=spec.gps_delay,
            yaw=math.radians(spec.yaw_deg),
            airframe=spec.airframe or AirframeParams(),
            wind=spec.wind or wind,
            noise=spec.noise or noise,
            params=dict(spec.params),
            seed=seed * 1000 + i,
        )
        vehicle = FLAVORS[flavor](cfg)
        imp = spec.impairment or impairment
        rng = random.Random(seed * 7919 + i)
        tlog = None

        def make_link(kind: str, remote_port: int, local_port: int) -> None:
            nonlocal tlog
            if tlog_dir is not None:
                tlog = TlogWriter(Path(tlog_dir) / f"{name}_{kind}.tlog")
                self._tlogs.append(tlog)
            # Packets of one tick share a datagram (as PX4 does on UDP): fewer syscalls.
            link = UdpLink(
                (bind_host, local_port),
                (remote_host, remote_port),
                source_system=cfg.system_id,
                source_component=vehicle.COMPONENT_ID,
                outbound=imp,
                inbound=imp,
                tlog=tlog,
                rng=random.Random(rng.random()),
                name=f"{name}/{kind}",
                batch_bytes=1200,
                follow_sender=follow_sender,
            )
            self._links.append((vehicle, vehicle.add_link(link, kind)))

        api_port = spec.api_port if spec.api_port is not None else api_port_base + i
        api_local = (
            spec.api_local_port
            if spec.api_local_port is not None
            else (api_local_port_base + i if api_local_port_base else 0)
        )
        make_link("api", api_port, api_local)
        g_port = spec.gcs_port if spec.gcs_port is not None else gcs_port
        if g_port:
            g_local = gcs_local_port_base + i if gcs_local_port_base else 0
            make_link("gcs", g_port, g_local)
        self.vehicles.append(vehicle)
        self._by_name[name] = vehicle

    # ------------------------------------------------------------------ access
    def vehicle(self, key: int | str) -> SimVehicle:
        return self.vehicles[key] if isinstance(key, int) else self._by_name[key]

    def truth(self, key: int | str) -> TruthState:
        """A consistent snapshot of one vehicle's true state."""
        with self._lock:
            return self.vehicle(key).truth()

    def mission_position(self, key: int | str):
        """True position in the mission frame (NED from ``mission_origin``), if one is set."""
        if self.mission_origin is None:
            raise ValueError("fleet has no mission origin")
        geo = self.truth(key).geo
        return LocalProjection(self.mission_origin).to_local(geo)

    def call(self, fn: Callable[[SimVehicle], T], key: int | str) -> T:
        """Run ``fn(vehicle)`` inside the simulation lock (e.g. to change wind in a test)."""
        with self._lock:
            return fn(self.vehicle(key))

    def power_cycle(self, key: int | str, downtime_s: float = 3.0) -> None:
        """Reboot one vehicle's autopilot now, in flight or not (see SimVehicle.power_cycle)."""
        self.call(lambda v: v.power_cycle(downtime_s), key)

    def gps_jump(self, key: int | str, offset) -> None:
        """Shift one vehicle's position estimate by ``offset`` (NED, m), see SimVehicle.gps_jump."""
        self.call(lambda v: v.gps_jump(offset), key)

    def api_address(self, key: int | str) -> tuple[str, int]:
        """Local (host, port) of a vehicle's API link, for clients that send first."""
        v = self.vehicle(key)
        return next(vl.link.local_address for vl in v.links if vl.kind == "api")

    def link(self, key: int | str, kind: str = "api") -> UdpLink:
        v = self.vehicle(key)
        return next(vl.link for vl in v.links if vl.kind == kind)

    @property
    def sim_time(self) -> float:
        return self.t

    @property
    def running(self) -> bool:
        """True while the background thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def wait_until(self, predicate: Callable[[SimFleet], bool], timeout: float, poll: float = 0.05) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(self):
                return True
            time.sleep(poll)
        return predicate(self)

    # ------------------------------------------------------------------ lifetime
    def start(self) -> SimFleet:
        if self._thread is not None:
            raise RuntimeError("fleet already started")
        self._thread = threading.Thread(target=self._run_guarded, name="sim-fleet", daemon=True)
        self._thread.start()
        self._started.wait(5.0)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop and release the sockets.

        With a background thread, wait up to ``timeout`` for it; the thread closes the links
        itself when its loop ends, so a thread that is still running after the timeout keeps
        its sockets until it really stops. A fleet that never ran closes them here; a loop
        running in a caller's thread (:meth:`run`) closes them when it returns.
        """
        self._request_stop()
        thread = self._thread
        if thread is not None:
            if thread is not threading.current_thread():
                thread.join(timeout)
                if thread.is_alive():
                    log.warning(
                        "simulator thread still running %.1f s after stop(); its links close when it ends",
                        timeout,
                    )
        elif not self._loop_active:
            self._close_links()
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError("simulator thread failed") from err

    def _request_stop(self) -> None:
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def run(self, stop: threading.Event | None = None) -> None:
        """Run in the calling thread until :meth:`stop` is called or ``stop`` is set."""
        if stop is not None:

            def stop_when_set() -> None:
                stop.wait()
                self._request_stop()

            threading.Thread(target=stop_when_set, daemon=True).start()
        self._loop_active = True
        try:
            self._run()
        finally:
            self._close_links()
            self._loop_active = False

    def __enter__(self) -> SimFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close_links(self) -> None:
        for _, vl in self._links:
            vl.link.close()
        for tlog in self._tlogs:
            tlog.close()
        for s in (self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass

    # ------------------------------------------------------------------ the loop
    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # surfaced by stop()
            log.exception("simulator loop crashed")
            self._error = exc
            self._started.set()
        finally:
            self._close_links()  # the loop's owner closes the sockets, once it is done

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        for vehicle, vl in self._links:
            sel.register(vl.link.fileno(), selectors.EVENT_READ, (vehicle, vl))
        delayed = self._links
        wall_dt = self.dt / self.speedup
        clock = time.monotonic
        t0 = clock()
        cpu0 = time.thread_time()
        step = 0
        stats = self.stats
        self._started.set()
        try:
            while not self._stop.is_set():
                now = clock()
                due = t0 + (step + 1) * wall_dt
                timeout = due - now
                for _, vl in delayed:
                    d = vl.link.next_deadline()
                    if d is not None:
                        timeout = min(timeout, d - now)
                events = sel.select(max(0.0, timeout))
                if events or timeout <= 0:
                    with self._lock:
                        for key, _ in events:
                            if key.data is None:
                                self._drain_wake()
                                continue
                            vehicle, vl = key.data
                            self._receive(vehicle, vl)
                        self._service_delayed_and_flush()
                now = clock()
                if now < due:
                    continue
                lateness = now - due
                if lateness > self.max_catchup:
                    # Far behind (debugger, suspended process): drop the backlog rather
                    # than fast-forwarding physics in a burst.
                    missed = int(lateness / wall_dt)
                    stats.skipped_steps += missed
                    t0 += missed * wall_dt
                    lateness -= missed * wall_dt
                stats.worst_lateness = max(stats.worst_lateness, lateness)
                if lateness > wall_dt:
                    stats.late_steps += 1
                stats.record_lateness(lateness)
                step += 1
                with self._lock:
                    self._physics_step(step)
                if step % 50 == 0:
                    stats.thread_cpu = time.thread_time() - cpu0
                    stats.wall = clock() - t0
        finally:
            stats.thread_cpu = time.thread_time() - cpu0
            stats.wall = clock() - t0
            sel.close()

    def _receive(self, vehicle: SimVehicle, vl: VehicleLink) -> None:
        try:
            msgs = vl.link.receive()
        except Exception as exc:  # the link drops undecodable data itself; belt and braces
            self._link_faults.record(vl.link.name, exc)
            return
        for msg in msgs:
            self._deliver(vehicle, vl, msg)

    def _deliver(self, vehicle: SimVehicle, vl: VehicleLink, msg) -> None:
        """Hand one message to its vehicle; a handler that raises drops only that message."""
        self.stats.messages_in += 1
        try:
            vehicle.handle(msg, vl)
        except Exception as exc:
            self._handler_faults.record(_message_type(msg), exc, vehicle.name)

    def _service_delayed_and_flush(self) -> None:
        for vehicle, vl in self._links:
            if vl.link.next_deadline() is not None:
                try:
                    msgs = vl.link.service()
                except Exception as exc:
                    self._link_faults.record(vl.link.name, exc)
                    continue
                for msg in msgs:
                    self._deliver(vehicle, vl, msg)
        for _, vl in self._links:
            vl.link.flush()  # command ACKs, PARAM_VALUEs ... go out now

    def _physics_step(self, step: int) -> None:
        t = step * self.dt
        self.t = t
        for vehicle in self.vehicles:
            try:
                vehicle.step(t, self.dt)
            except Exception as exc:
                self._step_faults.record(vehicle.name, exc)
        for vehicle in self.vehicles:

            def failed(name: str, exc: Exception, v: SimVehicle = vehicle) -> None:
                self._telemetry_faults.record(name, exc, v.name)

            try:
                vehicle.emit_telemetry(t, failed)
            except Exception as exc:  # the stream schedule itself
                self._telemetry_faults.record("(stream schedule)", exc, vehicle.name)
        for _, vl in self._links:
            vl.link.flush()
        self.stats.steps = step

    # ------------------------------------------------------------------ lockstep
    def advance(self, seconds: float) -> None:
        """Lockstep mode (like PX4's lockstep SITL): without a running loop, read every
        datagram already received, then run ``seconds`` of simulated time at once,
        as fast as the CPU allows, between physics steps reading what arrived meanwhile.

        Simulated time then depends only on these calls, not on the wall clock, so a
        test that sends a setpoint, advances, and reads the result measures the same
        thing on a busy machine as on an idle one (UDP on loopback is delivered by the
        time ``sendto`` returns).
        """
        if self._thread is not None or self._loop_active:
            raise RuntimeError("advance() needs a fleet whose loop is not running")
        steps = int(round(seconds / self.dt))
        with self._lock:
            for _ in range(max(steps, 1)):
                for vehicle, vl in self._links:
                    self._receive(vehicle, vl)
                self._service_delayed_and_flush()
                if steps > 0:
                    self._physics_step(self.stats.steps + 1)

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(64):
                pass
        except (BlockingIOError, OSError):
            pass

    # ------------------------------------------------------------------ description
    def describe(self) -> list[str]:
        """One line per vehicle: name, flavor, ids, home and link addresses."""
        lines = []
        for v in self.vehicles:
            links = ", ".join(
                f"{vl.kind} {vl.link.local_address[0]}:{vl.link.local_address[1]} -> "
                + (f"{vl.link.remote[0]}:{vl.link.remote[1]}" if vl.link.remote is not None else "none")
                for vl in v.links
            )
            h = v.cfg.home
            lines.append(
                f"{v.name}: {v.FLAVOR} sysid {v.system_id} home {h.lat:.7f},{h.lon:.7f},{h.alt:.1f} | {links}"
            )
        return lines


def _message_type(msg) -> str:
    try:
        return str(msg.get_type())
    except Exception:  # a message object too broken to name itself
        return type(msg).__name__
