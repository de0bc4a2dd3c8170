"""VehicleLink against a scripted pymavlink autopilot on loopback: system-id adoption,
telemetry, the command protocol (retries, ACKs) and the guarded setpoint stream."""

from __future__ import annotations

import math
import os
import struct
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil: speak MAVLink 2

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

import companion.mavlink.vehicle as vehicle_module  # noqa: E402
from companion.constants import GRAVITY as G  # noqa: E402
from companion.mavlink.connection import MavConnection  # noqa: E402
from companion.mavlink.flavors import PX4  # noqa: E402
from companion.mavlink.setpoint import MASK_TRAJECTORY, SetpointLimits  # noqa: E402
from companion.mavlink.vehicle import COMMAND_ATTEMPTS, SetpointRefused, VehicleLink  # noqa: E402
from tests.helpers import free_udp_port, wait_until  # noqa: E402

LIMITS = SetpointLimits(max_speed=8.0, max_thrust_accel=15.0, gravity=G)
ARMED = (
    mav.MAV_MODE_FLAG_SAFETY_ARMED
    | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
)  # 209
DISARMED = ARMED & ~mav.MAV_MODE_FLAG_SAFETY_ARMED  # 81


class Peer:
    """A scripted autopilot: system 7 component 1, sending to the VehicleLink's udpin port.
    ``send_as`` forges messages from other system / component ids on the same socket."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=7, source_component=1, dialect="ardupilotmega"
        )
        self.mav = self.conn.mav

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def send_as(self, system: int, component: int, msg) -> None:
        self.conn.write(bytes(msg.pack(mav.MAVLink(None, srcSystem=system, srcComponent=component))))

    def heartbeat(
        self,
        base_mode: int = DISARMED,
        custom_mode: int = 6 << 16,
        autopilot: int = mav.MAV_AUTOPILOT_PX4,
        status: int = mav.MAV_STATE_STANDBY,
    ):
        return self.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, autopilot, base_mode, custom_mode, status)

    def recv(self, mtype: str, timeout: float = 2.0):
        return self.conn.recv_match(type=mtype, blocking=True, timeout=timeout)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def port():
    return free_udp_port()


@pytest.fixture
def link(port):
    vl = VehicleLink("alpha", f"udpin:127.0.0.1:{port}", source_system=1, source_component=191).start()
    yield vl
    vl.close()


@pytest.fixture
def peer(port):
    p = Peer(port)
    yield p
    p.close()


@pytest.fixture
def adopted(link, peer):
    """The link has adopted the peer (system 7) from its heartbeat."""
    peer.send(peer.heartbeat())
    assert wait_until(lambda: link.system_id == 7)
    return link, peer


def _sync(link: VehicleLink, peer: Peer) -> None:
    """Send a marker heartbeat and wait for it: every message sent before it has been handled."""
    before = link.telemetry.heartbeats
    peer.send(peer.heartbeat(custom_mode=link.telemetry.custom_mode))
    assert wait_until(lambda: link.telemetry.heartbeats > before)


# ----------------------------------------------------------------------------- system id


def test_adopts_the_first_autopilot_heartbeat_only(link, peer):
    assert link.system_id is None
    # a ground station / companion (component 191) and a non-autopilot heartbeat are not adopted
    peer.send_as(9, 191, peer.heartbeat())
    peer.send_as(8, 1, peer.heartbeat(autopilot=mav.MAV_AUTOPILOT_INVALID))
    # telemetry before any heartbeat is dropped
    peer.send_as(5, 1, peer.mav.local_position_ned_encode(1, 100.0, 0, 0, 0, 0, 0))
    peer.send(peer.heartbeat(base_mode=ARMED, custom_mode=(4 << 16) | (3 << 24)))
    assert wait_until(lambda: link.system_id == 7)
    tel = link.snapshot()
    assert tel.system_id == 7
    assert tel.heartbeats == 1  # the earlier heartbeats were not counted
    assert tel.position is None
    assert tel.custom_mode == (4 << 16) | (3 << 24) and tel.armed
    # a later autopilot heartbeat of another system does not take over
    peer.send_as(3, 1, peer.heartbeat(custom_mode=123))
    _sync(link, peer)
    assert link.system_id == 7
    assert link.telemetry.custom_mode == (4 << 16) | (3 << 24)
    assert link.telemetry.heartbeats == 2


def test_ignores_other_systems_and_components_after_adoption(adopted):
    link, peer = adopted
    peer.send(peer.mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.5, 0.25, -0.125))
    assert wait_until(lambda: link.telemetry.position is not None)
    peer.send_as(8, 1, peer.mav.local_position_ned_encode(11, 100.0, 0, 0, 0, 0, 0))
    peer.send_as(7, 191, peer.mav.local_position_ned_encode(12, 200.0, 0, 0, 0, 0, 0))
    peer.send_as(8, 1, peer.heartbeat(base_mode=ARMED, custom_mode=99))
    peer.send_as(8, 1, peer.mav.global_position_int_encode(1, 0, 0, 5000, 5000, 0, 0, 0, 0))
    _sync(link, peer)
    tel = link.snapshot()
    np.testing.assert_array_equal(tel.position, [1.0, 2.0, -3.0])
    assert tel.position_boot_ms == 10
    assert not tel.armed and tel.custom_mode == 6 << 16
    assert tel.altitude_amsl is None


def test_configured_system_id_is_kept(port, peer):
    vl = VehicleLink(
        "alpha", f"udpin:127.0.0.1:{port}", source_system=1, source_component=191, system_id=7
    ).start()
    try:
        assert vl.system_id == 7
        peer.send_as(3, 1, peer.heartbeat(custom_mode=1 << 16))
        peer.send(peer.heartbeat(custom_mode=2 << 16))
        assert wait_until(lambda: vl.telemetry.heartbeats == 1)
        assert vl.system_id == 7 and vl.telemetry.custom_mode == 2 << 16
    finally:
        vl.close()


# ----------------------------------------------------------------------------- telemetry


def test_heartbeat_fills_mode_and_armed_flag(adopted):
    link, peer = adopted
    t0 = time.monotonic()
    peer.send(peer.heartbeat(base_mode=ARMED, custom_mode=6 << 16, status=mav.MAV_STATE_ACTIVE))
    assert wait_until(lambda: link.telemetry.armed)
    tel = link.snapshot()
    assert tel.base_mode == 209 and tel.custom_mode == 6 << 16
    assert tel.system_status == mav.MAV_STATE_ACTIVE
    assert tel.last_message >= t0
    peer.send(peer.heartbeat(base_mode=DISARMED))
    assert wait_until(lambda: not link.telemetry.armed)
    assert link.telemetry.base_mode == 81


def test_local_position(adopted):
    link, peer = adopted
    peer.send(peer.mav.local_position_ned_encode(123456, 1.5, -2.25, -3.125, 0.5, -0.75, 0.0625))
    assert wait_until(lambda: link.telemetry.position is not None)
    tel = link.snapshot()
    np.testing.assert_array_equal(tel.position, [1.5, -2.25, -3.125])
    np.testing.assert_array_equal(tel.velocity, [0.5, -0.75, 0.0625])
    assert tel.position_boot_ms == 123456
    assert tel.position_time > 0
    # a non-finite estimate is not taken
    peer.send(peer.mav.local_position_ned_encode(123500, float("nan"), 0, 0, 0, 0, 0))
    peer.send(peer.mav.local_position_ned_encode(123501, 0, 0, 0, float("inf"), 0, 0))
    _sync(link, peer)
    np.testing.assert_array_equal(link.telemetry.position, [1.5, -2.25, -3.125])
    assert link.telemetry.position_boot_ms == 123456


def test_snapshot_is_a_copy(adopted):
    link, peer = adopted
    peer.send(peer.mav.local_position_ned_encode(1, 1.0, 2.0, 3.0, 0, 0, 0))
    assert wait_until(lambda: link.telemetry.position is not None)
    snap = link.snapshot()
    snap.position[0] = 99.0
    snap.statustexts.append((0.0, 0, "x"))
    assert link.telemetry.position[0] == 1.0
    assert len(link.telemetry.statustexts) == 0


def test_global_position_altitudes_mm_to_m(adopted):
    link, peer = adopted
    peer.send(peer.mav.global_position_int_encode(1, 473977420, 85455940, 491250, -1250, 0, 0, 0, 0))
    assert wait_until(lambda: link.telemetry.altitude_amsl is not None)
    assert link.telemetry.altitude_amsl == pytest.approx(491.25, abs=1e-12)
    assert link.telemetry.altitude_above_home == pytest.approx(-1.25, abs=1e-12)
    assert PX4.takeoff_altitude(link.snapshot(), 5.0) == pytest.approx(496.25, abs=1e-12)


def test_gps_global_origin_and_home(adopted):
    link, peer = adopted
    peer.send(peer.mav.gps_global_origin_encode(473977420, -85455941, 488123, 0))
    peer.send(peer.mav.home_position_encode(473977000, 85455000, 490500, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
    assert wait_until(lambda: link.telemetry.home is not None)
    lat, lon, alt = link.telemetry.origin
    assert lat == pytest.approx(47.397742, abs=1e-12)
    assert lon == pytest.approx(-8.5455941, abs=1e-12)
    assert alt == pytest.approx(488.123, abs=1e-12)
    assert link.telemetry.home == pytest.approx((47.3977, 8.5455, 490.5), abs=1e-12)


def test_extended_sys_state(adopted):
    link, peer = adopted
    assert link.telemetry.landed_state == mav.MAV_LANDED_STATE_UNDEFINED
    peer.send(peer.mav.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, mav.MAV_LANDED_STATE_IN_AIR))
    assert wait_until(lambda: link.telemetry.landed_state == mav.MAV_LANDED_STATE_IN_AIR)
    peer.send(
        peer.mav.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, mav.MAV_LANDED_STATE_ON_GROUND)
    )
    assert wait_until(lambda: link.telemetry.landed_state == mav.MAV_LANDED_STATE_ON_GROUND)


@pytest.mark.parametrize(
    "present,health,ok",
    [
        # PX4 sends the bit in health only (present False): that must count as ready
        (True, True, True),
        (True, False, False),
        (False, True, True),
        (False, False, False),
    ],
)
def test_sys_status_prearm_bit(adopted, present, health, ok):
    link, peer = adopted
    bit = mav.MAV_SYS_STATUS_PREARM_CHECK
    other = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_GPS
    pres = other | (bit if present else 0)
    heal = other | (bit if health else 0)
    peer.send(peer.mav.sys_status_encode(pres, pres, heal, 250, 12100, -1, 88, 0, 0, 0, 0, 0, 0))
    assert wait_until(lambda: link.telemetry.sensors_health == heal)
    assert link.telemetry.prearm_ok is ok


def test_statustexts(adopted):
    link, peer = adopted
    t0 = time.monotonic()
    peer.send(peer.mav.statustext_encode(mav.MAV_SEVERITY_WARNING, b"Preflight Fail: GPS"))
    assert wait_until(lambda: len(link.telemetry.statustexts) == 1)
    assert link.statustexts_since(t0) == ["Preflight Fail: GPS"]
    assert link.statustexts_since(time.monotonic() + 1) == []
    assert link.telemetry.statustexts[0][1] == mav.MAV_SEVERITY_WARNING


# ----------------------------------------------------------------------------- commands


def test_command_is_sent_to_the_autopilot(adopted):
    link, peer = adopted
    pending = link.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
    cmd = peer.recv("COMMAND_LONG")
    assert cmd is not None
    assert (cmd.target_system, cmd.target_component) == (7, 1)
    assert cmd.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert cmd.confirmation == 0
    assert (cmd.param1, cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6, cmd.param7) == (
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
    assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (1, 191)
    assert pending.params == (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert pending.attempts == 1 and pending.result is None and not pending.done


def test_command_retries_with_rising_confirmation_until_attempts_run_out(adopted, monkeypatch):
    monkeypatch.setattr(vehicle_module, "COMMAND_RETRY_S", 0.1)
    link, peer = adopted
    pending = link.command(mav.MAV_CMD_DO_SET_MODE, PX4.offboard.set_mode_params)
    first = peer.recv("COMMAND_LONG")
    assert first.confirmation == 0 and (first.param1, first.param2, first.param3) == (1.0, 6.0, 0.0)
    link.service()  # too early: nothing re-sent
    assert peer.recv("COMMAND_LONG", timeout=0.02) is None
    assert pending.attempts == 1
    for attempt in range(2, COMMAND_ATTEMPTS + 1):
        time.sleep(0.11)
        link.service()
        again = peer.recv("COMMAND_LONG")
        assert again is not None, attempt
        assert again.confirmation == attempt - 1
        assert again.command == mav.MAV_CMD_DO_SET_MODE and again.param2 == 6.0
        assert (again.target_system, again.target_component) == (7, 1)
        assert pending.attempts == attempt
    assert not pending.timed_out
    time.sleep(0.11)
    link.service()  # attempts used up: no fifth send
    assert peer.recv("COMMAND_LONG", timeout=0.05) is None
    assert pending.attempts == COMMAND_ATTEMPTS
    assert pending.timed_out and not pending.done
    assert pending.describe() == f"MAV_CMD_DO_SET_MODE: no answer after {COMMAND_ATTEMPTS} attempts"


def test_no_retry_before_one_second_by_default(adopted):
    link, peer = adopted
    assert vehicle_module.COMMAND_RETRY_S == 1.0
    link.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
    assert peer.recv("COMMAND_LONG").confirmation == 0
    time.sleep(0.15)
    link.service()
    assert peer.recv("COMMAND_LONG", timeout=0.05) is None


def test_ack_fills_result_and_stops_retries(adopted, monkeypatch):
    monkeypatch.setattr(vehicle_module, "COMMAND_RETRY_S", 0.1)
    link, peer = adopted
    pending = link.arm()
    cmd = peer.recv("COMMAND_LONG")
    assert cmd.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and cmd.param1 == 1.0
    peer.send(
        peer.mav.command_ack_encode(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
    )
    assert wait_until(lambda: pending.result is not None)
    assert pending.result == mav.MAV_RESULT_ACCEPTED and pending.done and pending.accepted
    assert pending.describe() == "MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_ACCEPTED"
    time.sleep(0.11)
    link.service()
    assert peer.recv("COMMAND_LONG", timeout=0.05) is None
    assert pending.attempts == 1 and not pending.timed_out


def test_ack_for_another_command_is_not_taken(adopted):
    link, peer = adopted
    pending = link.arm()
    peer.send(peer.mav.command_ack_encode(mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 191))
    _sync(link, peer)
    assert pending.result is None


def test_denied_and_in_progress_acks(adopted):
    link, peer = adopted
    pending = link.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, 493.0))
    cmd = peer.recv("COMMAND_LONG")
    assert cmd.param7 == 493.0 and math.isnan(cmd.param4)
    peer.send(peer.mav.command_ack_encode(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_RESULT_IN_PROGRESS, 40, 0, 1, 191))
    assert wait_until(lambda: pending.result is not None)
    assert pending.result == mav.MAV_RESULT_IN_PROGRESS and pending.progress == 40
    assert not pending.done and not pending.accepted
    peer.send(peer.mav.command_ack_encode(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_RESULT_DENIED, 0, 0, 1, 191))
    assert wait_until(lambda: pending.result == mav.MAV_RESULT_DENIED)
    assert pending.done and not pending.accepted
    assert pending.describe() == "MAV_CMD_NAV_TAKEOFF: MAV_RESULT_DENIED"


def test_new_command_of_the_same_id_replaces_the_handle(adopted):
    link, peer = adopted
    old = link.request_message(mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    new = link.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
    for expected in (mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mav.MAVLINK_MSG_ID_HOME_POSITION):
        cmd = peer.recv("COMMAND_LONG")
        assert cmd.command == mav.MAV_CMD_REQUEST_MESSAGE and cmd.param1 == float(expected)
    peer.send(peer.mav.command_ack_encode(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 191))
    assert wait_until(lambda: new.result is not None)
    assert new.accepted and old.result is None


def test_request_message_interval_params(adopted):
    link, peer = adopted
    link.request_message_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0)
    cmd = peer.recv("COMMAND_LONG")
    assert cmd.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmd.param1 == float(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert cmd.param2 == pytest.approx(1e6 / 30.0, rel=1e-7)  # float32 on the wire


# ----------------------------------------------------------------------------- setpoints


def test_send_setpoint_puts_the_values_on_the_wire(adopted):
    link, peer = adopted
    link.send_setpoint(
        np.array([1.5, -2.25, -3.125]), np.array([0.5, 0.25, -0.125]), np.array([0.75, -0.5, 1.25]), LIMITS
    )
    sp = peer.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert sp is not None
    assert (sp.target_system, sp.target_component) == (7, 1)
    assert sp.coordinate_frame == mav.MAV_FRAME_LOCAL_NED == 1
    assert sp.type_mask == MASK_TRAJECTORY
    assert (sp.x, sp.y, sp.z) == (1.5, -2.25, -3.125)
    assert (sp.vx, sp.vy, sp.vz) == (0.5, 0.25, -0.125)
    assert (sp.afx, sp.afy, sp.afz) == (0.75, -0.5, 1.25)
    assert sp.yaw_rate == 0.0
    assert abs(sp.time_boot_ms - (int(time.monotonic() * 1000) & 0xFFFFFFFF)) < 5000
    assert link.setpoints_sent == 1 and link.setpoints_refused == 0


def test_hover_setpoint_is_sent(adopted):
    link, peer = adopted
    link.send_setpoint([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], LIMITS)
    sp = peer.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert (sp.z, sp.afz) == (-5.0, 0.0)


@pytest.mark.parametrize(
    "bad",
    [
        dict(position=[float("nan"), 0.0, -5.0]),
        dict(velocity=[0.0, float("inf"), 0.0]),
        dict(acceleration=[0.0, 0.0, float("nan")]),
        dict(velocity=[9.0, 0.0, 0.0]),  # above max_speed
        dict(acceleration=[0.0, 0.0, -6.0]),  # specific thrust 15.8 > 15
        dict(position=[0.0, 0.0]),
    ],
)
def test_refused_setpoint_raises_and_sends_nothing(adopted, bad):
    link, peer = adopted
    args = dict(position=[1.0, 2.0, -3.0], velocity=[0.0, 0.0, 0.0], acceleration=[0.0, 0.0, 0.0])
    args.update(bad)
    out_before = link.connection.stats.messages_out
    with pytest.raises(SetpointRefused) as info:
        link.send_setpoint(args["position"], args["velocity"], args["acceleration"], LIMITS)
    assert str(info.value).startswith("alpha: setpoint refused: ")
    assert link.setpoints_refused == 1 and link.setpoints_sent == 0
    assert link.connection.stats.messages_out == out_before
    # the next setpoint on the wire is the next good one, not the refused one
    link.send_setpoint([5.0, 6.0, -7.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], LIMITS)
    sp = peer.recv("SET_POSITION_TARGET_LOCAL_NED")
    assert (sp.x, sp.y, sp.z) == (5.0, 6.0, -7.0)
    assert peer.recv("SET_POSITION_TARGET_LOCAL_NED", timeout=0.05) is None
    assert link.setpoints_sent == 1


# ----------------------------------------------------------------------------- implausible telemetry
# A corrupted or forged message with the autopilot's own ids can carry anything MAVLink's
# float32 / int32 fields hold; the link refuses what no vehicle can mean (treated as no data:
# the last good value stays), counts it per kind and logs each kind once.
F32_MAX = 3.4028234663852886e38
LAT_300 = 3_000_000_000 - 2**32  # latitude 300 deg, wrapped into int32 (-129.5 deg)


@pytest.mark.parametrize(
    "values,kind",
    [
        ((float("nan"), 0, 0, 0, 0, 0), "not finite"),
        ((0, 0, 0, 0, float("-inf"), 0), "not finite"),
        ((F32_MAX, 0, 0, 0, 0, 0), "position out of range"),
        ((0, 0, -2.0e5, 0, 0, 0), "position out of range"),
        ((0, 0, 0, 1e30, 0, 0), "velocity out of range"),
        ((0, 0, 0, 0, 0, 250.0), "velocity out of range"),
    ],
)
def test_implausible_local_position_is_refused(adopted, values, kind):
    link, peer = adopted
    peer.send(peer.mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.5, 0.0, 0.0))
    assert wait_until(lambda: link.telemetry.position is not None)
    seen_at = link.telemetry.position_time
    peer.send(peer.mav.local_position_ned_encode(11, *values))
    _sync(link, peer)
    tel = link.snapshot()
    np.testing.assert_array_equal(tel.position, [1.0, 2.0, -3.0])
    np.testing.assert_array_equal(tel.velocity, [0.5, 0.0, 0.0])
    assert tel.position_time == seen_at and tel.position_boot_ms == 10  # no fresher position either
    assert link.refused == {f"LOCAL_POSITION_NED: {kind}": 1}


@pytest.mark.parametrize(
    "lat,lon,alt,kind",
    [
        (0x7FFFFFFF, 0x7FFFFFFF, 488000, "latitude/longitude out of range"),  # INT32_MAX: "unknown"
        (LAT_300, 85455940, 488000, "latitude/longitude out of range"),
        (90 * 10**7 + 1, 85455940, 488000, "latitude/longitude out of range"),
        (473977420, -180 * 10**7 - 1, 488000, "latitude/longitude out of range"),
        (0, 0, 488000, "latitude/longitude 0, 0 (no position)"),
        (473977420, 85455940, 0x7FFFFFFF, "altitude out of range"),
        (473977420, 85455940, -1_500_000, "altitude out of range"),
    ],
)
def test_an_origin_that_is_no_place_on_earth_is_never_a_frame_origin(adopted, lat, lon, alt, kind):
    link, peer = adopted
    peer.send(peer.mav.gps_global_origin_encode(lat, lon, alt, 0))
    peer.send(peer.mav.home_position_encode(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
    peer.send(peer.mav.global_position_int_encode(1, lat, lon, alt, 1000, 0, 0, 0, 0))
    _sync(link, peer)
    tel = link.snapshot()
    assert (
        tel.origin is None
        and tel.home is None
        and tel.altitude_amsl is None
        and tel.altitude_above_home is None
    )
    assert link.refused == {
        f"GPS_GLOBAL_ORIGIN: {kind}": 1,
        f"HOME_POSITION: {kind}": 1,
        f"GLOBAL_POSITION_INT: {kind}": 1,
    }
    # a real origin is taken, and a later impossible one does not replace it
    peer.send(peer.mav.gps_global_origin_encode(473977420, 85455940, 488000, 0))
    assert wait_until(lambda: link.telemetry.origin is not None)
    peer.send(peer.mav.gps_global_origin_encode(lat, lon, alt, 0))
    _sync(link, peer)
    assert link.telemetry.origin == pytest.approx((47.397742, 8.545594, 488.0), abs=1e-9)
    assert link.refused[f"GPS_GLOBAL_ORIGIN: {kind}"] == 2


def test_relative_altitude_out_of_range_is_refused(adopted):
    link, peer = adopted
    peer.send(peer.mav.global_position_int_encode(1, 473977420, 85455940, 491250, 2**31 - 1, 0, 0, 0, 0))
    _sync(link, peer)
    assert link.telemetry.altitude_amsl is None and link.telemetry.altitude_above_home is None
    assert link.refused == {"GLOBAL_POSITION_INT: relative altitude out of range": 1}


def test_unknown_landed_state_is_refused(adopted):
    link, peer = adopted
    peer.send(peer.mav.extended_sys_state_encode(0, mav.MAV_LANDED_STATE_IN_AIR))
    assert wait_until(lambda: link.telemetry.landed_state == mav.MAV_LANDED_STATE_IN_AIR)
    for bogus in (5, 77, 255):
        peer.send(peer.mav.extended_sys_state_encode(0, bogus))
    _sync(link, peer)
    assert link.telemetry.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert link.refused == {"EXTENDED_SYS_STATE: unknown landed_state": 3}


def test_heartbeats_that_are_not_this_autopilots_are_refused(adopted):
    """The autopilot and vehicle type of the first heartbeat taken are the autopilot's: a
    heartbeat with its ids that is a GCS's, has no autopilot, or is another autopilot's (a
    forger's, a misconfigured second autopilot) changes nothing."""
    link, peer = adopted
    before = link.snapshot()
    forged = [
        peer.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_PX4, ARMED, 4 << 16, 4),
        peer.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_INVALID, ARMED, 4 << 16, 4),
        peer.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, ARMED, 4, 4),
        peer.mav.heartbeat_encode(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, ARMED, 4 << 16, 4),
    ]
    for msg in forged:
        peer.send(msg)
    peer.send(peer.mav.local_position_ned_encode(1, 1.0, 0, 0, 0, 0, 0))  # a marker, no heartbeat
    assert wait_until(lambda: link.telemetry.position is not None)
    tel = link.snapshot()
    assert (tel.heartbeats, tel.base_mode, tel.custom_mode) == (
        before.heartbeats,
        before.base_mode,
        before.custom_mode,
    )
    assert (tel.autopilot, tel.vehicle_type) == (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR)
    assert link.refused == {
        "HEARTBEAT: not an autopilot's": 2,
        "HEARTBEAT: autopilot or vehicle type changed": 2,
    }
    # an unknown custom mode of the same autopilot is its mode: taken (the executor judges it)
    peer.send(peer.heartbeat(custom_mode=0xDEADBEEF))
    assert wait_until(lambda: link.telemetry.custom_mode == 0xDEADBEEF)


