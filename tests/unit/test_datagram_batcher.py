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


def _stream_parse(data: bytes) -> tuple[list, bool]:
    """pymavlink's own robust stream parser on one datagram: (good messages,
    whether anything was bad: a BAD_DATA, or bytes left in an unfinished frame)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    start = min([i for i in (data.find(b"\xfd"), data.find(b"\xfe")) if i >= 0] or [len(data)])
    messages = parser.parse_buffer(bytearray(data[start:])) or []
    good = [m for m in messages if m.get_type() != "BAD_DATA"]
    return good, start > 0 or len(good) < len(messages) or parser.buf_len() > 0


def test_the_reader_cuts_frames_as_pymavlinks_stream_parser_does():
    """DatagramReader decodes each frame with pymavlink's MAVLink.decode after
    cutting the datagram at the headers' lengths; on 3000 datagrams of valid
    frames (MAVLink 1 and 2) with bytes flipped, cut, inserted or dropped,
    it yields the messages pymavlink's byte-by-byte robust parser yields,
    and reports a datagram bad exactly when that parser finds anything bad."""
    import random

    rng = random.Random(3)
    v2 = mavlink.MAVLink(None, 1, 25)
    frames = [bytes(m.pack(v2)) for m in _messages(2)]
    frames += [bytes(mavlink.MAVLink_hil_sensor_message(20_000, 0.1, 0.2, 9.8, 0, 0, 0.01, 0.2, 0.1, 0.4, 1013.0,
                                                       0, -5, 0, 0x200, 0).pack(v2)),
               bytes(mavlink.MAVLink_heartbeat_message(12, 0, 0, 0, 4, 3).pack(v2, force_mavlink1=True)),
               bytes(mavlink.MAVLink_heartbeat_message(12, 0, 0, 0, 4, 3).pack(v2))]
    reader = DatagramReader(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    kinds = {"bad": 0, "good": 0}
    for trial in range(3000):
        data = bytearray(b"".join(rng.choice(frames) for _ in range(rng.randint(1, 4))))
        for _ in range(rng.choice([0, 0, 1, 2])):
            if not data:
                break
            action, at = rng.choice(["flip", "cut", "insert", "drop"]), rng.randrange(len(data))
            if action == "flip":
                data[at] ^= 1 << rng.randrange(8)
            elif action == "cut":
                del data[at:]
            elif action == "insert":
                data[at:at] = bytes([rng.choice([0xFD, 0xFE, 0x00, rng.randrange(256)])])
            elif len(data) > 1:
                del data[at]
        data = bytes(data)
        expected, expected_bad = _stream_parse(data)
        got = list(reader._messages(data, ("127.0.0.1", 1)))
        bad = bool(got) and got[-1].get_type() == "BAD_DATA"
        good = got[:-1] if bad else got
        assert [bytes(m.get_msgbuf()) for m in good] == [bytes(m.get_msgbuf()) for m in expected], trial
        assert bad == expected_bad, (trial, data.hex())
        kinds["bad" if bad else "good"] += 1
    assert kinds["bad"] > 1000 and kinds["good"] > 1000, kinds  # both kinds were tried


def test_a_datagrams_frames_are_decoded_as_they_are_taken():
    """next_datagram decodes a frame only when the caller takes it: the
    autopilot answers the HIL_SENSOR before the truth after it is decoded."""
    mav = mavlink.MAVLink(None, 1, 25)
    sensor = mavlink.MAVLink_hil_sensor_message(20_000, 0.1, 0.2, 9.8, 0, 0, 0.01, 0.2, 0.1, 0.4, 1013.0,
                                                0, -5, 0, 0x200, 0)
    truth = mavlink.MAVLink_hil_state_quaternion_message(0, [1, 0, 0, 0], 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11)
    rx, tx = _pair()
    try:
        rx.setblocking(False)
        reader = DatagramReader(rx)
        decoded = []
        decode = reader._parser.decode
        reader._parser.decode = lambda frame: decoded.append(frame) or decode(frame)
        tx.write(bytes(sensor.pack(mav)) + bytes(truth.pack(mav)))
        import time
        deadline = time.monotonic() + 2.0
        messages = None
        while messages is None and time.monotonic() < deadline:
            messages = reader.next_datagram()
        assert messages is not None and decoded == []
        first = next(messages)
        assert first.get_type() == "HIL_SENSOR" and len(decoded) == 1
        assert [m.get_type() for m in messages] == ["HIL_STATE_QUATERNION"] and len(decoded) == 2
        assert reader.next_datagram() is None  # nothing else waiting
    finally:
        rx.close()
        tx.close()
