"""The vehicle side of the MAVLink mission protocol (socket-free).

https://mavlink.io/en/services/mission.html.  Messages come in through
:meth:`MissionServer.handle`, replies go out through ``send(msg)``, and
:meth:`MissionServer.tick` (call it at 20 Hz or more) runs the timeouts on
the injected clock ``now()``.  The server keeps the mission, dispatches the
messages and judges a complete upload; an upload's items and re-requests are
:mod:`autopilot.mission_upload`'s, the download sessions
:mod:`autopilot.mission_download`'s.

Upload (GCS -> vehicle), mission_type MISSION
    MISSION_COUNT -> MISSION_REQUEST_INT seq 0..n-1, each answered by
    MISSION_ITEM_INT or the legacy MISSION_ITEM -> MISSION_ACK.  Every item
    is checked as it arrives (:func:`check_item`); a bad one is answered with
    the MISSION_ACK result that says why and ends the transfer.  The complete
    list goes to ``on_upload(items) -> (MAV_MISSION_RESULT, reason)`` before
    the final ACK, so the autopilot can validate the mission as a whole (build
    its trajectory).  On any error, cancellation or timeout the old mission
    stays ("a new mission should be fully uploaded and accepted before the old
    mission is replaced").  A count above ``max_items`` is refused with
    MAV_MISSION_NO_SPACE at MISSION_COUNT time.  MISSION_COUNT 0 clears, like
    MISSION_CLEAR_ALL (the spec: "uploading an empty mission has the same
    effect as clearing").

    Out-of-sequence items are recoverable, not errors (spec): an item ahead
    of the expected one is dropped and the expected one re-requested at
    once; a repeat of an item already received (the GCS answered a
    re-request whose original answer was only late) is dropped silently,
    since a request for the expected item is already outstanding -- answering
    each duplicate with a new request would double the traffic from then on.

    An item outside any upload is always answered, so that a GCS never
    resends an item nobody waits for (spec, "Canceling Operations": the
    recipient, idle, "may respond with an appropriate error for that
    state").  From the GCS whose upload ended, within ``timeout * (retries +
    1)`` of its end: the item whose answer ended it (the last item of a
    complete upload, or the refused one) gets that MISSION_ACK again (the
    GCS's copy was lost); after the vehicle cancelled the upload on its own
    timeout, any item gets MAV_MISSION_OPERATION_CANCELLED again.  Any other
    item -- an earlier item of a finished upload, or no upload at all --
    gets MAV_MISSION_ERROR ("not accepting mission commands at all right
    now": no transfer is in progress, as PX4 answers), on which the GCS
    starts over with MISSION_COUNT.

Download (vehicle -> GCS)
    MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT is served with
    MISSION_ITEM_INT and the legacy MISSION_REQUEST with MISSION_ITEM (as PX4
    and ArduPilot do: a GCS that asks the legacy way reads the legacy item);
    the GCS's MISSION_ACK ends it.  Each GCS downloads a snapshot taken at
    its MISSION_REQUEST_LIST, so an upload finishing meanwhile cannot mix two
    missions.  A request beyond the count gets MAV_MISSION_INVALID_SEQUENCE.
    The GCS drives the timeouts of a download (it re-requests); an idle
    download session is dropped after ``timeout * (retries + 1)``.

Timeouts and retries (spec, "Timeouts and Retries"): a request for a mission
item is re-sent after ``item_timeout`` = 250 ms without an answer, at most
``retries`` = 20 times; then the upload is cancelled (MISSION_ACK
MAV_MISSION_OPERATION_CANCELLED to the GCS, ``on_error`` with the reason) and
the server is idle again (and answers that GCS's items with that
cancellation for a while, see above).  The spec's 5 re-requests are too few for a lossy
link: with 30 % of the datagrams lost each way one try succeeds 49 % of the
time, an item is lost after 6 tries with 0.51^6 = 1.8 %, and a 102-item helix
uploads 16 % of the time; 20 re-requests (5 s, as long as PX4 re-requests an
item) lose an item with 7e-7.  ``timeout * (retries + 1)`` (1500 ms, the
default timeout, times 21) bounds the idle download sessions and how long
the end of an upload is repeated to its GCS (the final ACK for a repeated
final item, the cancellation for any item: for a GCS whose copy was lost,
re-sending its item after each of its own timeouts).

Concurrency: one upload at a time.  A new MISSION_COUNT (or
MISSION_REQUEST_LIST, MISSION_CLEAR_ALL) from the GCS that is uploading
restarts/replaces its transfer; MISSION_COUNT, MISSION_CLEAR_ALL or items from
another GCS while an upload runs get MAV_MISSION_DENIED.  A GCS is
identified by its (system, component) ids.  A MISSION_ACK from the uploading
GCS cancels the upload (the spec's cancellation).

Fence (MISSION_TYPE_FENCE, https://mavlink.io/en/services/geofence.html):
uploaded, downloaded and cleared as the mission is (the same transfer, the
items' and ACKs' mission_type FENCE); each item is checked as it arrives by
:func:`autopilot.geofence.check_fence_item` and the complete list goes to
``on_fence(items)`` (the autopilot reads the fence and checks the stored
mission against it).  Without ``on_fence`` a fence upload of one or more
items gets MAV_MISSION_UNSUPPORTED.  RALLY is not stored: its download
answers MISSION_COUNT 0 (QGroundControl asks for it), an upload of 0 items
is accepted and one of more items gets MAV_MISSION_UNSUPPORTED, clearing is
accepted.  MISSION_CLEAR_ALL with MAV_MISSION_TYPE_ALL clears the mission and the fence.
Any other type gets MAV_MISSION_UNSUPPORTED; so do the partial-list messages.

Current item: MISSION_SET_CURRENT (or :meth:`MissionServer.set_current`, for
MAV_CMD_DO_SET_MISSION_CURRENT) answers MISSION_CURRENT, or on failure calls
``on_error`` (the spec: a STATUSTEXT).  :meth:`send_current` and
:meth:`reached` are for the autopilot's mission progress.

Items are kept as :class:`MissionItem` in MISSION_ITEM_INT encoding: global
frames carry latitude/longitude in degE7 (QGroundControl sends the non-_INT
global frame numbers in MISSION_ITEM_INT with degE7 values too, and they are
read the same way), local frames metres * 1e4 (spec: "Frames & Positional
Information"), MAV_FRAME_MISSION x, y as plain integers.  A legacy MISSION_ITEM
(float degrees / metres) is converted on arrival, and back for a legacy
download.  An item uploaded with MISSION_ITEM_INT downloads bit-identical.

Supported items (:func:`check_item`; what each does: :mod:`autopilot.mission_items`):
* NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_TAKEOFF, NAV_LAND and
  DO_SET_ROI_LOCATION in MAV_FRAME_GLOBAL(_INT), MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)
  or MAV_FRAME_LOCAL_NED; a hold time (param1) and an acceptance radius
  (param2) of 0 or more (NaN: none).
* NAV_RETURN_TO_LAUNCH, NAV_DELAY (param1 seconds) and CONDITION_DELAY (as
  NAV_DELAY, as PX4 maps it), DO_CHANGE_SPEED (param1 speed type 0-3,
  param2 speed > 0 m/s, -1 no change, -2 default), DO_JUMP (an earlier
  target, a repeat count of 0 or more), DO_SET_ROI (location or none),
  DO_SET_ROI_NONE and the camera, gimbal, servo and relay commands
  (accepted and skipped) in MAV_FRAME_MISSION (QGroundControl, MAVSDK) --
  and, since they carry no position, also the waypoint frames, which
  Mission Planner style files loaded by MAVProxy put on every item.
Anything else: MAV_MISSION_UNSUPPORTED (command) or
MAV_MISSION_UNSUPPORTED_FRAME (frame).
"""
from __future__ import annotations

