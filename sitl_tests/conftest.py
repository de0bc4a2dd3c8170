"""Shared fixtures for the simulator SITL tests: real UDP on loopback, no mocks.

* ``free_port_block(n)``: n consecutive free UDP ports (tests never use 14540/14550, so they
  can run while a user's simulator or PX4 SITL is up, and test files do not collide).
* ``make_fleet``: start a :class:`companion.sim.SimFleet` whose vehicles send to a free
  port block; stopped at teardown.
* :class:`MavClient`: a plain pymavlink ground station listening where a vehicle sends
  (``udpin``), with a reader thread that keeps the latest message of every type.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil: speak MAVLink 2

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from companion.mavlink.modes import Px4Mode  # noqa: E402
from companion.mavlink.ports import free_udp_ports  # noqa: E402
from companion.mavlink.setpoint import LocalSetpoint, type_mask_for  # noqa: E402
from companion.sim import SimFleet  # noqa: E402

NAN = float("nan")


def wait_for(predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``predicate()`` until it holds or ``timeout`` (s) passes; its last answer."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return bool(predicate())


def free_port_block(n: int = 1) -> int:
    """First of ``n`` consecutive UDP ports that are free right now (above 20000)."""
    return free_udp_ports(n)


class MavClient:
    """A pymavlink GCS on ``udpin:127.0.0.1:port`` with a background reader."""

    def __init__(
        self, port: int, source_system: int = 245, source_component: int = 190, target_system: int = 1
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            dialect="ardupilotmega",
            source_system=source_system,
            source_component=source_component,
        )
        self.target_system = target_system
        self.latest: dict[str, object] = {}
        self.history: dict[str, deque] = defaultdict(lambda: deque(maxlen=2000))
        self.counts: dict[str, int] = defaultdict(int)
        self.acks: list = []
        self.statustexts: list[str] = []
        self.param_values: dict[str, object] = {}
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._thread = threading.Thread(target=self._reader, daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ reading
    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            if msg is None:
                continue
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                continue
            if msg.get_srcSystem() != self.target_system and mtype != "COMMAND_ACK":
                continue
            now = time.monotonic()
            with self._cv:
                self.latest[mtype] = msg
                self.history[mtype].append((now, msg))
                self.counts[mtype] += 1
                if mtype == "COMMAND_ACK":
                    self.acks.append((now, msg))
                elif mtype == "STATUSTEXT":
                    self.statustexts.append(msg.text)
                elif mtype == "PARAM_VALUE":
                    self.param_values[msg.param_id] = msg
                self._cv.notify_all()

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.1))
            return True

    def wait_message(
        self,
        mtype: str,
        timeout: float = 5.0,
        condition: Callable[[object], bool] = lambda m: True,
        after: float | None = None,
    ):
        """The first ``mtype`` message received after ``after`` (monotonic time, default:
        now) that satisfies ``condition``, or None. Pass the time taken *before* sending a
        request, so that a fast reply cannot slip in before the wait starts."""
        since = time.monotonic() if after is None else after
        found = []

        def check() -> bool:
            matches = []
            for t, m in reversed(self.history[mtype]):  # newest first, stop at ``since``
                if t < since:
                    break
                if condition(m):
                    matches.append(m)
            if matches:
                found.append(matches[-1])  # the earliest one
            return bool(matches)

        return found[0] if self.wait_for(check, timeout) else None

    def count_over(self, mtype: str, seconds: float) -> int:
        start = self.counts[mtype]
        time.sleep(seconds)
        return self.counts[mtype] - start

    def heartbeat(self, timeout: float = 5.0):
        if not self.wait_for(lambda: "HEARTBEAT" in self.latest, timeout):
            raise AssertionError("no HEARTBEAT from the vehicle")
        return self.latest["HEARTBEAT"]

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat().base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int:
        return self.heartbeat().custom_mode

    def wait_heartbeat_where(self, predicate: Callable[[object], bool], timeout: float = 5.0):
        return self.wait_message("HEARTBEAT", timeout, predicate)

    # ------------------------------------------------------------------ sending
    def send(self, msg) -> None:
        with self._send_lock:
            self.conn.mav.send(msg)

    def command(
        self, command: int, *params: float, timeout: float = 3.0, target_component: int = 1
    ) -> int | None:
        """COMMAND_LONG; returns the ACK result (None if no ACK arrived)."""
        p = list(params) + [0.0] * (7 - len(params))
        n_before = len(self.acks)
        self.send(mav.MAVLink_command_long_message(self.target_system, target_component, command, 0, *p))
        result: list[int] = []

        def check() -> bool:
            for _, ack in self.acks[n_before:]:
                if ack.command == command and ack.get_srcSystem() == self.target_system:
                    result.append(ack.result)
                    return True
            return False

        return result[0] if self.wait_for(check, timeout) else None

    def request(self, command: int, mtype: str, *params: float, timeout: float = 3.0):
        """Send a command that makes the vehicle send ``mtype``; (ACK result, message)."""
        before = self.counts[mtype]
        result = self.command(command, *params, timeout=timeout)
        got = self.wait_for(lambda: self.counts[mtype] > before, 1.0)
        return result, (self.latest[mtype] if got else None)

    def set_position_target(
        self,
        position=(NAN, NAN, NAN),
        velocity=(NAN, NAN, NAN),
        acceleration=(NAN, NAN, NAN),
        yaw: float = 0.0,
        frame: int = mav.MAV_FRAME_LOCAL_NED,
    ) -> None:
        sp = LocalSetpoint(
            position=tuple(position), velocity=tuple(velocity), acceleration=tuple(acceleration), yaw=yaw
        )
        z = [0.0 if not math.isfinite(c) else c for c in (*position, *velocity, *acceleration)]
        self.send(
            mav.MAVLink_set_position_target_local_ned_message(
                int(time.monotonic() * 1000) & 0xFFFFFFFF,
                self.target_system,
                1,
                frame,
                type_mask_for(sp),
                *z,
                yaw if math.isfinite(yaw) else 0.0,
                0.0,
            )
        )

    def param_set(
        self, name: str, value: float, ptype: int = mav.MAV_PARAM_TYPE_REAL32, timeout: float = 3.0
    ):
        self.param_values.pop(name, None)
        self.send(mav.MAVLink_param_set_message(self.target_system, 1, name.encode(), value, ptype))
        ok = self.wait_for(lambda: name in self.param_values, timeout)
        return self.param_values[name] if ok else None

    def param_get(self, name: str, timeout: float = 3.0):
        self.param_values.pop(name, None)
        self.send(mav.MAVLink_param_request_read_message(self.target_system, 1, name.encode(), -1))
        ok = self.wait_for(lambda: name in self.param_values, timeout)
        return self.param_values[name] if ok else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


@pytest.fixture
def make_fleet():
    """Factory: ``make_fleet(specs, **SimFleet kwargs) -> (fleet, port_base)``."""
    fleets: list[SimFleet] = []

    def factory(specs, **kwargs):
        base = free_port_block(len(specs))
        kwargs.setdefault("api_port_base", base)
        fleet = SimFleet(specs, **kwargs).start()
        fleets.append(fleet)
        return fleet, base

    yield factory
    for fleet in fleets:
        fleet.stop()


@pytest.fixture
def clients():
    """Factory for MavClients, closed at teardown."""
    made: list[MavClient] = []

    def factory(port: int, **kwargs) -> MavClient:
        c = MavClient(port, **kwargs)
        made.append(c)
        return c

    yield factory
    for c in made:
        c.close()


# ---------------------------------------------------------------------- PX4 helpers
#: Parameters that shorten PX4 takeoffs and landings in tests.
FAST = {"MPC_TKO_SPEED": 3.0, "MIS_TAKEOFF_ALT": 3.0, "MPC_LAND_SPEED": 2.0}


def px4_mode(name: str) -> int:
    return Px4Mode.from_name(name).custom_mode


def set_mode(client: MavClient, name: str) -> int:
    """DO_SET_MODE to a PX4 mode by name (``OFFBOARD``, ``AUTO.LOITER`` ...); ACK result."""
    m = Px4Mode.from_name(name)
    return client.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, m.main, m.sub)


def wait_truth(fleet: SimFleet, index: int, predicate, timeout: float) -> bool:
    return fleet.wait_until(lambda f: predicate(f.truth(index)), timeout)


def first_truth(fleet: SimFleet, index: int, predicate, timeout: float, poll: float = 0.002):
    """The first TruthState (polled every ``poll`` s) that satisfies ``predicate``, or None.
    Its ``time`` is the simulator clock, for timing events without wall-clock jitter."""
    deadline = time.monotonic() + timeout
    while True:
        s = fleet.truth(index)
        if predicate(s):
            return s
        if time.monotonic() >= deadline:
            return None
        time.sleep(poll)


def vehicle_attr(fleet: SimFleet, index: int, fn):
    """Read something off the vehicle object under the simulation lock."""
    return fleet.call(fn, index)


def takeoff(client: MavClient, fleet: SimFleet, index: int = 0, height: float = 3.0) -> None:
    """Arm and take off a PX4 vehicle (MIS_TAKEOFF_ALT = height) until it holds.

    PX4's takeoff spools up (COM_SPOOLUP_TIME 1 s) and ramps its climb rate up over
    MPC_TKO_RAMP_T (3 s) before climbing at MPC_TKO_SPEED, hence the generous wait."""
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == mav.MAV_RESULT_ACCEPTED
    assert wait_truth(
        fleet, index, lambda s: s.mode == "AUTO.LOITER" and s.position[2] < -(height - 0.2), 12.0
    )


class SetpointStreamer:
    """Streams a fixed position setpoint at ``rate`` Hz from a thread until stopped."""

    def __init__(self, client: MavClient, position, rate: float) -> None:
        self.client, self.position, self.period = client, position, 1.0 / rate
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.client.set_position_target(self.position, (0.0, 0.0, 0.0), yaw=0.0)
            self._stop.wait(self.period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


# ---------------------------------------------------------------------- lockstep
class Lockstep:
    """A fleet in lockstep (``SimFleet.advance``, no background loop) and a MavClient on
    vehicle ``index``: simulated time moves only when the test says so, so what the test
    measures does not depend on how busy the machine is. Messages still travel over real
    loopback UDP (a datagram is in the receiver's queue when ``sendto`` returns)."""

    def __init__(self, fleet: SimFleet, client: MavClient) -> None:
        self.fleet, self.client = fleet, client

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG, one loop iteration, then its ACK result."""
        c = self.client
        n = len(c.acks)
        p = list(params) + [0.0] * (7 - len(params))
        c.send(mav.MAVLink_command_long_message(c.target_system, 1, command, 0, *p))
        self.fleet.advance(0.02)
        assert c.wait_for(lambda: any(a.command == command for _, a in c.acks[n:]), 2.0), (
            f"no COMMAND_ACK for {command}"
        )
        return next(a.result for _, a in c.acks[n:] if a.command == command)

    def set_mode(self, name: str) -> int:
        m = Px4Mode.from_name(name)
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, m.main, m.sub)

    def sync(self, timeout: float = 5.0) -> None:
        """Wait (wall clock) until the client has read the telemetry up to about now in
        simulated time, so a burst of simulated seconds cannot overflow its socket."""
        sim_ms = self.fleet.sim_time * 1000.0 - 250.0
        c = self.client
        assert c.wait_for(
            lambda: "ATTITUDE" in c.latest and c.latest["ATTITUDE"].time_boot_ms >= sim_ms, timeout
        ), "the client fell behind the lockstep simulation"

    def wait_message(self, mtype: str, condition=lambda m: True, sim_timeout: float = 2.0):
        """Advance until the client has received a matching ``mtype`` sent from now on."""
        since = time.monotonic()
        deadline = self.fleet.sim_time + sim_timeout
        while self.fleet.sim_time < deadline:
            self.fleet.advance(0.05)
            self.sync()
            m = self.client.wait_message(mtype, 0.02, condition, after=since)
            if m is not None:
                return m
        return self.client.wait_message(mtype, 0.5, condition, after=since)

    def advance_until(self, predicate, sim_timeout: float, step: float = 0.02, index: int = 0):
        """Advance until ``predicate(truth)``; the TruthState, or None after sim_timeout."""
        deadline = self.fleet.sim_time + sim_timeout
        while self.fleet.sim_time < deadline:
            self.fleet.advance(step)
            self.sync()
            s = self.fleet.truth(index)
            if predicate(s):
                return s
        return None

    def takeoff_px4(self, height: float) -> None:
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == mav.MAV_RESULT_ACCEPTED
        assert self.advance_until(lambda s: s.mode == "AUTO.LOITER" and s.position[2] < -(height - 0.2), 20.0)


#: Lockstep runs many simulated seconds in a fraction of one: at PX4's onboard rates the
#: telemetry of one advance() could overflow the client's UDP receive buffer (and take a
#: COMMAND_ACK with it). Lockstep clients ask for these at 10 Hz, as any client may.
_FAST_STREAMS = (
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
)


def throttle_telemetry(ls: Lockstep) -> None:
    sock = ls.client.conn.port
    try:  # room for a burst (root may exceed net.core.rmem_max)
        sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 8 << 20)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    for msg_id in _FAST_STREAMS:
        assert ls.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100_000) == mav.MAV_RESULT_ACCEPTED


@pytest.fixture
def lockstep():
    """Factory: ``lockstep(specs, index=0, **SimFleet kwargs) -> Lockstep`` (vehicle
    ``index``'s client); the fleet is not started, tests drive it with ``advance``."""
    made: list[tuple] = []

    def factory(specs, index: int = 0, **kwargs) -> Lockstep:
        base = free_port_block(len(specs))
        kwargs.setdefault("api_port_base", base)
        fleet = SimFleet(specs, **kwargs)
        client = MavClient(base + index, target_system=index + 1)
        made.append((fleet, client))
        fleet.advance(1.0)
        client.heartbeat()
        ls = Lockstep(fleet, client)
        throttle_telemetry(ls)
        return ls

    yield factory
    for fleet, client in made:
        client.close()
        fleet.stop()
