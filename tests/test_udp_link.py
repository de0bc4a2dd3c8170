"""UdpLink decoding: datagram boundaries."""

import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink.link import UdpLink


def test_a_lying_length_swallows_nothing_of_the_next_datagram():
    """A packet whose length field promises more bytes than its datagram holds is dropped with
    the datagram; the next datagram's packets all decode (UDP datagrams carry whole packets)."""
    rx = UdpLink(source_system=1, source_component=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
    try:
        beat = enc.heartbeat_encode(6, 8, 0, 0, 0).pack(enc)
        lying = bytearray(beat)
        lying[1] = 255  # payload length: 255, far more than the datagram holds
        tx.sendto(bytes(lying), rx.local_address)
        tx.sendto(beat * 3, rx.local_address)
        got = []
        deadline = time.monotonic() + 2.0
        while len(got) < 3 and time.monotonic() < deadline:
            got += rx.receive()
            time.sleep(0.01)
    finally:
        tx.close()
        rx.close()
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3
    assert rx.stats.bad_data >= 1
