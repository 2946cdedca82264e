"""The ground-station client's parameter write against a scripted vehicle on
loopback (integers byte-wise, as the vehicle sends them): a stale PARAM_VALUE
(a late or duplicated answer to an earlier read or write) must not be taken
for the write's answer, and a refusal is still reported as one."""
import socket
import threading

import pytest

from gcs_tools.vehicle_link import VehicleLink
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.param_encoding import INT32, encode


class ScriptedVehicle:
    """Answers each PARAM_SET with the next entry of ``answers`` (then the
    last): a value, or a list of values sent one after the other (stale
    answers arriving just ahead of the write's own)."""

    def __init__(self, answers):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.parser = mavlink.MAVLink(None)
        self.answers = list(answers)
        self.sets = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    @property
    def url(self):
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def run(self):
        while not self.stop.is_set():
            try:
                data, peer = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            for msg in self.parser.parse_buffer(bytearray(data)) or []:
                if msg.get_type() == "PARAM_SET":
                    values = self.answers[min(self.sets, len(self.answers) - 1)]
                    self.sets += 1
                    for value in values if isinstance(values, list) else [values]:
                        reply = mavlink.MAVLink_param_value_message(b"MPC_HORIZON", encode(value, INT32), INT32,
                                                                    32, 16)
                        self.sock.sendto(reply.pack(self.mav), peer)

    def close(self):
        self.stop.set()
        self.thread.join(1)
        self.sock.close()


@pytest.mark.parametrize("answers,expected,sets", [
    ([25, 30], 30, 2),   # a stale answer first, then the write's own
    ([30], 30, 1),       # answered at once
    ([25, 25], 25, 2),   # refused: the old value twice
    ([[25, 30]], 30, 1),  # a stale answer just ahead of the write's own: no resend
    ([[25, 25], 30], 30, 2),  # two stale answers (a duplicate): not a refusal
    ([[25, 25], [25, 25]], 25, 2),  # refused, each answer duplicated
])
def test_param_set_tells_a_stale_answer_from_a_refusal(answers, expected, sets):
    vehicle = ScriptedVehicle(answers)
    link = VehicleLink(vehicle.url, heartbeat=False)
    try:
        answer = link.param_set("MPC_HORIZON", 30, param_type=mavlink.MAV_PARAM_TYPE_INT32, timeout=0.5)
        assert answer.value == expected
        assert vehicle.sets == sets
    finally:
        link.close()
        vehicle.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_stray_datagram_neither_eats_the_next_frame_nor_makes_its_sender_a_peer():
    """Listening (udpin, as QGroundControl does): each datagram is parsed by
    itself, and only senders of valid MAVLink become peers."""
    import time

    port = _free_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", heartbeat=True)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.settimeout(1.5)
    mav = mavlink.MAVLink(None, 1, 1)
    try:
        stranger.sendto(b"\x00", ("127.0.0.1", port))
        for i in range(50):
            vehicle.sendto(b"\xfd\xff", ("127.0.0.1", port))  # the start of a frame that never comes
            vehicle.sendto(mavlink.MAVLink_heartbeat_message(12, 0, 0, i, 0, 3).pack(mav), ("127.0.0.1", port))
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and link.received < 50:
            time.sleep(0.02)
        assert link.received == 50
        assert {("127.0.0.1", vehicle.getsockname()[1])} == set(link.conn.clients)
        with pytest.raises(socket.timeout):
            stranger.recvfrom(4096)  # the ground station's heartbeats go to the vehicle only
    finally:
        link.close()
        vehicle.close()
        stranger.close()