def test_adoption_skips_heartbeats_that_are_no_autopilots(link, peer):
    peer.send(peer.mav.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_PX4, 0, 0, 0))
    peer.send(peer.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0))
    peer.send(peer.heartbeat())
    assert wait_until(lambda: link.telemetry.heartbeats == 1)
    assert link.system_id == 7 and link.telemetry.autopilot == mav.MAV_AUTOPILOT_PX4


def test_command_ack_with_no_mav_result_is_not_taken(adopted):
    link, peer = adopted
    pending = link.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
    assert peer.recv("COMMAND_LONG") is not None
    peer.send(peer.mav.command_ack_encode(mav.MAV_CMD_COMPONENT_ARM_DISARM, 200, 0, 0, 1, 191))
    _sync(link, peer)
    assert pending.result is None and not pending.done  # not mistaken for a refusal
    assert link.refused == {"COMMAND_ACK: unknown result": 1}
    peer.send(
        peer.mav.command_ack_encode(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
    )
    assert wait_until(lambda: pending.accepted)


def test_each_refused_kind_is_logged_once(adopted, caplog):
    link, peer = adopted
    with caplog.at_level("WARNING", logger="companion.mavlink"):
        for _ in range(5):
            peer.send(peer.mav.local_position_ned_encode(1, float("nan"), 0, 0, 0, 0, 0))
            peer.send(peer.mav.extended_sys_state_encode(0, 99))
        _sync(link, peer)
    refusals = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(refusals) == 2, refusals
    assert link.refused == {
        "LOCAL_POSITION_NED: not finite": 5,
        "EXTENDED_SYS_STATE: unknown landed_state": 5,
    }


# ----------------------------------------------------------------------------- the connection under bad input
def _raw_v2(msg_id: int, payload: bytes, system: int = 7, component: int = 1, length=None) -> bytes:
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload) if length is None else length,
        0,
        0,
        0,
        system,
        component,
        msg_id & 0xFFFF,
        msg_id >> 16,
    )
    crc = bytearray(header[1:] + payload)
    if msg_id in mav.mavlink_map:
        crc.append(mav.mavlink_map[msg_id].crc_extra)
    return header + payload + struct.pack("<H", mavutil.x25crc(crc).crc)


