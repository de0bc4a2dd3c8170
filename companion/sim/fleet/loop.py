"""The fleet's single-threaded loop: ``select`` over every link, fixed-step physics on the wall
clock (or in lockstep, :meth:`FleetLoop.advance`), telemetry, and the fault isolation that keeps
one vehicle's bug from stopping the others."""

from __future__ import annotations

import logging
import selectors
import socket
import threading
import time

from companion.mavlink.tlog import TlogWriter

from ..isolation import FaultCounter
from ..vehicle import SimVehicle, VehicleLink
from .stats import FleetStats

log = logging.getLogger("companion.sim")


class FleetLoop:
    """The vehicles, their links and the loop that runs them (see :class:`~.fleet.SimFleet`)."""

    def __init__(self, physics_rate: float, speedup: float, max_catchup: float) -> None:
        self.dt = 1.0 / physics_rate
        self.speedup = float(speedup)
        self.max_catchup = max_catchup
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


def _message_type(msg) -> str:
    try:
        return str(msg.get_type())
    except Exception:  # a message object too broken to name itself
        return type(msg).__name__
