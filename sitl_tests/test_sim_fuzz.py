"""Hostile input at simulated PX4 and ArduPilot vehicles over real UDP (issue 9, simulator).

A hostile-input probe found that one MAVLink message could stop the whole simulator (an
exception in any handler or telemetry builder ended the fleet thread), that out-of-range
command parameters were accepted and then broke telemetry packing, and that a PX4 setpoint
with only x set flew past MPC_XY_VEL_MAX. These tests throw garbage, malformed packets,
every command with hostile parameters and hostile setpoints at a PX4 and an ArduPilot
vehicle and check what must hold whatever arrives:

* the loop survives (no stored thread error) and isolates faults (FleetStats counters),
  but bad input is refused before it can fault: the counters stay at zero;
* every vehicle still sends HEARTBEAT afterwards;
* every reported LOCAL_POSITION_NED / GLOBAL_POSITION_INT is finite and in range, and the
  true state never goes NaN;
* the true speed stays within the autopilot's limits: MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP/DN
  (ArduPilot: the controller's WPNAV-derived limits) for position / velocity setpoints,
  and, for setpoints that carry an acceleration, the envelope the tilt and thrust limits
  allow -- neither PX4 nor ArduPilot applies MPC_ACC_* / a speed limit to an offboard
  acceleration (PX4-Autopilot issues #18033, #18855), and the simulator does what they do.

Hypothesis runs derandomized (fixed examples, no example database) so CI is reproducible;
the byte-level fuzz uses a seeded ``random.Random``. Flights run in lockstep
(``SimFleet.advance``) so the timing does not depend on how busy the machine is.
"""

from __future__ import annotations

import logging
import math
import random
import socket
import struct
import time

import pytest
from conftest import FAST, NAN, Lockstep, MavClient, free_port_block, throttle_telemetry
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode
from companion.sim import SimFleet, VehicleSpec
from companion.sim import telemetry as sim_telemetry
from companion.sim.physics import GRAVITY, AirframeParams
from companion.sim.wire import F32_MAX, message_id

ACCEPTED, DENIED = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
FAILED = mav.MAV_RESULT_FAILED

