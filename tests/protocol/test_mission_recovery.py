"""Mission protocol recovery, both ends together: the ground station's
VehicleLink (gcs_tools.vehicle_link) against the vehicle's MissionServer
(autopilot.mission_protocol) on loopback, each state the protocol allows
made happen on purpose: a script sees every mission message each way and
drops, copies or injects exactly the ones that cause it.  The vehicle's
clock moves only when the script moves it (its re-requests and its timeout
happen where the script says), so what each end sends is fixed: the tests
count it.  The ground station's timeouts are short wall-clock ones (they
only fire where the script has left it waiting)."""
from __future__ import annotations

import socket
import threading
import time

import pytest

from autopilot.mission_protocol import MissionServer
from gcs_tools.vehicle_link import RESTART_AFTER, LinkError, VehicleLink, waypoint_item
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import DEFAULT_TIMEOUT, ITEM_TIMEOUT, MAX_RETRIES, MissionItem

TIMEOUT = 0.3  # the ground station's timeout here (s of wall time)
ACCEPTED, ERROR, CANCELLED = M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_ERROR, M.MAV_MISSION_OPERATION_CANCELLED


def key(msg) -> tuple:
    """('MISSION_ITEM_INT', seq), ('MISSION_ACK', result), ('MISSION_COUNT', count), ..."""
    kind = msg.get_type()
    if kind == "MISSION_ACK":
        return kind, msg.type
    if kind == "MISSION_COUNT":
        return kind, msg.count
    return kind, getattr(msg, "seq", None)


class Script:
    """Decides each message's fate; the default delivers everything.
    ``to_vehicle`` returns False to drop; ``to_gcs`` returns the messages to
    send instead of ``msg`` (``[]`` drops it)."""

    def to_vehicle(self, v: "LinkedVehicle", msg) -> bool:
        return True

    def to_gcs(self, v: "LinkedVehicle", msg) -> list:
        return [msg]


class LinkedVehicle:
    """A MissionServer on a loopback socket, every mission message through ``script``.

    ``got`` / ``sent``: keys of what reached the vehicle's socket / what the
    server sent (before the script's verdict); ``delivered``: keys of what
    the script let through to the ground station."""

    def __init__(self, script: Script | None = None, verdict=(ACCEPTED, ""), **server_kwargs):
        self.script = script or Script()
        self.verdict = verdict
        self.t = 1000.0
        self.uploads: list = []
        self.errors: list = []
        self.got: list = []
        self.sent: list = []
        self.delivered: list = []
        self.server = MissionServer(self._send, lambda: self.t, self._on_upload, 1, 1, on_error=self.errors.append,
                                    **server_kwargs)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = M.MAVLink(None, 1, 1)
        self.parser = M.MAVLink(None)
        self.peer = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.link = VehicleLink(f"udpout:127.0.0.1:{self.sock.getsockname()[1]}", heartbeat=False)

    def _on_upload(self, items):
        self.uploads.append(list(items))
        return self.verdict

    def _run(self):
        while not self.stop.is_set():
            try:
                data, self.peer = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            for msg in self.parser.parse_buffer(bytearray(data)) or []:
                if not msg.get_type().startswith("MISSION_"):
                    continue
                self.got.append(key(msg))
                if self.script.to_vehicle(self, msg) is not False:
                    self.server.handle(msg)

    def _send(self, msg):
        self.sent.append(key(msg))
        for out in self.script.to_gcs(self, msg):
            self.send_to_gcs(out)

    def send_to_gcs(self, msg):
        self.delivered.append(key(msg))
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def advance(self, dt: float, times: int = 1):
        """The vehicle's clock moves on ``times`` steps of ``dt``, its timeouts run after each."""
        for _ in range(times):
            self.t += dt
            self.server.tick()

    def settle(self, done, limit: float = 5.0) -> None:
        """Wait (at most ``limit`` s) until ``done()``: for what the ground
        station sent last, on its way to the vehicle's socket."""
        deadline = time.monotonic() + limit
        while not done() and time.monotonic() < deadline:
            time.sleep(0.005)

    def count(self, k) -> int:
        return self.got.count(k)

    def close(self):
        self.link.close()
        self.stop.set()
        self.thread.join(1.0)
        self.sock.close()


@pytest.fixture
def linked():
    made = []

    def make(script=None, **kwargs) -> LinkedVehicle:
        made.append(LinkedVehicle(script, **kwargs))
        return made[-1]

    yield make
    for v in made:
        v.close()


def mission(n: int = 5) -> list:
    return [waypoint_item(i, 446000000 + 300 * i, -635000000 - 200 * i, -1.0 - i) for i in range(n)]