import math
from dataclasses import astuple
from typing import Any, Callable, Sequence

from uuv_core.geodesy import valid_latitude_e7, valid_longitude_e7
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import (ALL, DEFAULT_MAX_ITEMS, DEFAULT_TIMEOUT, DO_FRAMES, FENCE, GLOBAL_FRAMES,
                                      ITEM_TIMEOUT, MAX_ALTITUDE, MAX_RETRIES, MAX_SPEED, MISSION, RALLY,
                                      WAYPOINT_FRAMES, MissionItem)

from .geofence import check_fence_item
from .mission_download import DownloadSessions
from .mission_items import SKIPPED
from .mission_upload import UploadReceiver

__all__ = ["MissionServer", "check_item"]

_M = mavlink

def _check_position(item: MissionItem, where: str) -> tuple[int, str] | None:
    """A position-carrying item's frame, latitude/longitude and altitude."""
    if item.frame not in WAYPOINT_FRAMES:
        return (_M.MAV_MISSION_UNSUPPORTED_FRAME,
                f"{where}: frame {item.frame} not supported (use GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT or LOCAL_NED)")
    if item.frame in GLOBAL_FRAMES:
        if not valid_latitude_e7(item.x):
            return _M.MAV_MISSION_INVALID_PARAM5_X, f"{where}: latitude {item.x} degE7 out of range"
        if not valid_longitude_e7(item.y):
            return _M.MAV_MISSION_INVALID_PARAM6_Y, f"{where}: longitude {item.y} degE7 out of range"
    if not (math.isfinite(item.z) and abs(item.z) <= MAX_ALTITUDE):
        return _M.MAV_MISSION_INVALID_PARAM7, f"{where}: altitude/z {item.z} not finite or out of range"
    return None


