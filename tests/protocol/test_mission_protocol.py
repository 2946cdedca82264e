"""Mission protocol (autopilot.mission_protocol) and mission -> reference
(autopilot.mission_plan), driven by real pymavlink messages packed and parsed
as on the wire, with an injected clock for the spec's timeouts and retries.

The helix round trip: the paper's helix sampled every second (101 waypoints,
t = 0..100 s) through Origin.to_global_int, plus DO_CHANGE_SPEED type 1 at
1 m/s, uploaded, downloaded, converted back.  Measured against the analytic
Helix at 50 Hz: 9.3 mm / 0.0057 rad with the degE7 dequantisation (default),
8.6 mm / 0.023 rad without it (the heading noise of the 1.1 x 0.8 cm rounding
cells interpolated by the spline)."""
from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from uuv_core.helix import helix_waypoints
from tests.support.missions import plan_on_clock
from autopilot.mission_protocol import MissionServer, check_item
from uuv_core.mavlink.mission import DEFAULT_MAX_ITEMS, DEFAULT_TIMEOUT, ITEM_TIMEOUT, MAX_RETRIES, MissionItem
from autopilot.reference import Helix
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M

GCS = (255, 190)
OTHER = (246, 191)
US = (1, 1)
ORIGIN = Origin(44.60, -63.50, 0.0)  # configs/site.toml
WP, SPEED = M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_CHANGE_SPEED
REL, GLOBAL, LOCAL, MISSION_FRAME = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT,
                                     M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_MISSION)


def wire(msg, src=GCS):
    encoder = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return M.MAVLink(None).decode(bytearray(msg.pack(encoder)))


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


class Vehicle:
    """A MissionServer with a recording link and clock; on_upload accepts
    unless told otherwise."""

    def __init__(self, **kwargs):
        self.clock = Clock()
        self.out = []
        self.errors = []
        self.uploads = []
        self.verdict = (M.MAV_MISSION_ACCEPTED, "")
        self.server = MissionServer(self._send, self.clock, self._on_upload, US[0], US[1],
                                    on_error=self.errors.append, **kwargs)

    def _send(self, msg):
        self.out.append(wire(msg, US))

    def _on_upload(self, items):
        self.uploads.append(list(items))
        return self.verdict

    def take(self):
        out, self.out = self.out, []
        return out

    def give(self, msg, src=GCS):
        return self.server.handle(wire(msg, src))

    def advance(self, dt):
        self.clock.t += dt
        self.server.tick()


def waypoint(seq, north, east, down, frame=REL, yaw=float("nan")):
    if frame == LOCAL:
        x, y, z = int(round(north * 1e4)), int(round(east * 1e4)), float(np.float32(down))
    else:
        x, y, alt = ORIGIN.to_global_int(north, east, down)
        z = float(np.float32(alt - ORIGIN.altitude if frame == REL else alt))
    return MissionItem(seq, frame, WP, int(seq == 0), 1, 0.0, 0.0, 0.0, yaw, x, y, z)


def change_speed(seq, speed, kind=1.0):
    speed = float(np.float32(speed))  # as it travels (float32 param2)
    return MissionItem(seq, MISSION_FRAME, SPEED, int(seq == 0), 1, kind, speed, -1.0, 0.0, 0, 0, 0.0)


