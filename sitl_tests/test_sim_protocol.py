"""MAVLink protocol surface of the PX4 flavor: HEARTBEAT, stream rates, message interval and
request commands, the parameter protocol, ping / timesync, global/local consistency."""

from __future__ import annotations

import math
import struct
import time

import pytest
from conftest import px4_mode
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.sim import VehicleSpec
from companion.sim.geo import LocalProjection

ACCEPTED = mav.MAV_RESULT_ACCEPTED


@pytest.fixture
def px4(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", system_id=7)])
    client = clients(port, target_system=7)
    client.heartbeat()
    return fleet, client


@pytest.mark.timeout(30)
def test_heartbeat_and_onboard_stream_rates(px4):
    fleet, client = px4
    hb = client.heartbeat()
    assert client.latest["HEARTBEAT"].get_srcSystem() == 7
    assert client.latest["HEARTBEAT"].get_srcComponent() == 1
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == (4 << 16) | (3 << 24) == px4_mode("AUTO.LOITER")
    assert hb.system_status == mav.MAV_STATE_STANDBY

    start = dict(client.counts)
    time.sleep(3.0)
    rate = {k: (client.counts[k] - start.get(k, 0)) / 3.0 for k in client.counts}
    # PX4's onboard-link rates.
    expected = {
        "HEARTBEAT": 1,
        "SYS_STATUS": 5,
        "EXTENDED_SYS_STATE": 5,
        "ATTITUDE": 100,
        "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 30,
        "GLOBAL_POSITION_INT": 50,
        "ALTITUDE": 10,
        "GPS_RAW_INT": 5,
    }
    for name, hz in expected.items():
        assert rate.get(name, 0.0) == pytest.approx(hz, rel=0.2, abs=0.5), (name, rate)
    assert rate.get("HOME_POSITION", 0) > 0 and rate.get("BATTERY_STATUS", 0) > 0
    status = client.latest["SYS_STATUS"]
    for bit in (
        mav.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
        mav.MAV_SYS_STATUS_SENSOR_3D_MAG,
        mav.MAV_SYS_STATUS_SENSOR_GPS,
    ):
        assert status.onboard_control_sensors_present & bit
        assert status.onboard_control_sensors_health & bit
    # PX4 reports pre-arm readiness in health only (streams/SYS_STATUS.hpp), never in present
    assert status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert not status.onboard_control_sensors_present & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert not status.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    assert client.latest["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_ON_GROUND


@pytest.mark.timeout(30)
def test_set_message_interval_and_request_message(px4):
    fleet, client = px4
    lp = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, lp, 200_000) == ACCEPTED  # 5 Hz
    time.sleep(0.3)
    assert client.count_over("LOCAL_POSITION_NED", 2.0) / 2.0 == pytest.approx(5.0, abs=1.0)
    result, reply = client.request(mav.MAV_CMD_GET_MESSAGE_INTERVAL, "MESSAGE_INTERVAL", lp)
    assert result == ACCEPTED and reply.message_id == lp and reply.interval_us == 200_000
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, lp, -1) == ACCEPTED  # off
    time.sleep(0.3)
    assert client.count_over("LOCAL_POSITION_NED", 1.0) == 0
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, lp, 0) == ACCEPTED  # default
    time.sleep(0.3)
    assert client.count_over("LOCAL_POSITION_NED", 2.0) / 2.0 == pytest.approx(30.0, rel=0.2)

    result, version = client.request(
        mav.MAV_CMD_REQUEST_MESSAGE, "AUTOPILOT_VERSION", mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    )
    assert result == ACCEPTED
    caps = version.capabilities
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert version.flight_sw_version >> 24 == 1

    home = fleet.vehicle(0).cfg.home
    result, origin = client.request(
        mav.MAV_CMD_REQUEST_MESSAGE, "GPS_GLOBAL_ORIGIN", mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
    )
    assert result == ACCEPTED
    assert (origin.latitude, origin.longitude) == (round(home.lat * 1e7), round(home.lon * 1e7))
    assert origin.altitude == round(home.alt * 1000)
    result, home_msg = client.request(
        mav.MAV_CMD_REQUEST_MESSAGE, "HOME_POSITION", mav.MAVLINK_MSG_ID_HOME_POSITION
    )
    assert result == ACCEPTED and home_msg.latitude == round(home.lat * 1e7)
    assert (home_msg.x, home_msg.y, home_msg.z) == (0.0, 0.0, 0.0)
    # A message the vehicle cannot produce, and a command it does not know.
    assert (
        client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION)
        == mav.MAV_RESULT_DENIED
    )
    assert client.command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500) == mav.MAV_RESULT_UNSUPPORTED
    # ACKs are addressed to the sender.
    ack = client.acks[-1][1]
    assert (ack.target_system, ack.target_component) == (245, 190)
    assert ack.get_srcSystem() == 7 and ack.get_srcComponent() == 1


