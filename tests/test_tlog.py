"""The .tlog recording of UdpLink (batched datagrams) and MavConnection (reader thread), read
back with pymavlink message by message."""

from __future__ import annotations

import os
import select
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil: speak MAVLink 2

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from companion.mavlink.connection import MavConnection  # noqa: E402
from companion.mavlink.link import UdpLink  # noqa: E402
from companion.mavlink.tlog import TlogWriter  # noqa: E402
from tests.helpers import free_udp_port, wait_until  # noqa: E402


def _messages(enc: mav.MAVLink) -> list:
    """Ten different messages with recognisable values, as a sender would encode them."""
    return [
        enc.heartbeat_encode(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 209, 6 << 16, mav.MAV_STATE_ACTIVE
        ),
        enc.sys_status_encode(1 << 28, 1 << 28, 1 << 28, 250, 12100, -1, 88, 0, 0, 0, 0, 0, 0),
        enc.local_position_ned_encode(1234, 1.5, -2.25, -3.125, 0.5, 0.25, -0.125),
        enc.global_position_int_encode(1235, 473977420, 85455940, 491250, 3250, 10, -20, 5, 9000),
        enc.statustext_encode(mav.MAV_SEVERITY_INFO, b"takeoff detected"),
        enc.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0),
        enc.attitude_encode(1236, 0.01, -0.02, 1.5, 0.001, 0.002, 0.003),
        enc.gps_global_origin_encode(473977420, 85455940, 488000, 0),
        enc.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, mav.MAV_LANDED_STATE_IN_AIR),
        enc.set_position_target_local_ned_encode(
            1237, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1024, 1, 2, -3, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, 0, 0
        ),
    ]


def _read_tlog(path) -> list:
    """Every message pymavlink reads back from the tlog, BAD_DATA included."""
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    out = []
    try:
        while True:
            m = log.recv_match()
            if m is None:
                break
            out.append(m)
    finally:
        log.close()
    return out


def _raw_records(path) -> list:
    """(timestamp_us, packet bytes) of every record, parsed by hand (MAVLink 2, unsigned)."""
    data = open(path, "rb").read()
    records, i = [], 0
    while i < len(data):
        (stamp,) = struct.unpack(">Q", data[i : i + 8])
        assert data[i + 8] == 0xFD, "MAVLink 2 packet expected after each timestamp"
        length = 10 + data[i + 9] + 2 + (13 if data[i + 10] & 1 else 0)
        records.append((stamp, data[i + 8 : i + 8 + length]))
        i += 8 + length
    assert i == len(data)
    return records


def _drain(link: UdpLink, want: int, timeout_s: float = 2.0) -> list:
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        select.select([link.fileno()], [], [], 0.05)
        got.extend(link.receive())
    return got


# ----------------------------------------------------------------------------- UdpLink


def test_tlog_writer_record_format(tmp_path):
    path = tmp_path / "sub" / "w.tlog"  # parent folders are created
    enc = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    packets = [bytes(m.pack(enc)) for m in _messages(enc)[:3]]
    with TlogWriter(path) as w:
        w.write(packets[0], unix_time=1700000000.123456)
        w.write(packets[1], unix_time=1700000001.0)
        before = time.time()
        w.write(packets[2])
        after = time.time()
        assert w.records == 3
    w.write(packets[0])  # after close: ignored, no exception
    records = _raw_records(path)
    assert [r[1] for r in records] == packets
    assert records[0][0] == 1700000000123456
    assert records[1][0] == 1700000001000000
    assert before * 1e6 - 1 <= records[2][0] <= after * 1e6 + 1


def test_tlog_writer_appends(tmp_path):
    path = tmp_path / "a.tlog"
    enc = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    hb = bytes(_messages(enc)[0].pack(enc))
    for _ in range(2):
        with TlogWriter(path) as w:
            w.write(hb)
    assert len(_raw_records(path)) == 2


