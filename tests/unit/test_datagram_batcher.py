"""uuv_core.mavlink.link.DatagramBatcher: several MAVLink frames per UDP
datagram, real sockets on loopback, pymavlink on both ends."""
from __future__ import annotations

import socket

from uuv_core.mavlink.link import MAX_BATCH, DatagramBatcher, DatagramReader, mavlink, receive, udp_client


def _pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    tx = udp_client("127.0.0.1", rx.getsockname()[1], 1, 1)
    return rx, tx


def _datagrams(rx) -> list[bytes]:
    out = []
    rx.settimeout(0.3)
    try:
        while True:
            out.append(rx.recv(65536))
    except socket.timeout:
        return out


def _messages(n: int):
    return [mavlink.MAVLink_debug_float_array_message(k, b"CTRL", 1, [float(k)] * 58) for k in range(n)]


def test_frames_share_datagrams_within_the_limit_and_parse_back_in_order():
    rx, tx = _pair()
    try:
        batcher = DatagramBatcher(tx)
        batcher.add(_messages(3), now=0.0)
        assert batcher.since == 0.0 and _datagrams(rx) == []  # nothing sent before a flush or a full datagram
        batcher.add(_messages(9)[3:], now=1.0)  # 9 frames of ~250 bytes: full datagrams leave as they fill
        batcher.flush()
        assert batcher.since is None
        data = _datagrams(rx)
        assert len(data) == 2 and all(len(d) <= MAX_BATCH for d in data)
        parser = mavlink.MAVLink(None)
        got = [m for d in data for m in parser.parse_buffer(bytearray(d)) or []]
        assert [m.array_id for m in got] == [1] * 9 and [m.time_usec for m in got] == list(range(9))
        assert [m.get_seq() for m in got] == list(range(9))  # packed in order, one sequence number each
    finally:
        rx.close()
        tx.close()


def test_a_batched_datagram_reads_as_its_messages_through_the_datagram_reader():
    rx, tx = _pair()
    try:
        batcher = DatagramBatcher(tx)
        batcher.add([mavlink.MAVLink_heartbeat_message(12, 0, 0, 0, 4, 3)] + _messages(2))
        batcher.flush()
        rx.setblocking(False)
        import select

        select.select([rx], [], [], 2.0)
        messages, bad = receive(DatagramReader(rx))
        assert bad == 0 and [m.get_type() for m in messages] == ["HEARTBEAT", "DEBUG_FLOAT_ARRAY",
                                                                  "DEBUG_FLOAT_ARRAY"]
    finally:
        rx.close()
        tx.close()