def _seconds(value: float, result: int, where: str, what: str) -> tuple[int, str] | None:
    if math.isnan(value) or (math.isfinite(value) and value >= 0.0):
        return None
    return result, f"{where}: {what} {value:g} s must be 0 or more"


def check_item(item: MissionItem) -> tuple[int, str] | None:
    """None if the autopilot can fly ``item``, else (MAV_MISSION_RESULT, reason).
    The whole mission is judged on upload (:mod:`autopilot.mission_items`)."""
    where = f"mission item {item.seq}"
    command = item.command
    if command in (_M.MAV_CMD_NAV_WAYPOINT, _M.MAV_CMD_NAV_LOITER_TIME, _M.MAV_CMD_NAV_LOITER_UNLIM,
                   _M.MAV_CMD_NAV_TAKEOFF, _M.MAV_CMD_NAV_LAND, _M.MAV_CMD_DO_SET_ROI_LOCATION):
        bad = _check_position(item, where)
        if bad is None and command in (_M.MAV_CMD_NAV_WAYPOINT, _M.MAV_CMD_NAV_LOITER_TIME):
            bad = _seconds(item.param1, _M.MAV_MISSION_INVALID_PARAM1, where, "hold time")
        if bad is None and command == _M.MAV_CMD_NAV_WAYPOINT and not (
                math.isnan(item.param2) or (math.isfinite(item.param2) and item.param2 >= 0.0)):
            bad = _M.MAV_MISSION_INVALID_PARAM2, f"{where}: acceptance radius {item.param2:g} m must be 0 or more"
        return bad
    if item.frame not in DO_FRAMES:
        return (_M.MAV_MISSION_UNSUPPORTED_FRAME,
                f"{where}: frame {item.frame} not supported for command {command} (use MAV_FRAME_MISSION)")
    if command in (_M.MAV_CMD_NAV_DELAY, _M.MAV_CMD_CONDITION_DELAY):
        if item.param1 == -1.0 and command == _M.MAV_CMD_NAV_DELAY:
            return (_M.MAV_MISSION_INVALID_PARAM1,
                    f"{where}: NAV_DELAY until a time of day not supported (give seconds in param1)")
        return _seconds(item.param1, _M.MAV_MISSION_INVALID_PARAM1, where, "delay")
    if command == _M.MAV_CMD_DO_CHANGE_SPEED:
        if item.param1 not in (0.0, 1.0, 2.0, 3.0):
            return _M.MAV_MISSION_INVALID_PARAM1, f"{where}: speed type {item.param1:g} is not 0-3"
        speed = item.param2
        if not (speed in (-1.0, -2.0) or (math.isfinite(speed) and 0.0 < speed <= MAX_SPEED)):
            return (_M.MAV_MISSION_INVALID_PARAM2,
                    f"{where}: speed {speed:g} must be > 0 m/s, -1 (no change) or -2 (default)")
        return None
    if command == _M.MAV_CMD_DO_JUMP:
        if not (math.isfinite(item.param1) and item.param1 == int(item.param1) and 0 <= item.param1 < item.seq):
            return (_M.MAV_MISSION_INVALID_PARAM1,
                    f"{where}: DO_JUMP target {item.param1:g} must be an earlier item")
        if not (math.isfinite(item.param2) and item.param2 == int(item.param2) and item.param2 >= 0):
            return (_M.MAV_MISSION_INVALID_PARAM2,
                    f"{where}: DO_JUMP repeat {item.param2:g} must be 0 or more (no endless repeat)")
        return None
    if command == _M.MAV_CMD_DO_SET_ROI:
        if item.param1 == _M.MAV_ROI_LOCATION:
            return _check_position(item, where)
        if item.param1 != _M.MAV_ROI_NONE:
            return _M.MAV_MISSION_INVALID_PARAM1, f"{where}: DO_SET_ROI mode {item.param1:g} not supported"
        return None
    if command in (_M.MAV_CMD_NAV_RETURN_TO_LAUNCH, _M.MAV_CMD_DO_SET_ROI_NONE) or command in SKIPPED:
        return None
    return _M.MAV_MISSION_UNSUPPORTED, f"{where}: command {command} not supported"


