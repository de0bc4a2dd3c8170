"""ArduPilot-flavored vehicle driven with plain pymavlink: the GUIDED flight, Copter's
refusals (MAV_RESULT_FAILED), GUID_TIMEOUT and stream requests.

Like a real ArduCopter (SRn_* defaults 0), the vehicle streams nothing but HEARTBEAT until
the client asks: every test requests its telemetry first (``request_streams``)."""

from __future__ import annotations

import math
import time

import pytest
from conftest import NAN, first_truth, wait_truth
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.modes import CopterMode
from companion.sim import VehicleSpec

GUIDED, LOITER, LAND, STABILIZE = (
    int(CopterMode.GUIDED),
    int(CopterMode.LOITER),
    int(CopterMode.LAND),
    int(CopterMode.STABILIZE),
)


def min_jerk(t: float, duration: float, distance: float):
    s = min(max(t / duration, 0.0), 1.0)
    return (
        distance * (10 * s**3 - 15 * s**4 + 6 * s**5),
        distance * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
        distance * (60 * s - 180 * s**2 + 120 * s**3) / duration**2,
    )


def request_streams(client, rate_hz: int = 10) -> None:
    """What a GCS does on connecting to ArduPilot: all SRn groups on, plus
    EXTENDED_SYS_STATE, which is in no group (SET_MESSAGE_INTERVAL only)."""
    client.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_ALL, rate_hz, 1))
    assert (
        client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000)
        == mav.MAV_RESULT_ACCEPTED
    )
    assert client.wait_message("GLOBAL_POSITION_INT", 2.0)


def set_mode(client, mode: int) -> int:
    return client.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def guided_takeoff(client, height: float) -> None:
    assert client.wait_for(
        lambda: client.latest.get("GPS_RAW_INT") is not None and client.latest["GPS_RAW_INT"].fix_type >= 3,
        5.0,
    )
    assert set_mode(client, GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert client.wait_heartbeat_where(lambda hb: hb.custom_mode == GUIDED, 3.0)
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, height) == mav.MAV_RESULT_ACCEPTED
    assert client.wait_message("GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > (height - 0.2) * 1000)


@pytest.mark.timeout(90)
def test_pymavlink_flies_ardupilot_vehicle_in_guided(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="ardupilot")])
    client = clients(port)
    hb = client.heartbeat()
    request_streams(client)
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == STABILIZE  # Copter boots in STABILIZE
    # Faster descent for the test (LAND_SPEED is an INT16 parameter, cm/s, C-cast encoded).
    value = client.param_set("LAND_SPEED", 150, mav.MAV_PARAM_TYPE_INT16)
    assert value is not None and value.param_value == 150.0
    assert value.param_type == mav.MAV_PARAM_TYPE_INT16

    guided_takeoff(client, 5.0)
    assert fleet.truth(0).position[2] == pytest.approx(-5.0, abs=0.3)
    # GCS_MAVLINK_Copter::landed_state(): the climb is reported as TAKEOFF.
    assert any(
        m.landed_state == mav.MAV_LANDED_STATE_TAKEOFF for _, m in client.history["EXTENDED_SYS_STATE"]
    )
    assert client.wait_message(
        "EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    )

    start = client.latest["LOCAL_POSITION_NED"]
    n0, e0, d0 = start.x, start.y, -5.0
    duration, distance = 5.0, 10.0
    t0 = time.monotonic()
    while True:
        t = time.monotonic() - t0
        p, v, a = min_jerk(t, duration, distance)
        client.set_position_target((n0, e0 + p, d0), (0.0, v, 0.0), (0.0, a, 0.0), yaw=0.0)
        if t > duration + 2.0:
            break
        time.sleep(0.02)
    goal = (n0, e0 + distance, d0)
    assert wait_truth(fleet, 0, lambda s: math.dist(s.position, goal) < 0.2, 5.0)
    assert client.wait_message(
        "LOCAL_POSITION_NED", 2.0, lambda lp: math.dist((lp.x, lp.y, lp.z), goal) < 0.25
    )
    assert client.custom_mode == GUIDED

    assert client.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, 0) == mav.MAV_RESULT_ACCEPTED
    assert client.wait_heartbeat_where(lambda hb: hb.custom_mode == LAND, 3.0)
    assert client.wait_message(
        "EXTENDED_SYS_STATE", 2.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_LANDING
    )
    # ArduPilot disarms by itself in LAND, once the land detector has confirmed the
    # touchdown and the motors have spooled down: 3-3.5 s after touchdown (sim clock).
    touchdown = first_truth(fleet, 0, lambda s: s.on_ground, 15.0)
    assert touchdown is not None and touchdown.armed
    disarmed = first_truth(fleet, 0, lambda s: not s.armed, 6.0)
    assert disarmed is not None
    assert 3.0 <= disarmed.time - touchdown.time <= 3.5
    assert client.wait_heartbeat_where(lambda hb: not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 3.0)
    assert client.wait_message(
        "EXTENDED_SYS_STATE", 2.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    )
    truth = fleet.truth(0)
    assert not truth.armed and truth.on_ground
    assert math.hypot(truth.position[0] - goal[0], truth.position[1] - goal[1]) < 0.3