#: Derandomized: the same examples on every run (and no .hypothesis database written).
FUZZ = settings(
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

#: Values that broke or could break something: non-finite, float32 extremes, ids just out
#: of range, a latitude of 300 ...
EXTREMES = [
    NAN,
    math.inf,
    -math.inf,
    F32_MAX,
    -F32_MAX,
    1.4e-45,
    -1.0,
    0.0,
    1.0,
    0.5,
    2.0,
    65535.0,
    65536.0,
    float(1 << 24),
    1e10,
    -1e10,
    300.0,
    -300.0,
    90.0,
    180.5,
]
#: Float32-representable hostile floats (pymavlink packs '<f': anything wider cannot be
#: sent). 21196 (the force magic) is left out: a forced disarm in the air is a legitimate
#: kill, and a falling vehicle says nothing about the autopilot's speed limits.
hostile_float = st.one_of(st.sampled_from(EXTREMES), st.floats(width=32)).filter(lambda x: x != 21196.0)
hostile_int32 = st.one_of(
    st.sampled_from([0, 1, -1, 900_000_000, 1_800_000_001, 2**31 - 1, -(2**31)]),
    st.integers(-(2**31), 2**31 - 1),
)

#: Every command either flavor handles, and a sample of ones neither does.
HANDLED = [
    mav.MAV_CMD_COMPONENT_ARM_DISARM,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_NAV_LOITER_UNLIM,
    mav.MAV_CMD_DO_SET_MODE,
    mav.MAV_CMD_DO_REPOSITION,
    mav.MAV_CMD_DO_SET_HOME,
    mav.MAV_CMD_MISSION_START,
    mav.MAV_CMD_DO_CHANGE_SPEED,
    mav.MAV_CMD_REQUEST_MESSAGE,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mav.MAV_CMD_REQUEST_PROTOCOL_VERSION,
]
UNHANDLED = [
    mav.MAV_CMD_DO_SET_SERVO,
    mav.MAV_CMD_PREFLIGHT_CALIBRATION,
    mav.MAV_CMD_GET_HOME_POSITION,
    mav.MAV_CMD_DO_FLIGHTTERMINATION,
    0,
    65535,
]
GLOBAL_FRAMES = [
    mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_LOCAL_NED,
]

_POS_BITS = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_VEL_BITS = _POS_BITS << 3
_ACC_BITS = _POS_BITS << 6
_YAW_BITS = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


# ---------------------------------------------------------------------- rig
class Rig:
    """A lockstep fleet (the tests use a PX4 as system 1 and an ArduPilot as system 2), a
    MavClient on each vehicle, fast telemetry throttled to 10 Hz as the lockstep fixture
    does, and conftest's Lockstep helpers per vehicle."""

    def __init__(self, specs) -> None:
        base = free_port_block(len(specs))
        self.fleet = SimFleet(specs, api_port_base=base)
        self.clients = [MavClient(base + i, target_system=i + 1) for i in range(len(specs))]
        self.fleet.advance(1.0)
        self.ls = [Lockstep(self.fleet, c) for c in self.clients]
        for ls in self.ls:
            ls.client.heartbeat()
            throttle_telemetry(ls)

    def advance(self, seconds: float) -> None:
        self.fleet.advance(seconds)
        for ls in self.ls:
            ls.sync()

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.fleet.stop()


@pytest.fixture
def rig():
    made = []

    def factory(specs) -> Rig:
        r = Rig(specs)
        made.append(r)
        return r

    yield factory
    for r in made:
        r.close()


#: A low-drag airframe (a 1.5 kg quad is near 0.3 1/s; SIH's default is 1): with SIH's
#: drag the tilt limit alone caps the speed near 10 m/s, below MPC_XY_VEL_MAX, and a
#: missing velocity limit would go unnoticed (the probe saw 47 m/s).
SLIPPERY = AirframeParams(drag=0.25)
PX4_SPEC = VehicleSpec(
    flavor="px4", airframe=SLIPPERY, params={**FAST, "COM_DISARM_LAND": -1.0, "COM_DISARM_PRFLT": -1.0}
)
AP_SPEC = VehicleSpec(flavor="ardupilot", airframe=SLIPPERY, params={"DISARM_DELAY": 0})


def takeoff_px4(ls: Lockstep) -> None:
    ls.takeoff_px4(3.0)


def takeoff_ardupilot(ls: Lockstep, index: int, height: float = 5.0) -> None:
    assert (
        ls.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
        == ACCEPTED
    )
    assert ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert ls.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, height) == ACCEPTED
    assert ls.advance_until(lambda s: s.position[2] < -(height - 0.5), 20.0, index=index)


# ---------------------------------------------------------------------- invariants
def speed_limits(fleet: SimFleet, index: int, with_acceleration: bool):
    """(horizontal, up, down) speed bounds of vehicle ``index`` now.

    Without acceleration setpoints: the controller's velocity limits (PX4: MPC_XY_VEL_MAX,
    MPC_Z_VEL_MAX_UP/DN). With them: what the tilt and thrust limits allow against the
    airframe's linear drag -- full thrust at the tilt limit horizontally, full thrust
    against gravity upwards, free fall downwards."""

    def read(v):
        return v.controller.gains, v.airframe

    gains, air = fleet.call(read, index)
    if not with_acceleration:
        return gains.vel_max_xy, gains.vel_max_up, gains.vel_max_down
    t_max = gains.thr_max * GRAVITY / gains.hover_thrust
    return (t_max * math.sin(gains.tilt_max) / air.drag, (t_max - GRAVITY) / air.drag, GRAVITY / air.drag)


