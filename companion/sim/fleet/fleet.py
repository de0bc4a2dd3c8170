"""The fleet's public face: :class:`SimFleet` builds the vehicles from their specs, gives access
to their truth and links, and starts, runs and stops the loop."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from companion.mavlink.impairment import NO_IMPAIRMENT, Impairment
from companion.mavlink.link import UdpLink

from ..environment import NoiseSpec, WindSpec
from ..geo import GeoPoint, LocalProjection
from ..vehicle import SimVehicle, TruthState
from .build import FleetDefaults, build_vehicle
from .loop import FleetLoop, log
from .specs import API_PORT_BASE, DEFAULT_HOME, VehicleSpec

T = TypeVar("T")


class SimFleet(FleetLoop):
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
        super().__init__(physics_rate, speedup, max_catchup)
        self.mission_origin = mission_origin
        defaults = FleetDefaults(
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
        try:
            for i, spec in enumerate(specs):
                vehicle = build_vehicle(i, spec, defaults, self._links, self._tlogs, self._by_name)
                self.vehicles.append(vehicle)
                self._by_name[vehicle.name] = vehicle
        except Exception:
            self._close_links()
            raise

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