def test_a_truncated_packet_does_not_swallow_the_next_datagram(adopted):
    """pymavlink parses UDP as one byte stream: a datagram holding only the start of a packet
    (here: "a 255-byte packet follows") would eat the real packets of the datagrams after it."""
    link, peer = adopted
    before = link.telemetry.heartbeats
    for _ in range(20):
        peer.conn.write(b"\xfd\xff")
        peer.send(peer.heartbeat())
    assert wait_until(lambda: link.telemetry.heartbeats == before + 20)
    assert link.connection.stats.refused["truncated packet"] == 20


def test_every_packet_of_a_datagram_is_parsed_before_the_next_datagram(adopted):
    """A datagram packed with many small broken packets must not leave a backlog in the
    parser: by the time a message is handled, nothing older is waiting behind it."""
    link, peer = adopted
    backlog = []
    handle = link._handle

    def spy(msg):
        backlog.append(link.connection.conn.mav.buf_len())
        handle(msg)

    link.connection._on_message = spy
    marker = bytes(peer.heartbeat().pack(peer.mav))
    for _ in range(200):
        peer.conn.write(b"\xfe\x00" * 200 + marker)  # 50 bad v1 packets, then a heartbeat
    assert wait_until(lambda: len(backlog) >= 150, 10.0)
    assert max(backlog) == 0, max(backlog)