def stored(v: LinkedVehicle, items) -> bool:
    return len(v.server.items) == len(items) and all(
        a.same_as(MissionItem.from_message(b)) for a, b in zip(v.server.items, items))


def request(seq: int):
    return M.MAVLink_mission_request_int_message(255, 190, seq, 0)


def items_sent(v: LinkedVehicle) -> list[int]:
    return [seq for kind, seq in v.got if kind == "MISSION_ITEM_INT"]


# -- upload ------------------------------------------------------------------------
class LateRequestAndLostFinalAck(Script):
    """The issue's failure: the request for the final item is followed by a
    late copy of the request for the one before it (a re-request overtaken
    on the link), and the final ACK is lost."""

    def __init__(self, n):
        self.n, self.dropped = n, 0

    def to_gcs(self, v, msg):
        if key(msg) == ("MISSION_REQUEST_INT", self.n - 1):
            return [msg, request(self.n - 2)]
        if key(msg) == ("MISSION_ACK", ACCEPTED) and not self.dropped:
            self.dropped += 1
            return []
        return [msg]


def test_late_request_for_an_earlier_item_then_lost_final_ack(linked):
    """The ground station answered the late request with item n-2 after the
    final item; the vehicle, done, answers that item with MAV_MISSION_ERROR
    (no transfer waits for it); the ground station, having sent the final
    item, sends it once more and gets the final ACK again.  (Before: it
    re-sent item n-2, to which the done vehicle said nothing, 10 times, then
    'the vehicle stopped answering'.)"""
    n = 5
    v = linked(LateRequestAndLostFinalAck(n))
    items = mission(n)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert items_sent(v) == [0, 1, 2, 3, 4, 3, 4]
    assert v.sent[-3:] == [("MISSION_ACK", ACCEPTED), ("MISSION_ACK", ERROR), ("MISSION_ACK", ACCEPTED)]
    assert v.count(("MISSION_COUNT", n)) == 1 and len(v.uploads) == 1 and stored(v, items)
    assert v.link.upload_stats == {"restarts": 0, "resends": 1, "stale": 1}


class DropFirst(Script):
    """Drops the first message with key ``k`` (to the ground station, or to
    the vehicle); ``then`` is called once, in the vehicle's thread, after the drop."""

    def __init__(self, k, to_vehicle=False, then=None):
        self.k, self.vehicle_side, self.then, self.dropped = k, to_vehicle, then, 0

    def _drop(self, v, msg) -> bool:
        if key(msg) == self.k and not self.dropped:
            self.dropped += 1
            if self.then is not None:
                self.then(v)
            return True
        return False

    def to_vehicle(self, v, msg):
        return not (self.vehicle_side and self._drop(v, msg))

    def to_gcs(self, v, msg):
        return [] if not self.vehicle_side and self._drop(v, msg) else [msg]


def test_lost_final_ack(linked):
    v = linked(DropFirst(("MISSION_ACK", ACCEPTED)))
    items = mission(4)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert items_sent(v) == [0, 1, 2, 3, 3]  # the final item once more, after one timeout
    assert v.sent.count(("MISSION_ACK", ACCEPTED)) == 2 and len(v.uploads) == 1 and stored(v, items)
    assert v.link.upload_stats == {"restarts": 0, "resends": 1, "stale": 0}


def test_lost_first_request_ground_station_resends_the_count(linked):
    """The vehicle's first request is lost and (its clock standing) it does
    not re-request: the ground station's timeout sends MISSION_COUNT again,
    which restarts the vehicle's transfer."""
    v = linked(DropFirst(("MISSION_REQUEST_INT", 0)))
    items = mission(3)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert v.count(("MISSION_COUNT", 3)) == 2 and items_sent(v) == [0, 1, 2]
    assert v.link.upload_stats == {"restarts": 0, "resends": 1, "stale": 0} and stored(v, items)


def test_lost_first_request_vehicle_re_requests(linked):
    """The same loss, the vehicle's item timeout running out: its
    re-request gets the item (no second MISSION_COUNT)."""
    v = linked(DropFirst(("MISSION_REQUEST_INT", 0), then=lambda v: v.advance(ITEM_TIMEOUT)))
    items = mission(3)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert v.count(("MISSION_COUNT", 3)) == 1 and v.sent.count(("MISSION_REQUEST_INT", 0)) == 2
    assert v.link.upload_stats["resends"] == 0 and stored(v, items)


