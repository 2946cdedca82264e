"""`uuv-gcs view`'s rate cap: each Foxglove channel carries at most
``max_rate`` messages a second of wall (log) time, while the scene builder
sees every message, and STATUSTEXT and the protocols' answers and events
are never held back."""
from __future__ import annotations

import pytest

from gcs_tools.live_view import LiveView
from uuv_core.mavlink.link import mavlink

ENCODER = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def parsed(msg):
    return mavlink.MAVLink(None).parse_buffer(bytearray(msg.pack(ENCODER)))[0]


def feed(view: LiveView, seconds: float, rate_hz: float) -> None:
    """LOCAL_POSITION_NED, ATTITUDE and a STATUSTEXT every 100th, at
    ``rate_hz`` of (synthetic) receive time, as lockstep at 25x real time sends them."""
    period_ns = int(1e9 / rate_hz)
    for k in range(int(seconds * rate_hz)):
        now = 10**18 + k * period_ns
        view(parsed(mavlink.MAVLink_attitude_message(k, 0.0, 0.0, 0.01 * k, 0.0, 0.0, 0.0)), now)
        view(parsed(mavlink.MAVLink_local_position_ned_message(k, 0.01 * k, 0.0, 5.0, 0.5, 0.0, 0.0)), now)
        if k % 100 == 0:
            view(parsed(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"hello")), now)


def test_each_channel_carries_at_most_max_rate_messages_a_second():
    view = LiveView(port=0, max_rate=50.0)
    try:
        feed(view, seconds=2.0, rate_hz=250.0)  # 500 of each
    finally:
        view.close()
    # 2 s at 50 a second: 100 ATTITUDE, 100 LOCAL_POSITION_NED, 100 scene vehicle boxes;
    # the 5 STATUSTEXT all served; the paths (1 a second) as the scene builder makes them
    assert view.count == 100 + 100 + 5
    assert view.thinned == (500 - 100) * 2  # the MAVLink messages dropped (the scene's are not counted)
    # the scene builder saw every sample: the travelled path has all 500
    assert len(view.scene.travelled) == 500


def test_max_rate_zero_serves_every_message():
    view = LiveView(port=0, max_rate=0.0)
    try:
        feed(view, seconds=1.0, rate_hz=250.0)
    finally:
        view.close()
    assert view.count == 250 * 2 + 3 and view.thinned == 0


def test_streams_under_the_cap_pass_whole():
    view = LiveView(port=0, max_rate=50.0)
    try:
        feed(view, seconds=2.0, rate_hz=10.0)  # 10 Hz, under the cap: every message
    finally:
        view.close()
    assert view.thinned == 0 and view.count == 20 + 20 + 1


def test_protocol_answers_and_events_pass_whole():
    """A parameter list arrives as a burst of PARAM_VALUE, each one needed;
    MISSION_ITEM_REACHED and COMMAND_ACK are events: none is held back."""
    view = LiveView(port=0, max_rate=50.0)
    try:
        now = 10**18
        for i in range(64):
            view(parsed(mavlink.MAVLink_param_value_message(f"P{i}".encode(), float(i), 9, 64, i)), now)
        for seq in range(10):
            view(parsed(mavlink.MAVLink_mission_item_reached_message(seq)), now)
        view(parsed(mavlink.MAVLink_command_ack_message(400, 0)), now)
    finally:
        view.close()
    assert view.count == 64 + 10 + 1 and view.thinned == 0


def test_a_clock_stepped_back_restarts_the_cap():
    """The log time is the wall clock: stepped back by 10 s, the channels
    carry on at the cap at once instead of going silent for 10 s."""
    view = LiveView(port=0, max_rate=50.0)
    try:
        feed(view, seconds=1.0, rate_hz=250.0)
        served = view.count
        back = 10**18 - 10 * 10**9
        for k in range(50):  # 0.2 s at 250 Hz, 10 s before the feed
            view(parsed(mavlink.MAVLink_attitude_message(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), back + k * 4_000_000)
    finally:
        view.close()
    assert view.count - served == 10  # 0.2 s at 50 a second


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), 1e-300])
def test_a_bad_rate_is_refused(bad):
    with pytest.raises(ValueError, match="max_rate"):
        LiveView(port=0, max_rate=bad)