def test_unknown_message_ids_are_counted_and_never_handed_on(adopted):
    link, peer = adopted
    seen = []
    handle = link._handle
    link.connection._on_message = lambda m: (seen.append(m.get_type()), handle(m))
    peer.conn.write(_raw_v2(42424, bytes(20)))
    peer.conn.write(_raw_v2(0xFFFFFF, b"\x01\x02"))
    _sync(link, peer)
    assert seen == ["HEARTBEAT"]
    assert link.connection.stats.refused["unknown message id"] == 2


def test_bad_crc_lengths_and_noise_leave_the_link_working(adopted):
    link, peer = adopted
    good = bytearray(peer.mav.local_position_ned_encode(5, 9.0, 0, 0, 0, 0, 0).pack(peer.mav))
    bad_crc = bytes(good[:-1]) + bytes([good[-1] ^ 0xFF])
    payload = bytes(good[10:-2])
    rng = np.random.default_rng(3)
    for datagram in [
        bad_crc,
        _raw_v2(32, payload, length=len(payload) + 7),
        _raw_v2(32, payload, length=3),
        bytes(rng.integers(0, 256, 300, dtype=np.uint8)),
        b"\xfe" * 40,
        b"\xfd\x09\x03",
    ]:
        peer.conn.write(datagram)
    peer.send(peer.mav.local_position_ned_encode(6, 1.0, 0, 0, 0, 0, 0))
    assert wait_until(lambda: link.telemetry.position_boot_ms == 6)
    stats = link.connection.stats
    assert stats.refused["bad CRC"] >= 1 and stats.reader_errors == 0 and not stats.handler_errors
    assert link.connection.alive