class VehicleTimesOut(Script):
    """Item ``seq`` is lost the first ``times`` times it is sent, and each
    time the vehicle's re-requests go unanswered until it cancels the upload
    (the re-requests lost as well); its cancellation is lost too if
    ``lose_cancel``."""

    def __init__(self, seq, lose_cancel, times=1):
        self.seq, self.lose_cancel, self.times = seq, lose_cancel, times
        self.cut = False
        self.timeouts = 0

    def to_vehicle(self, v, msg):
        if (key(msg) == ("MISSION_ITEM_INT", self.seq) and self.timeouts < self.times
                and v.server.uploads.partner is not None):
            self.timeouts += 1
            self.cut = True
            v.advance(ITEM_TIMEOUT, MAX_RETRIES + 1)  # 20 re-requests, then the cancellation
            self.cut = False
            return False
        return True

    def to_gcs(self, v, msg):
        if self.cut and (msg.get_type() == "MISSION_REQUEST_INT" or self.lose_cancel):
            return []
        return [msg]


@pytest.mark.parametrize("lose_cancel", [False, True])
def test_vehicle_timeout_mid_transfer_restarts_the_upload(linked, lose_cancel):
    """The vehicle gives up waiting for item 2.  Its
    MAV_MISSION_OPERATION_CANCELLED, or (lost) the same answer to the item
    the ground station re-sends after its timeout, makes the ground station
    start over with MISSION_COUNT."""
    v = linked(VehicleTimesOut(2, lose_cancel))
    items = mission(5)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert v.sent.count(("MISSION_ACK", CANCELLED)) == 1 + lose_cancel  # the cancellation, repeated if lost
    assert v.count(("MISSION_COUNT", 5)) == 2 and "timed out" in v.errors[0]
    assert items_sent(v) == [0, 1, 2] + [2] * lose_cancel + [0, 1, 2, 3, 4]
    assert v.link.upload_stats == {"restarts": 1, "resends": int(lose_cancel), "stale": 0}
    assert len(v.uploads) == 1 and stored(v, items)


class GoesDeaf(Script):
    """From the first item ``seq`` on, nothing reaches the vehicle but a MISSION_COUNT."""

    def __init__(self, seq):
        self.seq, self.deaf, self.lost = seq, False, []

    def to_vehicle(self, v, msg):
        if key(msg) == ("MISSION_ITEM_INT", self.seq) and not self.lost:
            self.deaf = True
        if self.deaf and msg.get_type() == "MISSION_COUNT":
            self.deaf = False
        if self.deaf:
            self.lost.append(key(msg))
        return not self.deaf


def test_unanswered_resends_restart_the_upload(linked):
    """Nothing comes back after item 1 (the vehicle neither requests nor
    answers): after RESTART_AFTER resends of it the ground station starts
    over with MISSION_COUNT instead of resending an item nobody waits for."""
    script = GoesDeaf(1)
    v = linked(script)
    items = mission(4)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert script.lost == [("MISSION_ITEM_INT", 1)] * (1 + RESTART_AFTER)
    assert v.count(("MISSION_COUNT", 4)) == 2
    assert v.link.upload_stats == {"restarts": 1, "resends": RESTART_AFTER, "stale": 0} and stored(v, items)


class LateEarlierRequest(Script):
    """A late copy of the request for item ``old`` follows the request for item ``new``."""

    def __init__(self, new, old):
        self.new, self.old = new, old

    def to_gcs(self, v, msg):
        if key(msg) == ("MISSION_REQUEST_INT", self.new):
            return [msg, request(self.old)]
        return [msg]


def test_late_request_mid_transfer_is_harmless(linked):
    v = linked(LateEarlierRequest(3, 1))
    items = mission(5)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert items_sent(v) == [0, 1, 2, 3, 1, 4]  # the vehicle drops the repeat of item 1
    assert [k for k in v.sent if k[0] == "MISSION_ACK"] == [("MISSION_ACK", ACCEPTED)]
    assert v.link.upload_stats == {"restarts": 0, "resends": 0, "stale": 1} and stored(v, items)


def test_error_verdict_is_returned_after_one_confirmation(linked):
    """MAV_MISSION_ERROR answering the final item is the vehicle's verdict
    (here on_upload's) or its answer to an earlier item: the final item sent
    again gets the verdict again (not judged twice), and it is returned."""
    v = linked(verdict=(ERROR, "no trajectory"))
    items = mission(3)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ERROR
    assert items_sent(v) == [0, 1, 2, 2] and v.sent.count(("MISSION_ACK", ERROR)) == 2
    assert len(v.uploads) == 1 and v.count(("MISSION_COUNT", 3)) == 1 and v.server.items == ()


def test_item_refusal_is_returned_at_once(linked):
    items = mission(3)
    items[1] = waypoint_item(1, 446000000, -635000000, float("nan"))
    v = linked()
    assert v.link.upload_mission(items, timeout=TIMEOUT) == M.MAV_MISSION_INVALID_PARAM7
    assert items_sent(v) == [0, 1] and v.count(("MISSION_COUNT", 3)) == 1 and v.uploads == []