def square(n=6):
    items = []
    for i in range(n):
        items.append(waypoint(i, 5.0 * (i % 2), 5.0 * (i // 2), 2.0 + i))
    return items


def count_msg(n, target=US, mtype=0):
    return M.MAVLink_mission_count_message(target[0], target[1], n, mtype)


def item_msg(item, target=US, legacy=False):
    if legacy:
        return item.to_float_message(target[0], target[1])
    return item.to_int_message(target[0], target[1])


def upload(v, items, src=GCS, legacy=False, max_rounds=None):
    """Drive an upload as a GCS does: answer each request; returns the ACK."""
    v.take()
    v.give(count_msg(len(items)), src)
    for _ in range(max_rounds or len(items) + 5):
        out = v.take()
        acks = [m for m in out if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks[-1]
        (req,) = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
        assert (req.target_system, req.target_component) == src and req.mission_type == 0
        v.give(item_msg(items[req.seq], legacy=legacy), src)
    raise AssertionError("upload did not finish")


def download(v, src=GCS, legacy=False):
    v.take()
    v.give(M.MAVLink_mission_request_list_message(US[0], US[1], 0), src)
    (count,) = v.take()
    assert count.get_type() == "MISSION_COUNT" and (count.target_system, count.target_component) == src
    got = []
    for seq in range(count.count):
        req = (M.MAVLink_mission_request_message if legacy else M.MAVLink_mission_request_int_message)
        v.give(req(US[0], US[1], seq, 0), src)
        (item,) = v.take()
        assert item.get_type() == ("MISSION_ITEM" if legacy else "MISSION_ITEM_INT") and item.seq == seq
        got.append(item)
    v.give(M.MAVLink_mission_ack_message(US[0], US[1], M.MAV_MISSION_ACCEPTED, 0), src)
    assert v.take() == []
    return got


def same(a, b):
    return len(a) == len(b) and all(x.same_as(y) for x, y in zip(a, b))


# -- upload / download -----------------------------------------------------------
def test_upload_then_download_identical():
    v = Vehicle()
    items = [change_speed(0, 0.8)] + [waypoint(i + 1, 3.0 * i, -2.0 * i, 1.0 + 0.5 * i) for i in range(5)]
    items.append(waypoint(6, 20.0, 1.0, 4.0, frame=LOCAL))
    items.append(waypoint(7, 25.0, 1.0, 4.0, frame=GLOBAL))
    ack = upload(v, items)
    assert (ack.type, ack.mission_type, ack.target_system, ack.target_component) == (0, 0) + GCS
    assert len(v.uploads) == 1 and same(v.uploads[0], items) and same(v.server.items, items) and v.errors == []
    got = [MissionItem.from_message(m) for m in download(v)]
    assert same(got, items)  # bit-identical, NaN yaw included
    assert [m.current for m in download(v)] == [1] + [0] * 7


def test_legacy_mission_item_upload_and_download():
    """MAVProxy may answer MISSION_REQUEST_INT with MISSION_ITEM (float degrees)."""
    v = Vehicle()
    items = square(4)
    ack = upload(v, items, legacy=True)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    # float32 degrees lose ~0.3 m at this longitude: stored as the nearest degE7
    for a, b in zip(v.server.items, items):
        assert abs(a.x - b.x) < 40 and abs(a.y - b.y) < 40 and a.frame == b.frame
    legacy = download(v, legacy=True)  # MISSION_REQUEST -> MISSION_ITEM
    for m, stored in zip(legacy, v.server.items):
        assert abs(m.x - stored.x / 1e7) < 1e-5 and abs(m.y - stored.y / 1e7) < 1e-5 and m.z == stored.z


def test_legacy_local_frame_is_metres():
    v = Vehicle()
    items = [waypoint(0, 1.5, -2.25, 3.0, frame=LOCAL), waypoint(1, 10.0, 0.0, 3.0, frame=LOCAL)]
    assert upload(v, items, legacy=True).type == M.MAV_MISSION_ACCEPTED
    assert (v.server.items[0].x, v.server.items[0].y) == (15000, -22500)  # metres * 1e4
    assert [(m.x, m.y) for m in download(v, legacy=True)] == [(1.5, -2.25), (10.0, 0.0)]


def test_empty_upload_clears():
    v = Vehicle()
    upload(v, square())
    assert upload(v, []).type == M.MAV_MISSION_ACCEPTED
    assert v.server.items == () and v.uploads[-1] == []
    assert download(v) == []


def test_too_many_items_no_space():
    v = Vehicle()
    upload(v, square())
    before = v.server.items
    v.give(count_msg(10_000))
    (ack,) = v.take()
    assert ack.type == M.MAV_MISSION_NO_SPACE and v.server.items == before and DEFAULT_MAX_ITEMS < 10_000
    assert v.server.uploads.partner is None and len(v.uploads) == 1 and "10000" in v.errors[0]


def test_ten_thousand_items_accepted_when_they_fit():
    v = Vehicle(max_items=10_000)
    proto = waypoint(0, 1.0, 2.0, 3.0)
    items = [MissionItem(i, proto.frame, WP, 0, 1, 0.0, 0.0, 0.0, 0.0, proto.x + i, proto.y, 3.0)
             for i in range(10_000)]
    assert upload(v, items).type == M.MAV_MISSION_ACCEPTED
    assert v.server.count == 10_000 and v.server.items[-1].x == proto.x + 9999


@pytest.mark.parametrize("bad, result", [
    (dict(z=float("nan")), M.MAV_MISSION_INVALID_PARAM7),
    (dict(z=float("inf")), M.MAV_MISSION_INVALID_PARAM7),
    (dict(x=900_000_001), M.MAV_MISSION_INVALID_PARAM5_X),
    (dict(x=-900_000_001), M.MAV_MISSION_INVALID_PARAM5_X),
    (dict(y=1_800_000_001), M.MAV_MISSION_INVALID_PARAM6_Y),
    (dict(command=M.MAV_CMD_DO_SET_HOME), M.MAV_MISSION_UNSUPPORTED),
    (dict(command=M.MAV_CMD_NAV_LOITER_TURNS), M.MAV_MISSION_UNSUPPORTED),
    (dict(frame=M.MAV_FRAME_BODY_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(frame=MISSION_FRAME), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(param1=-5.0), M.MAV_MISSION_INVALID_PARAM1),  # hold time
    (dict(param2=-1.0), M.MAV_MISSION_INVALID_PARAM2),  # acceptance radius
])
def test_bad_waypoint_refused_with_reason(bad, result):
    v = Vehicle()
    upload(v, square())
    before = v.server.items
    items = square(5)
    fields = items[3].__dict__ | bad
    items[3] = MissionItem(**fields)
    ack = upload(v, items)
    assert ack.type == result and v.server.items == before and v.server.uploads.partner is None
    assert len(v.uploads) == 1 and "mission item 3" in v.errors[-1]
    v.advance(10.0)
    assert v.take() == []  # aborted: no more requests


@pytest.mark.parametrize("kind, speed, result", [
    (4.0, 1.0, M.MAV_MISSION_INVALID_PARAM1), (float("nan"), 1.0, M.MAV_MISSION_INVALID_PARAM1),
    (1.0, 0.0, M.MAV_MISSION_INVALID_PARAM2), (1.0, -3.0, M.MAV_MISSION_INVALID_PARAM2),
    (1.0, float("nan"), M.MAV_MISSION_INVALID_PARAM2), (1.0, float("inf"), M.MAV_MISSION_INVALID_PARAM2),
    (1.0, 1.0, M.MAV_MISSION_ACCEPTED), (2.0, -1.0, M.MAV_MISSION_ACCEPTED), (3.0, -2.0, M.MAV_MISSION_ACCEPTED),
])
def test_change_speed_checks(kind, speed, result):
    v = Vehicle()
    items = square(3) + [change_speed(3, speed, kind)]
    assert upload(v, items).type == result
    assert check_item(MissionItem(0, M.MAV_FRAME_BODY_FRD, SPEED, 0, 1, 1.0, 1.0, 0, 0, 0, 0, 0))[0] == \
        M.MAV_MISSION_UNSUPPORTED_FRAME
    # frame carries no position: MAV_FRAME_MISSION (QGC, MAVSDK) and the waypoint frames (Mission Planner files)
    for frame in (MISSION_FRAME, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL):
        assert check_item(MissionItem(0, frame, SPEED, 0, 1, 1.0, 1.0, 0, 0, 0, 0, 0)) is None


def test_legacy_nan_latitude_refused():
    v = Vehicle()
    items = square(3)
    v.give(count_msg(3))
    v.take()
    v.give(item_msg(items[0], legacy=True))
    v.take()
    bad = items[1].to_float_message(1, 1)
    bad.x = float("nan")
    v.give(bad)
    (ack,) = v.take()
    assert ack.type == M.MAV_MISSION_INVALID_PARAM5_X and v.server.items == ()


def test_on_upload_error_keeps_old_mission():
    v = Vehicle()
    upload(v, square())
    before = v.server.items
    v.verdict = (M.MAV_MISSION_ERROR, "mission needs at least 2 waypoints")
    ack = upload(v, square(1))
    assert ack.type == M.MAV_MISSION_ERROR and v.server.items == before
    assert v.errors == ["mission needs at least 2 waypoints"]
    v.verdict = None  # None = accepted too
    assert upload(v, square(2)).type == M.MAV_MISSION_ACCEPTED and v.server.count == 2


def test_on_upload_may_raise_value_error():
    v = Vehicle()

    def boom(items):
        raise ValueError("cannot build the trajectory")

    v.server.on_upload = boom
    assert upload(v, square()).type == M.MAV_MISSION_ERROR and v.errors == ["cannot build the trajectory"]


# -- sequence, duplicates, targets -----------------------------------------------------
def test_out_of_order_items_are_re_requested():
    v = Vehicle()
    items = square(4)
    v.give(count_msg(4))
    assert [(m.get_type(), m.seq) for m in v.take()] == [("MISSION_REQUEST_INT", 0)]
    v.give(item_msg(items[2]))  # ahead: dropped, the expected one re-requested
    assert [(m.get_type(), m.seq) for m in v.take()] == [("MISSION_REQUEST_INT", 0)]
    v.give(item_msg(items[0]))
    assert [m.seq for m in v.take()] == [1]
    v.give(item_msg(items[0]))  # late duplicate: dropped silently (request 1 is outstanding)
    assert v.take() == []
    v.give(item_msg(MissionItem(**(items[1].__dict__ | dict(seq=60000)))))  # beyond the count
    assert [m.seq for m in v.take()] == [1]
    for i in (1, 2, 3):
        v.give(item_msg(items[i]))
    out = v.take()
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_INT", "MISSION_REQUEST_INT", "MISSION_ACK"]
    assert out[-1].type == M.MAV_MISSION_ACCEPTED and same(v.server.items, items)


def test_lost_final_ack_is_repeated():
    v = Vehicle()
    items = square(3)
    upload(v, items)
    v.give(item_msg(items[2]))  # the GCS did not get the ACK and re-sends the last item
    (ack,) = v.take()
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(v.uploads) == 1
    v.give(item_msg(items[2]))  # as often as it re-sends it
    assert [m.type for m in v.take()] == [M.MAV_MISSION_ACCEPTED] and len(v.uploads) == 1
    # after the GCS's retries (timeout * (retries + 1)) an item out of any upload is an error
    v.advance(DEFAULT_TIMEOUT * (MAX_RETRIES + 1) + 0.5)
    v.give(item_msg(items[2]))
    assert v.take()[0].type == M.MAV_MISSION_ERROR


def _answer(v, msg):
    v.give(msg)
    return [(m.get_type(), m.type if m.get_type() == "MISSION_ACK" else m.seq) for m in v.take()]


def test_an_earlier_item_after_the_upload_is_answered_with_an_error():
    """A GCS that answered a late request for an earlier item after the final
    one, and lost the final ACK, re-sends that earlier item: no upload waits
    for it, and the vehicle says so (never silence, which left the GCS
    re-sending it until it gave up)."""
    v = Vehicle()
    items = square(4)
    upload(v, items)
    assert _answer(v, item_msg(items[2])) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    assert _answer(v, item_msg(items[0])) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    assert _answer(v, item_msg(items[3])) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]  # the final one: its ACK
    assert len(v.uploads) == 1 and same(v.server.items, items) and v.server.uploads.partner is None


def test_an_item_without_any_upload_is_an_error():
    v = Vehicle()
    assert _answer(v, item_msg(square(2)[1])) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    assert v.uploads == [] and v.server.uploads.partner is None and v.server.items == ()
    # another GCS's items are its own business: only the partner's upload end is repeated
    upload(v, square(2))
    assert _answer(v, item_msg(square(2)[1])) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    v.give(item_msg(square(2)[1]), OTHER)
    assert [m.type for m in v.take()] == [M.MAV_MISSION_ERROR]


def test_refused_item_is_refused_again_when_repeated():
    v = Vehicle()
    items = square(3)
    bad = MissionItem(**(items[1].__dict__ | dict(param1=-2.0)))
    v.give(count_msg(3))
    v.give(item_msg(items[0]))
    v.take()
    assert _answer(v, item_msg(bad)) == [("MISSION_ACK", M.MAV_MISSION_INVALID_PARAM1)]
    assert _answer(v, item_msg(bad)) == [("MISSION_ACK", M.MAV_MISSION_INVALID_PARAM1)]  # that ACK was lost
    assert _answer(v, item_msg(items[2])) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    assert v.uploads == [] and v.server.items == ()


def test_cancellation_on_timeout_is_repeated_then_error():
    """The vehicle gives up (its re-requests unanswered) and its
    MAV_MISSION_OPERATION_CANCELLED is lost: the GCS, re-sending the item it
    sent last, gets the cancellation again, for any item; once the repeat
    window is over, MAV_MISSION_ERROR (no transfer in progress)."""
    v = Vehicle()
    items = square(4)
    v.give(count_msg(4))
    v.give(item_msg(items[0]))
    v.give(item_msg(items[1]))
    assert [m.seq for m in v.take()] == [0, 1, 2]
    for _ in range(MAX_RETRIES + 1):
        v.advance(ITEM_TIMEOUT)
    out = v.take()
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_INT"] * MAX_RETRIES + ["MISSION_ACK"]
    assert out[-1].type == M.MAV_MISSION_OPERATION_CANCELLED and v.server.uploads.partner is None  # (lost, say)
    assert _answer(v, item_msg(items[1])) == [("MISSION_ACK", M.MAV_MISSION_OPERATION_CANCELLED)]
    assert _answer(v, item_msg(items[2])) == [("MISSION_ACK", M.MAV_MISSION_OPERATION_CANCELLED)]
    assert v.server.uploads.partner is None and v.uploads == []
    v.advance(DEFAULT_TIMEOUT * (MAX_RETRIES + 1) + 0.5)
    assert _answer(v, item_msg(items[2])) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    # and a new MISSION_COUNT starts a fresh upload
    assert upload(v, items).type == M.MAV_MISSION_ACCEPTED and same(v.server.items, items)


def test_a_new_count_after_a_cancelled_upload_starts_over():
    v = Vehicle()
    items = square(3)
    v.give(count_msg(3))
    v.give(item_msg(items[0]))
    for _ in range(MAX_RETRIES + 1):
        v.advance(ITEM_TIMEOUT)
    assert v.take()[-1].type == M.MAV_MISSION_OPERATION_CANCELLED
    assert _answer(v, count_msg(3)) == [("MISSION_REQUEST_INT", 0)]
    assert _answer(v, item_msg(items[1])) == [("MISSION_REQUEST_INT", 0)]  # of the old attempt: ahead, dropped
    for i in range(3):
        v.give(item_msg(items[i]))
    assert v.take()[-1].type == M.MAV_MISSION_ACCEPTED and same(v.server.items, items) and len(v.uploads) == 1


def test_wrong_target_ignored():
    v = Vehicle()
    for target in ((2, 1), (1, 5), (3, 0)):
        assert not v.give(count_msg(3, target))
        assert not v.give(M.MAVLink_mission_clear_all_message(target[0], target[1], 0))
        assert not v.give(M.MAVLink_mission_request_list_message(target[0], target[1], 0))
    assert v.take() == [] and v.server.uploads.partner is None
    v.give(count_msg(3, (0, 0)))  # broadcast is ours
    assert v.take()[0].get_type() == "MISSION_REQUEST_INT"
    assert not v.give(item_msg(square(3)[0], target=(9, 9)))
    assert v.take() == [] and v.server.uploads.partner is not None
    assert not v.give(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))


# -- concurrency -------------------------------------------------------------------------
def test_one_upload_at_a_time():
    v = Vehicle()
    items = square(3)
    v.give(count_msg(3), GCS)
    v.give(item_msg(items[0]), GCS)
    v.take()
    v.give(count_msg(2), OTHER)
    (ack,) = v.take()
    assert ack.type == M.MAV_MISSION_DENIED and (ack.target_system, ack.target_component) == OTHER
    v.give(M.MAVLink_mission_clear_all_message(1, 1, 0), OTHER)
    assert v.take()[0].type == M.MAV_MISSION_DENIED
    v.give(item_msg(items[1]), OTHER)
    assert v.take()[0].type == M.MAV_MISSION_DENIED
    assert v.server.uploads.partner == GCS
    # the other GCS may still download (the old, empty mission)
    assert download(v, OTHER) == []
    # a new MISSION_COUNT from the uploading GCS restarts its transfer
    v.give(count_msg(3), GCS)
    assert [(m.get_type(), m.seq) for m in v.take()] == [("MISSION_REQUEST_INT", 0)]
    assert upload(v, items).type == M.MAV_MISSION_ACCEPTED


def test_download_is_a_snapshot():
    v = Vehicle()
    old = square(3)
    upload(v, old)
    v.give(M.MAVLink_mission_request_list_message(1, 1, 0), OTHER)
    assert v.take()[0].count == 3
    v.give(M.MAVLink_mission_request_int_message(1, 1, 0, 0), OTHER)
    first = v.take()[0]
    new = [waypoint(i, 0.0, 10.0 * i, 1.0) for i in range(4)]
    upload(v, new)
    v.give(M.MAVLink_mission_request_int_message(1, 1, 1, 0), OTHER)
    second = v.take()[0]
    assert MissionItem.from_message(first).same_as(old[0]) and MissionItem.from_message(second).same_as(old[1])
    v.give(M.MAVLink_mission_request_int_message(1, 1, 3, 0), OTHER)
    assert v.take()[0].type == M.MAV_MISSION_INVALID_SEQUENCE
    assert same([MissionItem.from_message(m) for m in download(v)], new)


def test_gcs_cancels_upload_with_ack():
    v = Vehicle()
    upload(v, square(2))
    v.give(count_msg(3))
    v.take()
    v.give(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert v.server.uploads.partner is None and v.server.count == 2 and v.take() == []
    v.advance(5.0)
    assert v.take() == []


# -- timeouts and retries --------------------------------------------------------------
def test_lost_item_is_re_requested_then_upload_gives_up():
    v = Vehicle()
    upload(v, square(2))
    before = v.server.items
    items = square(3)
    v.give(count_msg(3))
    v.give(item_msg(items[0]))
    assert [m.seq for m in v.take()] == [0, 1]
    v.advance(ITEM_TIMEOUT * 0.9)
    assert v.take() == []  # not yet
    v.advance(ITEM_TIMEOUT * 0.2)
    assert [(m.get_type(), m.seq) for m in v.take()] == [("MISSION_REQUEST_INT", 1)]  # item 1 was lost
    for _ in range(MAX_RETRIES - 1):
        v.advance(ITEM_TIMEOUT)
        assert [m.seq for m in v.take()] == [1]
    v.advance(ITEM_TIMEOUT)  # the retries are used up: cancel, back to idle
    (ack,) = v.take()
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert v.server.uploads.partner is None and v.server.items == before and "timed out" in v.errors[-1]
    v.advance(10.0)
    assert v.take() == []


def test_retry_succeeds_after_a_loss():
    v = Vehicle()
    items = square(3)
    v.give(count_msg(3))
    v.take()
    v.advance(ITEM_TIMEOUT)  # the first MISSION_REQUEST_INT was lost
    (req,) = v.take()
    assert req.seq == 0
    for item in items:
        v.give(item_msg(item))
    assert v.take()[-1].type == M.MAV_MISSION_ACCEPTED and same(v.server.items, items)


# -- clear, fence/rally, current -------------------------------------------------------
def test_clear_all():
    v = Vehicle()
    upload(v, square())
    v.take()
    v.give(M.MAVLink_mission_clear_all_message(1, 1, 0))
    (ack,) = v.take()
    assert ack.type == M.MAV_MISSION_ACCEPTED and v.server.items == () and v.uploads[-1] == []
    upload(v, square())
    v.give(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL))
    ack = v.take()[-1]
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_ALL)
    assert v.server.items == ()
    upload(v, square())
    v.verdict = (M.MAV_MISSION_DENIED, "mission running")  # the autopilot may refuse to clear
    v.give(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert v.take()[-1].type == M.MAV_MISSION_DENIED and v.server.count == 6


@pytest.mark.parametrize("mtype", [M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally(mtype):
    v = Vehicle()
    upload(v, square())
    v.take()
    v.give(M.MAVLink_mission_request_list_message(1, 1, mtype))
    (count,) = v.take()
    assert (count.get_type(), count.count, count.mission_type) == ("MISSION_COUNT", 0, mtype)
    v.give(count_msg(0, mtype=mtype))
    assert (v.take()[0].type) == M.MAV_MISSION_ACCEPTED
    v.give(count_msg(4, mtype=mtype))
    ack = v.take()[0]
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, mtype) and v.server.uploads.partner is None
    v.give(M.MAVLink_mission_clear_all_message(1, 1, mtype))
    assert v.take()[0].type == M.MAV_MISSION_ACCEPTED
    assert v.server.count == 6  # the mission is untouched


def test_other_mission_types_unsupported():
    v = Vehicle()
    for msg in (count_msg(2, mtype=7), M.MAVLink_mission_request_list_message(1, 1, 9),
                M.MAVLink_mission_clear_all_message(1, 1, 3),
                M.MAVLink_mission_write_partial_list_message(1, 1, 0, 2, 0),
                M.MAVLink_mission_request_partial_list_message(1, 1, 0, 2, 0)):
        v.give(msg)
        (ack,) = v.take()
        assert ack.type == M.MAV_MISSION_UNSUPPORTED


def test_set_current_and_progress():
    v = Vehicle()
    upload(v, square())
    v.take()
    v.give(M.MAVLink_mission_set_current_message(1, 1, 3))
    (cur,) = v.take()
    assert (cur.get_type(), cur.seq, cur.total) == ("MISSION_CURRENT", 3, 6) and v.server.current == 3
    assert [m.current for m in download(v)] == [0, 0, 0, 1, 0, 0]
    v.give(M.MAVLink_mission_set_current_message(1, 1, 6))  # out of range: STATUSTEXT, no MISSION_CURRENT
    assert v.take() == [] and v.server.current == 3 and "6" in v.errors[-1]
    v.server.on_set_current = lambda seq: "not in AUTO"
    assert v.server.set_current(1) == "not in AUTO" and v.server.current == 3
    v.server.reached(2)
    v.server.send_current(mission_state=M.MISSION_STATE_ACTIVE)
    reached, cur = v.take()
    assert (reached.get_type(), reached.seq) == ("MISSION_ITEM_REACHED", 2)
    assert (cur.seq, cur.total, cur.mission_state) == (3, 6, M.MISSION_STATE_ACTIVE)
    upload(v, [])
    v.take()
    v.server.send_current()
    (cur,) = v.take()
    assert (cur.total, cur.mission_state) == (65535, M.MISSION_STATE_NO_MISSION)


# -- property: uploads answered with the result that says why --------------------------
_CORRUPTIONS = {
    "nan_alt": (dict(z=float("nan")), M.MAV_MISSION_INVALID_PARAM7),
    "lat": (dict(x=950_000_000), M.MAV_MISSION_INVALID_PARAM5_X),
    "lon": (dict(y=-1_850_000_000), M.MAV_MISSION_INVALID_PARAM6_Y),
    "command": (dict(command=M.MAV_CMD_DO_SET_HOME), M.MAV_MISSION_UNSUPPORTED),
    "frame": (dict(frame=M.MAV_FRAME_LOCAL_ENU), M.MAV_MISSION_UNSUPPORTED_FRAME),
    "hold": (dict(param1=-2.0), M.MAV_MISSION_INVALID_PARAM1),
}


@st.composite
def missions(draw):
    n = draw(st.integers(0, 12))
    items = []
    for i in range(n):
        if draw(st.booleans()) and i > 0:
            items.append(change_speed(i, draw(st.sampled_from([0.5, 1.0, -1.0, -2.0])),
                                      draw(st.sampled_from([0.0, 1.0, 2.0, 3.0]))))
        else:
            north = draw(st.floats(-500, 500))
            east = draw(st.floats(-500, 500))
            down = draw(st.floats(0, 300))
            items.append(waypoint(i, north, east, down, frame=draw(st.sampled_from([REL, GLOBAL, LOCAL]))))
    bad = {}
    for _ in range(draw(st.integers(0, 2))):
        if n:
            bad[draw(st.integers(0, n - 1))] = draw(st.sampled_from(sorted(_CORRUPTIONS)))
    for i, key in bad.items():
        fields = dict(items[i].__dict__)
        if key in ("lat", "lon", "nan_alt", "hold"):  # corruptions of a waypoint
            fields |= dict(command=WP, frame=REL, param1=0.0)
        items[i] = MissionItem(**(fields | _CORRUPTIONS[key][0]))
    return items, bad


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=missions(), max_items=st.sampled_from([5, 12, DEFAULT_MAX_ITEMS]),
       script=st.lists(st.sampled_from(["dup", "ahead", "lose", "wrong_target", "other_gcs"]), max_size=6))
def test_upload_property(case, max_items, script):
    items, bad = case
    v = Vehicle(max_items=max_items)
    previous = square(2)
    upload(v, previous)
    v.take()
    v.give(count_msg(len(items)))
    script = list(script)
    ack = None
    for _ in range(10 * len(items) + 20):
        out = v.take()
        acks = [m for m in out if m.get_type() == "MISSION_ACK"]
        if acks:
            ack = acks[-1]
            break
        reqs = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
        if not reqs:  # nothing outstanding answered: let the timeout re-request
            v.advance(ITEM_TIMEOUT)
            continue
        seq = reqs[-1].seq
        action = script.pop(0) if script else None
        if action == "dup" and seq > 0:
            v.give(item_msg(items[seq - 1]))
        elif action == "ahead" and seq + 1 < len(items):
            v.give(item_msg(items[seq + 1]))
        elif action == "lose":
            pass
        elif action == "wrong_target":
            assert not v.give(item_msg(items[seq], target=(42, 1)))
        elif action == "other_gcs":
            v.give(count_msg(1), OTHER)
            assert v.out[-1].type == M.MAV_MISSION_DENIED
            v.out.pop()
        v.give(item_msg(items[seq]))
    assert ack is not None and (ack.target_system, ack.target_component) == GCS
    if len(items) > max_items:
        expected = M.MAV_MISSION_NO_SPACE
    elif bad:
        expected = _CORRUPTIONS[bad[min(bad)]][1]  # the first bad item ends the transfer
    else:
        expected = M.MAV_MISSION_ACCEPTED
    event(f"MAV_MISSION_RESULT {expected}")
    assert ack.type == expected
    if expected == M.MAV_MISSION_ACCEPTED:
        assert same(v.server.items, items) and same(v.uploads[-1], items)
        assert same([MissionItem.from_message(m) for m in download(v)], items)
    else:
        assert same(v.server.items, previous) and len(v.uploads) == 1 and v.errors
    assert v.server.uploads.partner is None


# -- mission -> trajectory ----------------------------------------------------------------
def helix_mission():
    waypoints, _ = helix_waypoints()  # every 1 s from 0 to 100 s
    items = [change_speed(0, 1.0, 1.0)]
    items += [waypoint(i + 1, *p) for i, p in enumerate(waypoints)]
    return items, waypoints


def helix_errors(trajectory):
    helix = Helix()
    pos = psi = 0.0
    for t in np.arange(5001) * 0.02:  # 50 Hz over the 100 s helix
        a, b = trajectory.sample(t), helix.sample(t)
        pos = max(pos, float(np.linalg.norm(a.p[:3] - b.p[:3])))
        psi = max(psi, abs(a.p[3] - b.p[3]))
    return pos, psi


def test_helix_round_trip_reproduces_the_paper_helix():
    v = Vehicle()
    items, waypoints = helix_mission()
    assert len(waypoints) == 101
    assert upload(v, items).type == M.MAV_MISSION_ACCEPTED
    got = [MissionItem.from_message(m) for m in download(v)]
    assert same(got, items)
    # MIS_SPEED 0.5 as the default: the DO_CHANGE_SPEED must set the 1 m/s
    mission, trajectory = plan_on_clock(got, ORIGIN, 0.5, 0.5)
    assert [c.seq for c in mission.checkpoints] == list(range(1, 102)) and np.allclose(trajectory.leg_speeds, 1.0)
    assert len(mission.pieces) == 1 and len(trajectory.waypoints) == 101  # no corner of the helix is an arc
    assert abs(trajectory.duration - 100.0) < 0.02
    pos, psi = helix_errors(trajectory)
    assert pos < 0.01 and psi < 0.01, (pos, psi)  # measured 9.3 mm, 0.0057 rad
    # the dequantisation moves no waypoint by more than half a degE7 quantum per axis
    _, raw = plan_on_clock(got, ORIGIN, 0.5, 0.5, dequantise=False)
    moved = np.abs(trajectory.waypoints - raw.waypoints)
    assert moved[:, 0].max() <= 0.56e-2 and moved[:, 1].max() <= 0.40e-2 and moved[:, 2].max() == 0.0
    pos_raw, psi_raw = helix_errors(raw)  # measured 8.6 mm, 0.023 rad (at the end; 0.012 inside)
    assert pos_raw < 0.01 and psi_raw < 0.03, (pos_raw, psi_raw)


def test_speed_changes_land_on_the_right_legs():
    items = [
        change_speed(0, 0.7, 1.0),  # before the first waypoint: the start speed
        waypoint(1, 0.0, 0.0, 1.0),
        waypoint(2, 10.0, 0.0, 1.0),
        change_speed(3, 1.2, 0.0),  # after waypoint index 1: legs 1.. at 1.2
        waypoint(4, 20.0, 0.0, 1.0),
        change_speed(5, -1.0, 1.0),  # no change
        waypoint(6, 20.0, 0.0, 11.0),  # vertical, going down: descent speed
        change_speed(7, 0.2, 2.0),  # climb speed
        change_speed(8, 0.3, 3.0),  # descent speed from here
        waypoint(9, 20.0, 0.0, 5.0),  # vertical up: climb 0.2
        waypoint(10, 20.0, 0.0, 8.0),  # vertical down: descent 0.3
        change_speed(11, -2.0, 1.0),  # back to the default horizontal speed
        waypoint(12, 30.0, 0.0, 8.0, frame=LOCAL),
        change_speed(13, 0.9, 1.0),  # after the last waypoint: nothing
    ]
    for item in items:
        assert check_item(item) is None
    mission, trajectory = plan_on_clock(items, ORIGIN, 0.5, 0.4)
    assert [c.seq for c in mission.checkpoints] == [1, 2, 4, 6, 9, 10, 12]
    assert np.allclose(trajectory.leg_speeds, [0.7, 1.2, 0.4, 0.2, 0.3, 0.5])
    assert list(trajectory.vertical_legs) == [False, False, True, True, True, False]
    assert np.allclose(trajectory.waypoints[-1], [30.0, 0.0, 8.0])


def test_local_ned_is_metres_times_1e4():
    items = [MissionItem(0, LOCAL, WP, 1, 1, 0.0, 0, 0, 0, 12345, -67890, 2.5),
             MissionItem(1, LOCAL, WP, 0, 1, 0.0, 0, 0, 0, 112345, -67890, 2.5)]
    _, trajectory = plan_on_clock(items, ORIGIN, 1.0, 0.5)
    assert np.allclose(trajectory.waypoints, [[1.2345, -6.789, 2.5], [11.2345, -6.789, 2.5]])


def test_global_altitudes():
    """GLOBAL altitude is AMSL with the origin altitude as the surface; RELATIVE is from home."""
    origin = Origin(44.6, -63.5, 12.0)
    lat, lon, _ = origin.to_global_int(5.0, 5.0, 0.0)
    items = [MissionItem(0, GLOBAL, WP, 1, 1, 0.0, 0, 0, 0, lat, lon, 2.0),  # 10 m deep
             MissionItem(1, REL, WP, 0, 1, 0.0, 0, 0, 0, lat + 1000, lon, -10.0)]  # 10 m deep
    _, trajectory = plan_on_clock(items, origin, 1.0, 0.5, dequantise=False)
    assert np.allclose(trajectory.waypoints[:, 2], 10.0, atol=1e-5)
    assert np.allclose(trajectory.waypoints[0, :2], 5.0, atol=0.01)


@pytest.mark.parametrize("items, message", [
    ([change_speed(0, 1.0)], "no navigation item"),
    ([waypoint(0, 0.0, 0.0, 1.0), waypoint(1, 5.0, 0.0, -3.0)], "mission item 1: 3.00 m above"),
    ([waypoint(0, 0.0, 0.0, 1.0), MissionItem(1, REL, M.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0, 0, 0, 0, 0),
      MissionItem(2, REL, M.MAV_CMD_DO_SET_HOME, 0, 1, 0, 0, 0, 0, 0, 0, 0)], None),
    ([waypoint(0, 0.0, 0.0, 1.0), change_speed(1, 0.0), waypoint(2, 5.0, 0.0, 1.0)], "mission item 1"),
    ([waypoint(0, 0.0, 0.0, 1.0), MissionItem(1, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 0, 1, 5, 1, 0, 0, 0, 0, 0)],
     "mission item 1: DO_JUMP target 5 is not a mission item"),
    ([waypoint(0, 0.0, 0.0, 1.0), MissionItem(1, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_DELAY, 0, 1, -1, 0, 0, 0, 0, 0, 0)],
     "mission item 1: NAV_DELAY until a time of day"),
])
def test_plan_errors_name_the_items(items, message):
    if message is None:  # the mission ends at the landing: the item after it is never read
        plan_on_clock(items, ORIGIN, 1.0, 0.5)
        return
    with pytest.raises(ValueError, match=message):
        plan_on_clock(items, ORIGIN, 1.0, 0.5)