def check_state(fleet: SimFleet, index: int, with_acceleration: bool, what: str) -> None:
    s = fleet.truth(index)
    for name in ("position", "velocity", "acceleration"):
        assert all(math.isfinite(c) for c in getattr(s, name)), f"{what}: {name} {s}"
    assert math.isfinite(s.roll) and math.isfinite(s.pitch) and math.isfinite(s.yaw), s
    assert fleet.stats.faults == 0, (what, fleet.stats)
    if not s.armed:
        return
    xy, up, down = speed_limits(fleet, index, with_acceleration)
    vx, vy, vz = s.velocity
    margin = lambda limit: limit * 1.15 + 0.3  # noqa: E731 -- PID overshoot, integration
    assert math.hypot(vx, vy) <= margin(xy), f"{what}: horizontal {math.hypot(vx, vy):.2f}"
    assert -vz <= margin(up), f"{what}: climbing at {-vz:.2f} m/s"
    assert vz <= margin(down), f"{what}: descending at {vz:.2f} m/s"


def _received(client: MavClient, mtype: str):
    with client._cv:  # the reader thread appends under this condition's lock
        return [m for _, m in client.history[mtype]]


def check_telemetry(client: MavClient) -> None:
    """What the client received: finite local positions and setpoints, global positions on
    the globe (at least one of each kind must have arrived)."""
    local = _received(client, "LOCAL_POSITION_NED")
    glob = _received(client, "GLOBAL_POSITION_INT")
    assert local and glob
    for m in local:
        assert all(math.isfinite(c) for c in (m.x, m.y, m.z, m.vx, m.vy, m.vz)), m
    for m in glob:
        assert abs(m.lat) <= 900_000_000 and abs(m.lon) <= 1_800_000_000, m
    for m in _received(client, "POSITION_TARGET_LOCAL_NED"):
        assert all(math.isfinite(c) for c in (m.x, m.y, m.z, m.vx, m.vy, m.vz)), m


def heartbeats_continue(rig: Rig) -> None:
    before = [c.counts["HEARTBEAT"] for c in rig.clients]
    rig.advance(2.5)
    for c, n in zip(rig.clients, before):
        assert c.wait_for(lambda c=c, n=n: c.counts["HEARTBEAT"] >= n + 2, 3.0), (
            f"vehicle {c.target_system} stopped heartbeating"
        )


# ---------------------------------------------------------------------- raw bytes
def _v2_packet(
    msg_id: int, payload: bytes, crc_extra: int, seq: int = 0, src: int = 245, comp: int = 190
) -> bytes:
    """A MAVLink 2 packet with any payload length and a correct checksum."""
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, src, comp, msg_id & 0xFFFF, msg_id >> 16
    )
    crc = mav.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _garbage(rng: random.Random, encoder: mav.MAVLink, sysid: int) -> bytes:
    """One datagram of hostile bytes (several kinds, chosen by ``rng``)."""
    kind = rng.randrange(8)
    good = mav.MAVLink_command_long_message(
        sysid, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, rng.choice(EXTREMES), 0, 0, 0, 0, 0, 0
    )
    packet = bytearray(good.pack(encoder))
    if kind == 0:  # random bytes
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300)))
    if kind == 1:  # a valid packet with a wrong checksum
        packet[-1] ^= 0xFF
        return bytes(packet)
    if kind == 2:  # a truncated MAVLink 2 payload (legal: trailing zeros trimmed) ...
        payload = bytes(packet[10:-2])[: rng.randrange(0, 33)]
        return _v2_packet(good.id, payload, good.crc_extra)
    if kind == 3:  # ... an extended one (longer than the message), correct checksum
        payload = bytes(packet[10:-2]) + bytes(rng.getrandbits(8) for _ in range(40))
        return _v2_packet(good.id, payload[:255], good.crc_extra)
    if kind == 4:  # an unknown message id
        return _v2_packet(rng.randrange(20000, 1 << 24), rng.randbytes(rng.randrange(60)), rng.getrandbits(8))
    if kind == 5:  # MAVLink FTP with random bytes (the simulator has no FTP: ignored)
        ftp = mav.MAVLink_file_transfer_protocol_message(0, sysid, 1, list(rng.randbytes(251)))
        return bytes(ftp.pack(encoder))
    if kind == 6:  # a length field that lies, then a valid heartbeat in the same datagram
        packet[1] = rng.randrange(256)
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(encoder)
        return bytes(packet) + bytes(hb)
    # a real packet split across two datagrams' worth of noise
    return rng.randbytes(rng.randrange(20)) + bytes(packet)[: rng.randrange(len(packet))]