@pytest.mark.timeout(60)
def test_ardupilot_refusals_are_failed_on_the_wire(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="ardupilot", gps_delay=4.0)])
    client = clients(port)
    client.heartbeat()
    request_streams(client)
    # Before the EKF has a position GLOBAL_POSITION_INT is streamed anyway (zeros).
    gp = client.wait_message("GLOBAL_POSITION_INT", 2.0)
    assert gp is not None and (gp.lat, gp.lon) == (0, 0) and not fleet.truth(0).failsafe
    assert "LOCAL_POSITION_NED" not in client.latest  # no EKF origin yet
    # Disarmed, mode changes are not checked (mode.cpp: ignore_checks = !armed): GUIDED is
    # accepted without a position; arming is what fails.
    assert set_mode(client, GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert client.wait_heartbeat_where(lambda hb: hb.custom_mode == GUIDED, 2.0)
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    assert any("Need Position Estimate" in t for t in client.statustexts), client.statustexts
    # Takeoff disarmed: refused.
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5) == mav.MAV_RESULT_FAILED
    assert fleet.truth(0).on_ground
    # Unknown mode number.
    assert set_mode(client, 99) == mav.MAV_RESULT_FAILED
    # SET_MODE (11) is obeyed, but since 4.6 gets no COMMAND_ACK.
    before = time.monotonic()
    client.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER))
    assert client.wait_heartbeat_where(lambda hb: hb.custom_mode == LOITER, 2.0)
    assert client.wait_message("COMMAND_ACK", 1.0, after=before) is None
    # ArduPilot accepts broadcast (target_system 0) commands.
    before = time.monotonic()
    client.send(
        mav.MAVLink_command_long_message(
            0, 0, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0
        )
    )
    ack = client.wait_message(
        "COMMAND_ACK", 2.0, lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE, after=before
    )
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED

    # After the fix: GUIDED is accepted, takeoff while disarmed still fails.
    assert client.wait_message("GPS_RAW_INT", 6.0, lambda m: m.fix_type >= 3)
    assert set_mode(client, GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5) == mav.MAV_RESULT_FAILED
    # Arming in LAND is refused ("Mode not armable").
    assert set_mode(client, LAND) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    assert not client.wait_heartbeat_where(lambda hb: hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 1.5)

    # In flight: disarm refused, the vehicle stays armed and airborne.
    assert set_mode(client, GUIDED) == mav.MAV_RESULT_ACCEPTED
    client.param_set("WPNAV_SPEED_UP", 400.0)
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 3) == mav.MAV_RESULT_ACCEPTED
    # Asking for GUIDED again mid-climb changes nothing (Copter's set_mode() returns at once
    # when the mode is unchanged): the takeoff goes on to 3 m.
    assert wait_truth(fleet, 0, lambda s: s.position[2] < -0.8, 6.0)
    assert fleet.truth(0).position[2] > -2.0
    assert set_mode(client, GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert wait_truth(fleet, 0, lambda s: s.position[2] < -2.8, 6.0)
    assert (
        client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5) == mav.MAV_RESULT_FAILED
    )  # already flying
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_FAILED
    assert fleet.truth(0).armed and not fleet.truth(0).on_ground
    # Forced disarm (21196) is obeyed even in flight.
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mav.MAV_RESULT_ACCEPTED
    assert wait_truth(fleet, 0, lambda s: s.on_ground and not s.armed, 5.0)