def test_restarts_are_bounded(linked):
    """A vehicle that cancels every attempt at item 1: the ground station
    starts over ``restarts`` times, then returns the cancellation."""
    v = linked(VehicleTimesOut(1, lose_cancel=False, times=100))
    assert v.link.upload_mission(mission(3), timeout=TIMEOUT, restarts=2) == CANCELLED
    assert v.count(("MISSION_COUNT", 3)) == 3 and v.sent.count(("MISSION_ACK", CANCELLED)) == 3
    assert v.link.upload_stats["restarts"] == 2 and v.uploads == []


class StaleAccept(Script):
    """An ACCEPTED (an earlier upload's, late) arrives right after the first request."""

    def to_gcs(self, v, msg):
        if key(msg) == ("MISSION_REQUEST_INT", 0):
            return [msg, M.MAVLink_mission_ack_message(255, 190, ACCEPTED, 0)]
        return [msg]


def test_stale_accept_before_the_final_item_is_ignored(linked):
    v = linked(StaleAccept())
    items = mission(3)
    assert v.link.upload_mission(items, timeout=TIMEOUT) == ACCEPTED
    assert items_sent(v) == [0, 1, 2] and len(v.uploads) == 1 and stored(v, items)
    assert v.link.upload_stats["stale"] == 1


class Deaf(Script):
    def to_vehicle(self, v, msg):
        return False


def test_a_vehicle_that_never_answers_ends_the_upload(linked):
    v = linked(Deaf())
    with pytest.raises(LinkError, match="stopped answering"):
        v.link.upload_mission(mission(3), timeout=0.1, retries=3)
    assert v.got == [("MISSION_COUNT", 3)] * 4  # the first and 3 resends


# -- download ----------------------------------------------------------------------------
def test_download_restarts_when_the_vehicle_no_longer_has_the_count(linked):
    """The download session expires and another mission, shorter, is stored
    meanwhile: the request beyond its end gets MAV_MISSION_INVALID_SEQUENCE,
    and the ground station starts over with MISSION_REQUEST_LIST (never a
    mix of the two missions)."""
    old, new = mission(5), mission(3)[::-1]
    new = [waypoint_item(i, m.x, m.y, m.z) for i, m in enumerate(new)]

    def replace(v):
        v.advance(DEFAULT_TIMEOUT * (MAX_RETRIES + 1) + 1.0)  # the session is dropped
        v.server.set_items([MissionItem.from_message(m) for m in new])

    script = DropFirst(("MISSION_REQUEST_INT", 3), to_vehicle=True, then=replace)
    v = linked(script)
    v.server.set_items([MissionItem.from_message(m) for m in old])
    got = v.link.download_mission(timeout=TIMEOUT, item_timeout=0.1)
    assert len(got) == len(new) and all(MissionItem.from_message(a).same_as(MissionItem.from_message(b))
                                        for a, b in zip(got, new))
    assert v.count(("MISSION_REQUEST_LIST", None)) == 2 and v.link.download_stats == {"restarts": 1}
    assert ("MISSION_ACK", M.MAV_MISSION_INVALID_SEQUENCE) in v.sent


def test_download_lost_count_and_duplicated_item(linked):
    class Losses(Script):
        def __init__(self):
            self.count_lost = self.item_doubled = False

        def to_gcs(self, v, msg):
            if msg.get_type() == "MISSION_COUNT" and not self.count_lost:
                self.count_lost = True
                return []
            if key(msg) == ("MISSION_ITEM_INT", 1) and not self.item_doubled:
                self.item_doubled = True
                return [msg, msg]
            return [msg]

    v = linked(Losses())
    items = mission(3)
    v.server.set_items([MissionItem.from_message(m) for m in items])
    got = v.link.download_mission(timeout=TIMEOUT, item_timeout=0.1)
    assert [m.seq for m in got] == [0, 1, 2] and v.count(("MISSION_REQUEST_LIST", None)) == 2
    v.settle(lambda: ("MISSION_ACK", ACCEPTED) in v.got)  # the ground station's final ACK
    assert [k for k in v.got if k[0] == "MISSION_REQUEST_INT"] == [("MISSION_REQUEST_INT", s) for s in (0, 1, 2)]
    assert v.got[-1] == ("MISSION_ACK", ACCEPTED) and v.link.download_stats == {"restarts": 0}


def test_download_lost_item_is_re_requested(linked):
    v = linked(DropFirst(("MISSION_ITEM_INT", 1)))
    items = mission(3)
    v.server.set_items([MissionItem.from_message(m) for m in items])
    got = v.link.download_mission(timeout=TIMEOUT, item_timeout=0.1)
    assert [m.seq for m in got] == [0, 1, 2] and v.got.count(("MISSION_REQUEST_INT", 1)) == 2