def test_batched_datagram_is_logged_message_by_message(tmp_path):
    in_log = TlogWriter(tmp_path / "in.tlog")
    out_log = TlogWriter(tmp_path / "out.tlog")
    receiver = UdpLink(("127.0.0.1", 0), source_system=1, source_component=191, tlog=in_log)
    sender = UdpLink(
        ("127.0.0.1", 0),
        remote=receiver.local_address,
        source_system=7,
        source_component=1,
        batch_bytes=1200,
        tlog=out_log,
        follow_sender="never",
    )
    try:
        sent = _messages(sender.mav)
        for m in sent:
            sender.send(m)
        assert sender.stats.messages_out == 10
        assert sender.stats.datagrams_out == 0  # all still batched: < 1200 bytes
        sender.flush()
        assert sender.stats.datagrams_out == 1
        sender.flush()  # nothing pending: no empty datagram
        assert sender.stats.datagrams_out == 1
        got = _drain(receiver, 10)
        assert receiver.stats.datagrams_in == 1  # several packets in one datagram
        assert receiver.stats.messages_in == 10
        assert receiver.stats.bad_data == 0
        assert [m.get_type() for m in got] == [m.get_type() for m in sent]
        assert all(m.get_srcSystem() == 7 and m.get_srcComponent() == 1 for m in got)
    finally:
        sender.close()
        receiver.close()
        in_log.close()
        out_log.close()

    back = _read_tlog(tmp_path / "in.tlog")
    assert [m.get_type() for m in back] == [m.get_type() for m in sent]
    assert "BAD_DATA" not in [m.get_type() for m in back]
    for a, b in zip(back, sent):  # the same packets, hence the same contents
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf()), a.get_type()
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(),
            b.get_srcComponent(),
            b.get_seq(),
        )
    lp = back[2]
    assert (lp.x, lp.y, lp.z) == (1.5, -2.25, -3.125)
    assert back[3].alt == 491250 and back[4].text == "takeoff detected"
    # what went out (logged by the sender, one record per packet) is byte for byte what came in
    in_packets = [r[1] for r in _raw_records(tmp_path / "in.tlog")]
    out_packets = [r[1] for r in _raw_records(tmp_path / "out.tlog")]
    assert in_packets == out_packets and len(in_packets) == 10
    stamps = [r[0] for r in _raw_records(tmp_path / "in.tlog")]
    assert stamps == sorted(stamps) and abs(stamps[-1] / 1e6 - time.time()) < 60


def test_batching_splits_at_the_datagram_size(tmp_path):
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.settimeout(1.0)
    sender = UdpLink(
        ("127.0.0.1", 0), remote=raw.getsockname(), source_system=7, source_component=1, batch_bytes=1200
    )
    try:
        packets = []
        for i in range(100):
            m = sender.mav.local_position_ned_encode(i, i + 0.5, -1.5, -2.5, 0.25, 0.5, -0.75)
            sender.send(m)
            packets.append(bytes(m.get_msgbuf()))
        sender.flush()
        datagrams = []
        while sum(len(d) for d in datagrams) < sum(len(p) for p in packets):
            datagrams.append(raw.recvfrom(65535)[0])
    finally:
        sender.close()
        raw.close()
    assert len(packets[0]) == 40  # 28-byte payload, nothing trimmed
    assert len(datagrams) == sender.stats.datagrams_out == 4  # 30 packets (1200 bytes) each, then 10
    assert all(len(d) <= 1200 for d in datagrams)
    assert all(len(d) > 2 * len(packets[0]) for d in datagrams[:-1])  # really batched
    assert b"".join(datagrams) == b"".join(packets)  # whole packets, in order


def test_unbatched_link_sends_one_datagram_per_message(tmp_path):
    receiver = UdpLink(("127.0.0.1", 0), source_system=1, source_component=191)
    sender = UdpLink(("127.0.0.1", 0), remote=receiver.local_address, source_system=7, source_component=1)
    try:
        for m in _messages(sender.mav)[:4]:
            sender.send(m)
        assert sender.stats.datagrams_out == 4
        assert len(_drain(receiver, 4)) == 4
        assert receiver.stats.datagrams_in == 4
    finally:
        sender.close()
        receiver.close()


def test_udplink_counts_bad_data_and_keeps_good_packets(tmp_path):
    log = TlogWriter(tmp_path / "bad.tlog")
    receiver = UdpLink(("127.0.0.1", 0), source_system=1, source_component=191, tlog=log)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        enc = mav.MAVLink(None, srcSystem=7, srcComponent=1)
        msgs = _messages(enc)
        good1, good2 = bytes(msgs[0].pack(enc)), bytes(msgs[2].pack(enc))
        broken = bytearray(msgs[6].pack(enc))
        broken[-1] ^= 0xFF  # CRC
        raw.sendto(good1 + bytes(broken) + good2, receiver.local_address)
        got = []
        deadline = time.monotonic() + 2.0
        while len(got) < 2 and time.monotonic() < deadline:
            select.select([receiver.fileno()], [], [], 0.05)
            got.extend(receiver.receive())
        assert [m.get_type() for m in got] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
        assert receiver.stats.bad_data >= 1
    finally:
        raw.close()
        receiver.close()
        log.close()
    assert [m.get_type() for m in _read_tlog(tmp_path / "bad.tlog")] == ["HEARTBEAT", "LOCAL_POSITION_NED"]