def _check(item: MissionItem, mission_type: int) -> tuple[int, str] | None:
    return check_fence_item(item) if mission_type == FENCE else check_item(item)


def _partner(msg) -> tuple[int, int]:
    return int(msg.get_srcSystem()), int(msg.get_srcComponent())


class MissionServer:
    """The mission protocol's vehicle side (see the module docstring): the
    stored mission and its current item, the message dispatch, the verdict on
    a complete upload; the transfers are :class:`UploadReceiver` (one upload at
    a time) and :class:`DownloadSessions` (one download per GCS).

    Parameters
    ----------
    send : callable(MAVLink_message)
        Emits one message.
    now : callable() -> float
        The clock (s) for the timeouts.
    on_upload : callable(list[MissionItem]) -> (MAV_MISSION_RESULT, reason)
        Judges a complete upload (an empty list: clear) before the final ACK;
        MAV_MISSION_ACCEPTED replaces the mission, anything else keeps the old
        one and is sent as the ACK's result.  May also return a bare result,
        or None for accepted, or raise ValueError (MAV_MISSION_ERROR).
    system_id, component_id : int
        Our ids (messages targeted elsewhere are ignored; 0 = broadcast).
    max_items : int
        Largest accepted MISSION_COUNT.
    on_error : callable(str) or None
        Every refusal, failed MISSION_SET_CURRENT and timeout with its reason
        (turn it into a STATUSTEXT).
    on_set_current : callable(seq) -> str | None, or None
        Asked before the current item changes; a string refuses it.
    on_fence : callable(list[MissionItem]) -> verdict, or None
        Judges a complete fence upload (an empty list: clear) as on_upload a
        mission; None: fence uploads are refused.
    """

    def __init__(self, send: Callable[[Any], None], now: Callable[[], float],
                 on_upload: Callable[[list], Any], system_id: int = 1, component_id: int = 1,
                 max_items: int = DEFAULT_MAX_ITEMS, *, on_error: Callable[[str], None] | None = None,
                 on_set_current: Callable[[int], str | None] | None = None,
                 item_timeout: float = ITEM_TIMEOUT, timeout: float = DEFAULT_TIMEOUT,
                 retries: int = MAX_RETRIES, on_fence: Callable[[list], Any] | None = None):
        if not 0 <= max_items <= 65535:
            raise ValueError("max_items must be 0..65535 (MISSION_COUNT is a uint16)")
        if not (item_timeout > 0 and timeout > 0 and retries >= 0):
            raise ValueError("timeouts must be > 0 and retries >= 0")
        self._send = send
        self._now = now
        self.on_upload = on_upload
        self.system_id = system_id
        self.component_id = component_id
        self.max_items = max_items
        self.on_error = on_error
        self.on_set_current = on_set_current
        self._items: tuple[MissionItem, ...] = ()
        self.on_fence = on_fence
        #: the stored fence items
        self.fence: tuple[MissionItem, ...] = ()
        self.current = 0
        # idle download sessions, and the end of an upload repeated to its GCS, last this long
        idle_limit = timeout * (retries + 1)
        self.uploads = UploadReceiver(send, self._ack, now, self._error, _check, item_timeout, retries, idle_limit)
        self.downloads = DownloadSessions(send, self._ack, now, idle_limit)

    # -- state ----------------------------------------------------------------
    @property
    def items(self) -> tuple[MissionItem, ...]:
        """The stored mission (seq 0..n-1)."""
        return self._items

    @property
    def count(self) -> int:
        return len(self._items)

    # -- helpers for the autopilot ------------------------------------------
    def send_current(self, seq: int | None = None, mission_state: int | None = None, mission_mode: int = 0) -> None:
        """MISSION_CURRENT (seq defaults to :attr:`current`; total is the item
        count, UINT16_MAX without a mission; mission_state defaults to
        MISSION_STATE_NO_MISSION without a mission, else UNKNOWN)."""
        seq = self.current if seq is None else int(seq)
        total = self.count if self._items else 65535
        if mission_state is None:
            mission_state = _M.MISSION_STATE_UNKNOWN if self._items else _M.MISSION_STATE_NO_MISSION
        self._send(_M.MAVLink_mission_current_message(seq, total, mission_state, mission_mode))

    def reached(self, seq: int) -> None:
        """MISSION_ITEM_REACHED."""
        self._send(_M.MAVLink_mission_item_reached_message(int(seq)))

    def set_current(self, seq: int) -> str | None:
        """Make ``seq`` the current item and broadcast MISSION_CURRENT; returns
        None, or the reason it was refused (nothing sent; on_error called)."""
        seq = int(seq)
        if not 0 <= seq < self.count:
            reason = f"cannot set current mission item {seq}: the mission has {self.count} items"
        else:
            reason = self.on_set_current(seq) if self.on_set_current is not None else None
        if reason:
            self._error(reason)
            return reason
        self.current = seq
        self.send_current()
        return None

    def set_items(self, items: Sequence[MissionItem]) -> None:
        """Replace the stored mission directly (e.g. one loaded at start-up);
        items are renumbered 0..n-1 and each must pass :func:`check_item`."""
        items = [MissionItem(*((i,) + astuple(it)[1:])) for i, it in enumerate(items)]
        if len(items) > self.max_items:
            raise ValueError(f"{len(items)} items exceed max_items {self.max_items}")
        for it in items:
            problem = check_item(it)
            if problem is not None:
                raise ValueError(problem[1])
        self._items = tuple(items)
        self.current = 0

    # -- plumbing ---------------------------------------------------------------
    def _error(self, reason: str) -> None:
        if self.on_error is not None:
            self.on_error(reason)

    def _ack(self, partner: tuple[int, int], result: int, mission_type: int = MISSION) -> None:
        self._send(_M.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type))

    def _addressed_to_us(self, msg) -> bool:
        return (msg.target_system in (0, self.system_id)
                and msg.target_component in (0, self.component_id))

    # -- message dispatch ---------------------------------------------------
    _HANDLED = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                "MISSION_SET_CURRENT", "MISSION_REQUEST_PARTIAL_LIST", "MISSION_WRITE_PARTIAL_LIST")

    def handle(self, msg) -> bool:
        """Process one received message; True if it was a mission message for us."""
        kind = msg.get_type()
        if kind not in self._HANDLED or not self._addressed_to_us(msg):
            return False
        partner = _partner(msg)
        mtype = int(getattr(msg, "mission_type", MISSION))
        if kind == "MISSION_SET_CURRENT":
            self.set_current(msg.seq)
        elif kind in ("MISSION_REQUEST_PARTIAL_LIST", "MISSION_WRITE_PARTIAL_LIST"):
            self._ack(partner, _M.MAV_MISSION_UNSUPPORTED, mtype)
        elif kind == "MISSION_COUNT":
            self._on_count(partner, int(msg.count), mtype)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(partner, msg, mtype)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(partner, mtype)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(partner, int(msg.seq), mtype, legacy=kind == "MISSION_REQUEST")
        elif kind == "MISSION_ACK":
            self._on_ack(partner, mtype)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear(partner, mtype)
        return True

    # -- upload -------------------------------------------------------------------
    def _on_count(self, partner, count: int, mtype: int) -> None:
        if mtype == RALLY or (mtype == FENCE and self.on_fence is None):
            if count == 0:
                self._ack(partner, _M.MAV_MISSION_ACCEPTED, mtype)
            else:
                self._ack(partner, _M.MAV_MISSION_UNSUPPORTED, mtype)
                self._error(f"{'geofence' if mtype == FENCE else 'rally point'} missions are not supported")
            return
        if mtype not in (MISSION, FENCE):
            self._ack(partner, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.uploads.refuses(partner):
            return
        self.uploads.cancel()  # a new MISSION_COUNT from the uploading GCS restarts
        self.downloads.end(partner)
        if count > self.max_items:
            self._ack(partner, _M.MAV_MISSION_NO_SPACE, mtype)
            self._error(f"{'fence' if mtype == FENCE else 'mission'} of {count} items refused: "
                        f"at most {self.max_items} fit")
            return
        if count == 0:
            self._finish(partner, [], -1, mtype)
            return
        self.uploads.start(partner, count, mtype)

    def _on_item(self, partner, msg, mtype: int) -> None:
        if mtype not in (MISSION, FENCE):
            self._ack(partner, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        complete = self.uploads.item(partner, msg)
        if complete is not None:
            self._finish(partner, complete.items, complete.count - 1, complete.mission_type)

    def _judge(self, items: list, mtype: int = MISSION) -> tuple[int, str]:
        """on_upload's (on_fence's) verdict as (MAV_MISSION_RESULT, reason)."""
        try:
            verdict = (self.on_fence if mtype == FENCE else self.on_upload)(list(items))
        except ValueError as exc:
            return _M.MAV_MISSION_ERROR, str(exc)
        if verdict is None:
            return _M.MAV_MISSION_ACCEPTED, ""
        if isinstance(verdict, tuple):
            return int(verdict[0]), (str(verdict[1]) if len(verdict) > 1 and verdict[1] else "")
        return int(verdict), ""

    def _finish(self, partner, items: list, seq: int, mtype: int = MISSION) -> None:
        """Ask on_upload (on_fence), then ACK; replace the list only if accepted."""
        result, reason = self._judge(items, mtype)
        if result == _M.MAV_MISSION_ACCEPTED:
            if mtype == FENCE:
                self.fence = tuple(items)
            else:
                self._items = tuple(items)
                self.current = 0
        else:
            what = "fence" if mtype == FENCE else "mission"
            self._error(reason or f"{what} refused (MAV_MISSION_RESULT {result})")
        self._ack(partner, result, mtype)
        if seq >= 0:
            self.uploads.ended(partner, seq, result, mtype)

    # -- download -----------------------------------------------------------------
    def _on_request_list(self, partner, mtype: int) -> None:
        if mtype == FENCE:
            self.uploads.cancel(partner)
            self.downloads.start(partner, self.fence, FENCE)
            return
        if mtype == RALLY:
            self._send(_M.MAVLink_mission_count_message(partner[0], partner[1], 0, mtype))
            return
        if mtype != MISSION:
            self._ack(partner, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self.uploads.cancel(partner)  # the GCS moved on to another operation
        self.downloads.start(partner, self._items)

    def _on_request(self, partner, seq: int, mtype: int, legacy: bool) -> None:
        if mtype == FENCE:
            self.downloads.serve(partner, seq, self.fence, -1, legacy, FENCE)
            return
        if mtype != MISSION:
            result = _M.MAV_MISSION_INVALID_SEQUENCE if mtype == RALLY else _M.MAV_MISSION_UNSUPPORTED
            self._ack(partner, result, mtype)
            return
        self.downloads.serve(partner, seq, self._items, self.current, legacy)

    def _on_ack(self, partner, mtype: int) -> None:
        if mtype not in (MISSION, FENCE):
            return
        self.downloads.end(partner)
        up = self.uploads.cancel(partner)
        if up is not None:  # the GCS cancelled its upload
            self._error(f"mission upload cancelled by {partner[0]}/{partner[1]} at item {up.expected}")

    # -- clear ----------------------------------------------------------------------
    def _on_clear(self, partner, mtype: int) -> None:
        if mtype == RALLY or (mtype == FENCE and self.on_fence is None):
            self._ack(partner, _M.MAV_MISSION_ACCEPTED, mtype)
            return
        if mtype not in (MISSION, FENCE, ALL):
            self._ack(partner, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.uploads.refuses(partner):
            return
        self.uploads.cancel()
        if mtype in (FENCE, ALL) and self.on_fence is not None:
            result, reason = self._judge([], FENCE)
            if result == _M.MAV_MISSION_ACCEPTED:
                self.fence = ()
            if mtype == FENCE:
                if result != _M.MAV_MISSION_ACCEPTED:
                    self._error(reason or f"fence clear refused (MAV_MISSION_RESULT {result})")
                self._ack(partner, result, mtype)
                return
        result, reason = self._judge([])
        if result == _M.MAV_MISSION_ACCEPTED:
            self._items = ()
            self.current = 0
        else:
            self._error(reason or f"mission clear refused (MAV_MISSION_RESULT {result})")
        self._ack(partner, result, mtype)

    # -- timeouts -------------------------------------------------------------------
    def tick(self) -> None:
        """Run the timeouts: re-request a missing item, give up after the retries,
        drop idle download sessions."""
        t = self._now()
        self.uploads.tick(t)
        self.downloads.tick(t)