@pytest.mark.timeout(60)
def test_garbage_bytes_and_malformed_packets_are_dropped(make_fleet, clients):
    """Random bytes, bad checksums, truncated / extended payloads, unknown ids, FTP
    garbage, lying length fields: a running fleet drops them all, every vehicle carries on."""
    fleet, port = make_fleet([VehicleSpec(flavor="px4"), VehicleSpec(flavor="ardupilot")])
    cs = [clients(port + i, target_system=i + 1) for i in range(2)]
    for c in cs:
        c.heartbeat()
        c.send(mav.MAVLink_ping_message(0, 0, 0, 0))  # the link locks onto this client
    rng = random.Random(9)
    encoder = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(2):
            address = fleet.api_address(i)
            for _ in range(600):
                sock.sendto(_garbage(rng, encoder, i + 1), address)
        time.sleep(0.5)
    finally:
        sock.close()
    for c in cs:
        # The links parse a byte stream, as PX4's and ArduPilot's do: a lying length field
        # swallows the packets after it until the checksum fails. Flush that out.
        for _ in range(20):
            c.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
    time.sleep(0.3)
    # PX4: commands addressed elsewhere are not answered; its own system id is.
    n_acks = len(cs[0].acks)
    for target in (0, 3, 255):
        cs[0].send(mav.MAVLink_command_long_message(target, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    assert cs[0].command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    assert not any(a.command == mav.MAV_CMD_NAV_LAND for _, a in cs[0].acks[n_acks:])
    assert fleet.running and fleet._error is None
    assert all(fleet.link(i).stats.bad_data > 50 for i in range(2))  # it reached the parser
    assert fleet.stats.faults == 0, fleet.stats
    for c in cs:  # still alive and talking
        before = c.counts["HEARTBEAT"]
        assert c.wait_for(lambda c=c, b=before: c.counts["HEARTBEAT"] >= b + 2, 4.0)
        assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED


# ---------------------------------------------------------------------- isolation
@pytest.mark.timeout(30)
def test_a_raising_handler_or_builder_is_isolated_counted_and_logged_once(
    make_fleet, clients, monkeypatch, caplog
):
    """Deliverable 1 in isolation: with a handler and a telemetry builder made to raise,
    the message / that stream is dropped, counted by kind, logged once; the loop, the
    other streams and the other vehicle go on."""
    fleet, port = make_fleet([VehicleSpec(flavor="px4"), VehicleSpec(flavor="px4")])
    cs = [clients(port + i, target_system=i + 1) for i in range(2)]
    for c in cs:
        c.heartbeat()

    def boom(*args):
        raise RuntimeError("injected handler fault")

    fleet.call(lambda v: setattr(v, "handle_other", boom), 0)
    real_attitude = sim_telemetry.BUILDERS[mav.MAVLINK_MSG_ID_ATTITUDE]

    def attitude(v):
        if v.system_id == 1:
            raise ValueError("injected builder fault")
        return real_attitude(v)

    with caplog.at_level(logging.WARNING, logger="companion.sim"):
        monkeypatch.setitem(sim_telemetry.BUILDERS, mav.MAVLINK_MSG_ID_ATTITUDE, attitude)
        for _ in range(20):  # an unhandled message type goes to handle_other
            cs[0].send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
        time.sleep(0.6)
        a0, a1 = cs[0].counts["ATTITUDE"], cs[1].counts["ATTITUDE"]
        h0 = cs[0].counts["HEARTBEAT"]
        time.sleep(1.2)
        monkeypatch.undo()
    assert fleet.running and fleet._error is None
    assert fleet.stats.handler_errors == {"HEARTBEAT": 20}
    assert fleet.stats.telemetry_errors["ATTITUDE"] > 50  # 100 Hz, skipped every tick
    assert cs[0].counts["ATTITUDE"] == a0  # that stream of that vehicle only ...
    assert cs[0].counts["HEARTBEAT"] > h0  # ... its other streams go on
    assert cs[1].counts["ATTITUDE"] > a1 + 50  # ... and so does the other vehicle
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert sum("message handler failed for HEARTBEAT" in r.getMessage() for r in warnings) == 1
    assert sum("telemetry failed for ATTITUDE" in r.getMessage() for r in warnings) == 1
    assert cs[0].wait_for(lambda: cs[0].counts["ATTITUDE"] > a0, 2.0)  # back once fixed


# ---------------------------------------------------------------------- the probe's findings
@pytest.mark.timeout(60)
def test_probe_findings_are_refused_as_the_autopilots_do(rig):
    r = rig([PX4_SPEC, AP_SPEC])
    px4, ap = r.ls
    # GET_MESSAGE_INTERVAL for an id MESSAGE_INTERVAL cannot carry: refused, nothing sent
    # (used to raise packing MESSAGE_INTERVAL(id=-1) and stop the fleet).
    for bad in (NAN, -1.0, math.inf, 65536.0, F32_MAX):
        assert px4.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, bad) == DENIED
        assert ap.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, bad) == FAILED
        assert px4.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, bad, 100_000) == FAILED
        assert ap.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, bad, 100_000) == FAILED
        assert px4.command(mav.MAV_CMD_REQUEST_MESSAGE, bad) == DENIED
    # SET_MESSAGE_INTERVAL with a hostile interval: NaN = default, huge = capped, reportable.
    att = mav.MAVLINK_MSG_ID_ATTITUDE
    assert px4.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, F32_MAX) == ACCEPTED
    since = time.monotonic()
    assert px4.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, att) == ACCEPTED
    reply = px4.client.wait_message("MESSAGE_INTERVAL", 2.0, after=since)
    assert reply is not None and reply.interval_us == 2**31 - 1
    assert px4.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000) == ACCEPTED
    # PX4 does not let a client silence its heartbeat.
    assert px4.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT, -1) == FAILED
    # DO_SET_HOME outside the globe: DENIED (used to be accepted, then every
    # GLOBAL_POSITION_INT / HOME_POSITION failed to pack).
    home = r.fleet.vehicle(0).home
    for lat, lon, alt in (
        (300.0, 8.5, 500.0),
        (47.0, -180.5, 500.0),
        (NAN, 8.5, 500.0),
        (47.0, 8.5, 3e9),
        (47.0, 8.5, math.inf),
    ):
        assert px4.command(mav.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, alt) == DENIED
    assert r.fleet.vehicle(0).home == home
    assert px4.command(mav.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 47.3, 8.5, 480.0) == ACCEPTED
    n = px4.client.counts["GLOBAL_POSITION_INT"]
    r.advance(0.5)
    assert px4.client.counts["GLOBAL_POSITION_INT"] > n

    # PX4: a position setpoint with only x set is not flown (PositionControl::_inputValid:
    # x and y in pairs, every axis something): failsafe stop, not 47 m/s.
    takeoff_px4(px4)
    x_only = int(0xFFFF & ~mav.POSITION_TARGET_TYPEMASK_X_IGNORE)
    for _ in range(3):
        px4.client.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, x_only, 1e6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        r.advance(0.1)
    assert px4.set_mode("OFFBOARD") == ACCEPTED
    top = 0.0
    for _ in range(30):
        px4.client.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, x_only, 1e6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        r.advance(0.1)
        top = max(top, float(math.hypot(*r.fleet.truth(0).velocity[:2])))
    assert r.fleet.truth(0).mode == "OFFBOARD" and top < 0.5
    # ... while x and y (and z) together fly, within MPC_XY_VEL_MAX.
    for _ in range(40):
        px4.client.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 1e6, 1e6, -3.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        r.advance(0.1)
        check_state(r.fleet, 0, False, "x, y, z far away")
    assert math.hypot(*r.fleet.truth(0).velocity[:2]) > 5.0

    # ArduPilot: one ignored position axis ignores the position; with nothing else used
    # the target is invalid and GUIDED stops (mode_guided.init(true)).
    takeoff_ardupilot(ap, 1)
    ap.client.send(
        mav.MAVLink_set_position_target_local_ned_message(
            0, 2, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 20.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    r.advance(1.5)
    assert math.hypot(*r.fleet.truth(1).velocity[:2]) > 1.0  # a full position: flown
    ap.client.send(
        mav.MAVLink_set_position_target_local_ned_message(
            0, 2, 1, mav.MAV_FRAME_LOCAL_NED, x_only, 1e6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    r.advance(4.0)
    assert math.hypot(*r.fleet.truth(1).velocity) < 0.3  # x alone: refused, stopped
    ap.client.send(
        mav.MAVLink_set_position_target_local_ned_message(  # 1001 m/s: insane
            0, 2, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 1001.0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    r.advance(2.0)
    assert math.hypot(*r.fleet.truth(1).velocity) < 0.3
    assert r.fleet.stats.faults == 0, r.fleet.stats
    for c in r.clients:
        check_telemetry(c)


@pytest.mark.timeout(60)
def test_param_set_with_nan_or_inf_changes_nothing(rig):
    r = rig([PX4_SPEC, AP_SPEC])
    for i, ls in enumerate(r.ls):
        names = r.fleet.call(lambda v: v.params.names(), i)
        before = r.fleet.call(lambda v: {n: v.params[n] for n in v.params.names()}, i)
        for name in names:
            for value in (NAN, math.inf, -math.inf):
                ls.client.send(
                    mav.MAVLink_param_set_message(i + 1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32)
                )
            r.advance(0.02)
        after = r.fleet.call(lambda v: {n: v.params[n] for n in v.params.names()}, i)
        assert after == before
    heartbeats_continue(r)
    assert r.fleet.stats.faults == 0, r.fleet.stats


# ---------------------------------------------------------------------- commands
@pytest.mark.timeout(90)
def test_every_command_with_hostile_parameters(rig):
    """Every command the simulator handles (and some it does not), as COMMAND_LONG and
    COMMAND_INT, with NaN / +-inf / float32 extremes / -1 / huge parameters, at a flying
    PX4 and a flying ArduPilot vehicle."""
    r = rig([PX4_SPEC, AP_SPEC])
    takeoff_px4(r.ls[0])
    takeoff_ardupilot(r.ls[1], 1)
    commands = st.sampled_from(HANDLED + UNHANDLED)

    @settings(FUZZ, max_examples=120)
    @given(
        index=st.integers(0, 1),
        command=commands,
        as_int=st.booleans(),
        params=st.lists(hostile_float, min_size=7, max_size=7),
        xy=st.tuples(hostile_int32, hostile_int32),
        frame=st.sampled_from(GLOBAL_FRAMES),
        target=st.sampled_from([None, None, None, 0]),
    )
    def run(index, command, as_int, params, xy, frame, target):
        # Turning HEARTBEAT (ArduPilot allows it) or ATTITUDE (the lockstep sync reads it)
        # off is a legitimate request, not hostile input: not what this test is about.
        assume(
            not (
                command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
                and message_id(params[0]) in (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_ATTITUDE)
            )
        )
        c = r.clients[index]
        system = c.target_system if target is None else target
        if as_int:
            c.send(
                mav.MAVLink_command_int_message(
                    system, 1, frame, command, 0, 0, *params[:4], xy[0], xy[1], params[6]
                )
            )
        else:
            c.send(mav.MAVLink_command_long_message(system, 1, command, 0, *params))
        r.fleet.advance(0.1)
        for i in range(2):
            check_state(r.fleet, i, False, f"command {command} {params} {xy}")

    # Every command, both encodings, every parameter set to each special value ...
    for command in HANDLED + UNHANDLED:
        for value in (NAN, math.inf, -math.inf, F32_MAX, -F32_MAX, -1.0, 1e10, 300.0):
            for c in r.clients:
                c.send(mav.MAVLink_command_long_message(c.target_system, 1, command, 0, *[value] * 7))
                for x in (2**31 - 1, -(2**31), 0):
                    c.send(
                        mav.MAVLink_command_int_message(
                            c.target_system,
                            1,
                            mav.MAV_FRAME_GLOBAL_INT,
                            command,
                            0,
                            0,
                            value,
                            value,
                            value,
                            value,
                            x,
                            x,
                            value,
                        )
                    )
            r.fleet.advance(0.05)
            for i in range(2):
                check_state(r.fleet, i, False, f"command {command} all params {value}")
        r.advance(0.0)
    # ... then random mixtures of them.
    run()
    r.advance(0.1)
    heartbeats_continue(r)
    for c in r.clients:
        check_telemetry(c)
    assert r.fleet.stats.faults == 0, r.fleet.stats


# ---------------------------------------------------------------------- setpoints
# The flights use a seeded random.Random rather than Hypothesis: every setpoint changes the
# state the next one meets, and Hypothesis's example mutation, which clusters examples
# around earlier ones, explored much less of the flight envelope than independent draws.
def _hostile_f32(rng: random.Random) -> float:
    if rng.random() < 0.5:
        return rng.choice(EXTREMES)
    return struct.unpack("<f", rng.getrandbits(32).to_bytes(4, "little"))[0]  # any float32


def _field(rng: random.Random) -> float:
    """A setpoint field: a hostile value (a third of the time) or an ordinary one, which
    makes the vehicle move."""
    return _hostile_f32(rng) if rng.random() < 0.33 else rng.uniform(-30.0, 30.0)


def _group_bits(rng: random.Random, bits: int) -> int:
    """One field group of a type_mask: all used, all ignored, or some axes ignored."""
    k = rng.random()
    if k < 0.4:
        return 0
    if k < 0.8:
        return bits
    return bits & rng.getrandbits(16)


def _type_mask(rng: random.Random, with_acceleration: bool) -> int:
    if rng.random() < 0.15:
        mask = rng.getrandbits(16)  # anything
    else:
        mask = (
            _group_bits(rng, _POS_BITS)
            | _group_bits(rng, _VEL_BITS)
            | _group_bits(rng, _ACC_BITS)
            | (_YAW_BITS & rng.getrandbits(16))
            | (mav.POSITION_TARGET_TYPEMASK_FORCE_SET if rng.random() < 0.1 else 0)
        )
    return mask if with_acceleration else mask | _ACC_BITS


def _frame(rng: random.Random) -> int:
    if rng.random() < 0.1:
        return rng.randrange(256)
    return rng.choice(
        [
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_LOCAL_OFFSET_NED,
            mav.MAV_FRAME_BODY_NED,
            mav.MAV_FRAME_BODY_OFFSET_NED,
        ]
    )


def _other_setpoint(rng: random.Random, system: int):
    """SET_POSITION_TARGET_GLOBAL_INT / SET_ATTITUDE_TARGET (not simulated: ignored)."""
    f = [_hostile_f32(rng) for _ in range(9)]
    if rng.random() < 0.5:
        return mav.MAVLink_set_position_target_global_int_message(
            0,
            system,
            1,
            rng.choice(GLOBAL_FRAMES),
            rng.getrandbits(16),
            rng.randrange(-(2**31), 2**31),
            rng.randrange(-(2**31), 2**31),
            *f,
        )
    return mav.MAVLink_set_attitude_target_message(
        0, system, 1, rng.getrandbits(8), f[:4], f[4], f[5], f[6], f[7]
    )


def _recover(r: Rig, index: int) -> None:
    """Back into OFFBOARD / GUIDED and the air if a hostile setpoint ended that."""
    ls = r.ls[index]
    s = r.fleet.truth(index)
    if index == 0:
        if s.mode != "OFFBOARD" or not s.armed:
            hold = (s.position[0], s.position[1], -4.0)
            ls.client.set_position_target(hold, (0.0, 0.0, 0.0), yaw=0.0)
            r.fleet.advance(0.05)
            ls.set_mode("OFFBOARD")
            if not r.fleet.truth(index).armed:
                ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    elif s.mode != "GUIDED" or not s.armed or s.landed:
        ls.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
        if not r.fleet.truth(index).armed:
            ls.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if r.fleet.truth(index).landed:
            ls.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 4.0)
            ls.advance_until(lambda t: t.position[2] < -3.5, 15.0, index=index)


SETPOINTS_PER_PHASE = 120


@pytest.mark.timeout(120)
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_hostile_setpoints_keep_the_vehicle_within_its_limits(rig, flavor):
    """SET_POSITION_TARGET_LOCAL_NED with random type masks and frames, extreme and
    non-finite fields (plus GLOBAL_INT / ATTITUDE_TARGET noise), each streamed at 20 Hz for
    0.2-1 s, at a flying vehicle: nothing goes NaN, nothing fails to pack, the speed stays
    within the limits -- the velocity limits while no acceleration is commanded (first
    phase), the tilt / thrust envelope once it is (second phase)."""
    index = 0 if flavor == "px4" else 1
    r = rig([PX4_SPEC, AP_SPEC])
    ls = r.ls[index]
    system = index + 1
    if flavor == "px4":
        takeoff_px4(ls)
        ls.client.set_position_target((0.0, 0.0, -4.0), (0.0, 0.0, 0.0), yaw=0.0)
        r.fleet.advance(0.05)
        assert ls.set_mode("OFFBOARD") == ACCEPTED
    else:
        takeoff_ardupilot(ls, index)
    rng = random.Random(f"issue-9-{flavor}")
    moved = 0.0
    for with_acceleration in (False, True):
        for n in range(SETPOINTS_PER_PHASE):
            frame, mask = _frame(rng), _type_mask(rng, with_acceleration)
            f = [_field(rng) for _ in range(11)]
            to = system if rng.random() < 0.9 else rng.choice([0, 3, 255])
            what = f"{flavor} #{n} frame {frame} mask {mask:#06x} fields {f}"
            for _ in range(rng.randrange(4, 21)):  # 20 Hz for 0.2 .. 1 s
                ls.client.send(mav.MAVLink_set_position_target_local_ned_message(0, to, 1, frame, mask, *f))
                if rng.random() < 0.1:
                    ls.client.send(_other_setpoint(rng, system))
                r.fleet.advance(0.05)
                check_state(r.fleet, index, with_acceleration, what)
                moved = max(moved, float(math.hypot(*r.fleet.truth(index).velocity)))
            ls.sync()
            _recover(r, index)
            check_state(r.fleet, index, with_acceleration, what)
    assert moved > 5.0  # the fuzz did fly the vehicle, not just get refused
    heartbeats_continue(r)
    for c in r.clients:
        check_telemetry(c)
    assert r.fleet.stats.faults == 0, r.fleet.stats