# ----------------------------------------------------------------------------- MavConnection


class _Recorder:
    """on_message handler: records every message; raises for ATTITUDE."""

    def __init__(self) -> None:
        self.messages = []

    def __call__(self, msg) -> None:
        self.messages.append(msg)
        if msg.get_type() == "ATTITUDE":
            raise RuntimeError("handler bug")

    def types(self) -> list:
        return [m.get_type() for m in self.messages]


def test_mav_connection_survives_handler_errors_and_logs_both_directions(tmp_path):
    port = free_udp_port()
    log = TlogWriter(tmp_path / "conn.tlog")
    handler = _Recorder()
    conn = MavConnection(
        f"udpin:127.0.0.1:{port}",
        source_system=1,
        source_component=191,
        on_message=handler,
        tlog=log,
        name="test",
    ).start()
    peer = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=7, source_component=1, dialect="ardupilotmega"
    )
    try:
        enc = peer.mav
        msgs = _messages(enc)
        peer.mav.send(msgs[0])  # HEARTBEAT
        assert wait_until(lambda: handler.types() == ["HEARTBEAT"])
        # a deliberately broken packet (bad CRC), in its own datagram
        broken = bytearray(msgs[2].pack(enc))
        broken[-2] ^= 0x5A
        peer.write(bytes(broken))
        peer.mav.send(msgs[6])  # ATTITUDE: the handler raises
        peer.mav.send(msgs[6])  # ... twice
        # several packets in one datagram
        peer.write(b"".join(bytes(m.pack(enc)) for m in (msgs[3], msgs[4], msgs[7])))
        peer.mav.send(msgs[8])
        expected_in = [
            "HEARTBEAT",
            "ATTITUDE",
            "ATTITUDE",
            "GLOBAL_POSITION_INT",
            "STATUSTEXT",
            "GPS_GLOBAL_ORIGIN",
            "EXTENDED_SYS_STATE",
        ]
        assert wait_until(lambda: len(handler.messages) >= len(expected_in))
        assert handler.types() == expected_in  # later messages still delivered, in order
        assert conn.stats.handler_errors == {"ATTITUDE": 2}
        assert conn.stats.bad_data >= 1
        assert conn.stats.messages_in == len(expected_in)
        assert conn.stats.reader_errors == 0
        assert 0 < time.monotonic() - conn.stats.last_message < 5.0
        assert handler.messages[3].alt == 491250 and handler.messages[4].text == "takeoff detected"

        # outgoing: reaches the peer, counted, logged
        conn.send(
            conn.mav.command_long_encode(7, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        )
        conn.send(
            conn.mav.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        )
        cmd = peer.recv_match(type="COMMAND_LONG", blocking=True, timeout=2.0)
        assert cmd is not None
        assert (cmd.target_system, cmd.target_component, cmd.command, cmd.param1) == (
            7,
            1,
            mav.MAV_CMD_COMPONENT_ARM_DISARM,
            1.0,
        )
        assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (1, 191)
        assert conn.stats.messages_out == 2
    finally:
        conn.close()
        peer.close()
        log.close()
    assert not conn._thread.is_alive()

    back = _read_tlog(tmp_path / "conn.tlog")
    types = [m.get_type() for m in back]
    assert "BAD_DATA" not in types
    assert types == expected_in + ["COMMAND_LONG", "HEARTBEAT"]
    sources = [(m.get_srcSystem(), m.get_srcComponent()) for m in back]
    assert sources == [(7, 1)] * len(expected_in) + [(1, 191)] * 2
    assert back[3].lat == 473977420 and back[-2].command == mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert len(_raw_records(tmp_path / "conn.tlog")) == len(expected_in) + 2


def test_mav_connection_send_before_any_peer_does_not_raise(tmp_path):
    port = free_udp_port()
    conn = MavConnection(
        f"udpin:127.0.0.1:{port}", source_system=1, source_component=191, on_message=lambda m: None
    )
    try:
        conn.send(
            conn.mav.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        )
        assert conn.stats.messages_out == 1
    finally:
        conn.close()  # never started: close still works