@pytest.mark.timeout(30)
def test_parameter_protocol(px4):
    fleet, client = px4
    client.send(mav.MAVLink_param_request_list_message(7, 1))
    assert client.wait_for(lambda: len(client.param_values) > 30, 3.0)
    any_value = next(iter(client.param_values.values()))
    count = any_value.param_count
    assert client.wait_for(lambda: len(client.param_values) == count, 3.0)
    assert sorted(v.param_index for v in client.param_values.values()) == list(range(count))

    v = client.param_get("COM_OF_LOSS_T")
    assert v.param_type == mav.MAV_PARAM_TYPE_REAL32 and v.param_value == pytest.approx(1.0)
    # PX4 sends INT32 parameters bytewise in the float field.
    sysid = client.param_get("MAV_SYS_ID")
    assert sysid.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 7
    raw = struct.unpack("<f", struct.pack("<i", 4))[0]
    echoed = client.param_set("COM_OBL_RC_ACT", raw, mav.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", echoed.param_value))[0] == 4
    assert fleet.vehicle(0).params["COM_OBL_RC_ACT"] == 4
    echoed = client.param_set("MPC_XY_P", 1.25)
    assert echoed.param_value == pytest.approx(1.25)
    assert fleet.vehicle(0).controller.gains.pos_p_xy == pytest.approx(1.25)  # live
    assert client.param_set("NO_SUCH_PARAM", 1.0, timeout=1.0) is None
    client.param_values.clear()
    client.send(mav.MAVLink_param_request_read_message(7, 1, b"", 0))  # by index
    assert client.wait_for(lambda: len(client.param_values) == 1, 2.0)
    assert next(iter(client.param_values.values())).param_index == 0


@pytest.mark.timeout(30)
def test_ping_timesync_and_position_consistency(px4):
    fleet, client = px4
    sent = time.monotonic()
    client.send(mav.MAVLink_ping_message(123456, 42, 0, 0))
    pong = client.wait_message("PING", 2.0, lambda m: m.seq == 42, after=sent)
    assert pong and pong.time_usec == 123456 and pong.target_system == 245
    sent = time.monotonic()
    client.send(mav.MAVLink_timesync_message(0, 987654321))
    ts = client.wait_message("TIMESYNC", 2.0, lambda m: m.ts1 == 987654321, after=sent)
    assert ts and ts.tc1 > 0

    gp = client.wait_message("GLOBAL_POSITION_INT", 2.0)
    lp = client.latest["LOCAL_POSITION_NED"]
    assert client.wait_for(lambda: "GPS_GLOBAL_ORIGIN" in client.latest, 2.0)
    origin = client.latest["GPS_GLOBAL_ORIGIN"]
    proj = LocalProjection(fleet.vehicle(0).cfg.home)
    n, e, d = proj.to_local(type(fleet.vehicle(0).cfg.home)(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3))
    assert math.dist((n, e, d), (lp.x, lp.y, lp.z)) < 0.05
    assert origin.latitude == gp.lat and gp.relative_alt == 0


@pytest.mark.timeout(30)
def test_a_second_client_does_not_steal_the_telemetry(px4):
    # PX4 keeps the first sender it hears as its peer; a second client talking to the
    # same API port later must not split the telemetry (follow_sender="first").
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mav2

    fleet, client = px4
    assert client.param_get("MAV_SYS_ID") is not None  # the first client has talked
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.bind(("127.0.0.1", 0))
        other.settimeout(0.2)
        enc = mav2.MAVLink(None, srcSystem=246, srcComponent=190)
        hb = mav2.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        for _ in range(5):
            other.sendto(hb.pack(enc), fleet.api_address(0))
            time.sleep(0.05)
        time.sleep(0.2)
        assert client.count_over("GLOBAL_POSITION_INT", 1.0) == pytest.approx(50, rel=0.2)
        got = 0
        try:
            while True:
                got += len(other.recv(65535))
        except TimeoutError:
            pass
        assert got == 0
    finally:
        other.close()


def test_udp_link_follow_sender_policies():
    from companion.mavlink.link import UdpLink

    def hb():
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)

    with (
        UdpLink(source_system=1, source_component=1) as first,
        UdpLink(source_system=1, source_component=1, follow_sender="last") as last,
        UdpLink(source_system=200, source_component=1) as a,
        UdpLink(source_system=201, source_component=1) as b,
    ):
        for vehicle in (first, last):
            for sender in (a, b):
                sender.remote = vehicle.local_address
                sender.send(hb())
                deadline = time.monotonic() + 1.0
                while not vehicle.receive() and time.monotonic() < deadline:
                    time.sleep(0.01)
        assert first.remote == a.local_address  # locked onto the first sender
        assert last.remote == b.local_address  # follows the last one