def test_a_failing_tlog_does_not_stop_the_link(port, peer):
    class FullDisk:
        def write(self, packet):
            raise OSError(28, "No space left on device")

    vl = VehicleLink(
        "alpha", f"udpin:127.0.0.1:{port}", source_system=1, source_component=191, tlog=FullDisk()
    ).start()
    try:
        peer.send(peer.heartbeat())
        peer.send(peer.mav.local_position_ned_encode(1, 1.0, 2.0, 3.0, 0, 0, 0))
        assert wait_until(lambda: vl.telemetry.position is not None)
        vl.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,))  # sending records too
        assert peer.recv("COMMAND_LONG") is not None
        assert not vl.connection.stats.handler_errors and vl.connection.alive
    finally:
        vl.close()


def test_a_forged_future_timestamp_does_not_lock_the_signer_out(port):
    """pymavlink stores a signing stream's timestamp before checking the signature: one packet
    with the real sender's ids, a wrong signature and a far-future timestamp would make every
    later genuine message of that sender a "replay". The connection stores it only for a
    correct signature."""
    key = bytes(range(32))
    got = []
    conn = MavConnection(
        f"udpin:127.0.0.1:{port}",
        source_system=1,
        source_component=191,
        on_message=lambda m: got.append(m.get_type()),
        name="gcs",
    )
    conn.enable_signing(key, lambda msg_id: msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT)
    conn.start()
    genuine = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=245, source_component=190, dialect="ardupilotmega"
    )
    genuine.setup_signing(key, sign_outgoing=True, link_id=0)
    forger = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    forger.signing.secret_key, forger.signing.sign_outgoing = bytes(32), True
    forger.signing.link_id, forger.signing.timestamp = 0, 2**48 - 2
    try:
        command = genuine.mav.command_long_encode(
            1, 191, mav.MAV_CMD_REQUEST_MESSAGE, 0, 253, 0, 0, 0, 0, 0, 0
        )
        genuine.mav.send(command)
        assert wait_until(lambda: got == ["COMMAND_LONG"])
        genuine.write(bytes(forger.command_long_encode(1, 191, 512, 0, 253, 0, 0, 0, 0, 0, 0).pack(forger)))
        genuine.mav.send(
            genuine.mav.command_long_encode(1, 191, mav.MAV_CMD_REQUEST_MESSAGE, 0, 253, 0, 0, 0, 0, 0, 0)
        )
        assert wait_until(lambda: got == ["COMMAND_LONG", "COMMAND_LONG"])
        assert conn.stats.refused["bad signature"] == 1
        # replays are still refused
        genuine.write(bytes(command.get_msgbuf()))
        genuine.mav.send(genuine.mav.heartbeat_encode(6, 8, 0, 0, 0))  # passes unsigned: a marker
        assert wait_until(lambda: got[-1] == "HEARTBEAT")
        assert got.count("COMMAND_LONG") == 2 and conn.stats.refused["bad signature"] == 2
    finally:
        genuine.close()
        conn.close()