@pytest.mark.timeout(60)
def test_ardupilot_guid_timeout_stops_the_vehicle(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="ardupilot", params={"WPNAV_SPEED_UP": 400})])
    client = clients(port)
    client.heartbeat()
    request_streams(client)
    assert client.param_set("GUID_TIMEOUT", 1.0).param_value == pytest.approx(1.0)
    guided_takeoff(client, 3.0)
    time.sleep(0.5)

    # A single velocity target: 2 m/s east. It is flown until GUID_TIMEOUT, then the
    # vehicle stops where it is (velocity zeroed), still in GUIDED. Timed on the sim clock:
    # from the target's arrival to the moment the velocity target is zeroed (braking starts).
    client.set_position_target(velocity=(0.0, 2.0, 0.0), yaw=0.0)
    assert first_truth(fleet, 0, lambda s: s.setpoint_velocity[1] == 2.0, 1.0)
    received = fleet.call(lambda v: v.external.received_at, 0)
    assert wait_truth(fleet, 0, lambda s: s.velocity[1] > 1.5, 1.0)
    brake = first_truth(fleet, 0, lambda s: s.setpoint_velocity[1] == 0.0, 3.0)
    assert brake is not None
    assert brake.time - received == pytest.approx(1.0, abs=0.05)  # GUID_TIMEOUT
    assert brake.velocity[1] > 1.5  # it was still flying the target when the timeout fired
    assert wait_truth(fleet, 0, lambda s: s.velocity[1] < 0.1, 3.0)
    east = fleet.truth(0).position[1]
    time.sleep(1.5)
    s = fleet.truth(0)
    assert abs(s.velocity[1]) < 0.1 and abs(s.position[1] - east) < 0.6
    assert client.custom_mode == GUIDED

    # pos + vel target: as in mode_guided.cpp the position target is advanced by the
    # velocity target every loop until GUID_TIMEOUT, which zeroes the velocity: the vehicle
    # stops about v * GUID_TIMEOUT (1 m) beyond the last position target it was sent.
    target = (s.position[0] + 4.0, s.position[1], -3.0)
    client.set_position_target(target, (1.0, 0.0, 0.0), yaw=0.0)
    assert first_truth(fleet, 0, lambda s: s.setpoint_velocity[0] == 1.0, 1.0)
    received = fleet.call(lambda v: v.external.received_at, 0)
    brake = first_truth(fleet, 0, lambda s: s.setpoint_velocity[0] == 0.0, 3.0)
    assert brake is not None
    assert brake.time - received == pytest.approx(1.0, abs=0.05)
    advanced = (target[0] + 1.0 * 1.0, target[1], target[2])  # v * GUID_TIMEOUT further on
    assert math.dist(brake.setpoint_position, advanced) < 0.02
    assert wait_truth(
        fleet, 0, lambda s: math.dist(s.position, advanced) < 0.15 and math.hypot(*s.velocity) < 0.1, 8.0
    )
    time.sleep(1.0)
    s = fleet.truth(0)
    assert math.dist(s.position, advanced) < 0.15 and s.position[0] > target[0] + 0.7
    assert client.custom_mode == GUIDED


@pytest.mark.timeout(30)
def test_ardupilot_streams_nothing_until_asked_then_per_group(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="ardupilot")])
    client = clients(port)
    client.heartbeat()
    # A fresh link: Copter's SRn_* defaults are 0, so only HEARTBEAT (and STATUSTEXT, and a
    # TIMESYNC request every 10 s) arrive until the client asks.
    start = dict(client.counts)
    time.sleep(2.0)
    new = {k for k, n in client.counts.items() if n > start.get(k, 0)}
    assert "HEARTBEAT" in new and new <= {"HEARTBEAT", "STATUSTEXT", "TIMESYNC"}, new
    result, interval = client.request(
        mav.MAV_CMD_GET_MESSAGE_INTERVAL, "MESSAGE_INTERVAL", mav.MAVLINK_MSG_ID_TIMESYNC
    )
    assert result == mav.MAV_RESULT_ACCEPTED and interval.interval_us == 10_000_000

    client.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_POSITION, 25, 1))
    time.sleep(0.3)
    assert client.count_over("GLOBAL_POSITION_INT", 2.0) / 2.0 == pytest.approx(25.0, rel=0.2)
    assert client.counts["ATTITUDE"] == 0  # other groups untouched
    client.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_ALL, 4, 1))
    time.sleep(0.3)
    assert client.count_over("ATTITUDE", 2.0) / 2.0 == pytest.approx(4.0, abs=1.0)
    # EXTENDED_SYS_STATE is in no stream group: only SET_MESSAGE_INTERVAL turns it on.
    assert client.counts["EXTENDED_SYS_STATE"] == 0
    assert (
        client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 500_000)
        == mav.MAV_RESULT_ACCEPTED
    )
    assert client.count_over("EXTENDED_SYS_STATE", 2.0) / 2.0 == pytest.approx(2.0, abs=0.6)
    client.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_POSITION, 0, 0))
    time.sleep(0.3)
    assert client.count_over("GLOBAL_POSITION_INT", 1.0) == 0
    assert client.count_over("ATTITUDE", 1.0) > 2
    # 4.7 names the system id MAV_SYSID (SYSID_THISMAV is gone).
    sysid = client.param_get("MAV_SYSID")
    assert sysid is not None and sysid.param_value == 1.0
    assert client.param_get("SYSID_THISMAV", timeout=1.0) is None
    # HOME_POSITION / GPS_GLOBAL_ORIGIN on request (ArduPilot does not stream them).
    result, home = client.request(
        mav.MAV_CMD_REQUEST_MESSAGE, "HOME_POSITION", mav.MAVLINK_MSG_ID_HOME_POSITION
    )
    assert result == mav.MAV_RESULT_ACCEPTED
    assert home is not None and home.latitude == 473977420
