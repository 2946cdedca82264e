"""A mission upload (GCS -> vehicle) as the vehicle receives it (socket-free).

One :class:`Upload` runs at a time: :class:`UploadReceiver` requests its items
in order, takes each as it arrives (checked by the injected ``check``),
re-requests a missing one after ``item_timeout`` up to ``retries`` times and
then cancels the upload, and repeats how the last upload ended to its GCS for
``idle_limit`` s (:class:`UploadEnd`).  The protocol's rules are in
:mod:`autopilot.mission_protocol`, whose :class:`MissionServer` dispatches the
messages, judges a complete upload and stores it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import MISSION, MissionItem

__all__ = ["Upload", "UploadEnd", "UploadReceiver"]

_M = mavlink


@dataclass
class Upload:
    """The upload in progress: from ``partner`` (system, component), ``count``
    items, those received so far, the one expected next and its re-requests."""

    partner: tuple[int, int]
    count: int
    items: list
    expected: int = 0
    deadline: float = 0.0
    retries: int = 0
    legacy: bool = False  # the GCS answered with MISSION_ITEM
    mission_type: int = MISSION  # MISSION or FENCE


@dataclass(frozen=True)
class UploadEnd:
    """How the last upload ended: a repeat of item ``seq`` (of any item if
    None: the upload was cancelled) from ``partner`` before ``until`` gets
    MISSION_ACK ``result`` again (its ACK was lost)."""

    partner: tuple[int, int]
    seq: int | None
    result: int
    until: float
    mission_type: int = MISSION

    def repeats_for(self, partner: tuple[int, int], seq: int, now: float) -> bool:
        return self.partner == partner and now <= self.until and (self.seq is None or seq == self.seq)


class UploadReceiver:
    """The vehicle's end of one upload at a time (see the module docstring).

    ``send(msg)`` emits a message, ``ack(partner, result)`` a MISSION_ACK,
    ``now()`` is the clock, ``on_error(reason)`` hears every refusal and
    timeout, ``check(item, mission_type)`` is None for an item the vehicle
    takes, else (MAV_MISSION_RESULT, reason)."""

    def __init__(self, send: Callable[[Any], None], ack: Callable[[tuple[int, int], int, int], None],
                 now: Callable[[], float], on_error: Callable[[str], None],
                 check: Callable[[MissionItem, int], tuple[int, str] | None],
                 item_timeout: float, retries: int, idle_limit: float):
        self._send = send
        self._ack = ack
        self._now = now
        self._error = on_error
        self._check = check
        self.item_timeout = item_timeout
        self.retries = retries
        self.idle_limit = idle_limit
        self._upload: Upload | None = None
        self._end: UploadEnd | None = None

    @property
    def partner(self) -> tuple[int, int] | None:
        """Who is uploading (None: no upload in progress)."""
        return None if self._upload is None else self._upload.partner

    def refuses(self, partner: tuple[int, int]) -> bool:
        """Another GCS is uploading: answer ``partner`` DENIED."""
        up = self._upload
        if up is not None and up.partner != partner:
            self._ack(partner, _M.MAV_MISSION_DENIED)
            self._error(f"mission upload from {up.partner[0]}/{up.partner[1]} in progress: "
                        f"request from {partner[0]}/{partner[1]} denied")
            return True
        return False

    @property
    def mission_type(self) -> int | None:
        """The mission type being uploaded (None: no upload in progress)."""
        return None if self._upload is None else self._upload.mission_type

    def start(self, partner: tuple[int, int], count: int, mission_type: int = MISSION) -> None:
        """MISSION_COUNT ``count`` (> 0): request item 0."""
        self._end = None
        self._upload = Upload(partner, count, [None] * count, mission_type=mission_type)
        self._request(self._upload)

    def cancel(self, partner: tuple[int, int] | None = None) -> Upload | None:
        """Drop the upload in progress (only ``partner``'s, if given); the one dropped."""
        up = self._upload
        if up is None or (partner is not None and up.partner != partner):
            return None
        self._upload = None
        return up

    def ended(self, partner: tuple[int, int], seq: int, result: int, mission_type: int = MISSION) -> None:
        """The complete upload whose last item was ``seq`` was answered ``result``."""
        self._end = UploadEnd(partner, seq, result, self._now() + self.idle_limit, mission_type)

    def item(self, partner: tuple[int, int], msg) -> Upload | None:
        """A MISSION_ITEM(_INT) of the mission; the upload, if this was its last item."""
        up = self._upload
        seq = int(msg.seq)
        if up is None or up.partner != partner:
            if self.refuses(partner):
                return None
            if self._end is not None and self._end.repeats_for(partner, seq, self._now()):
                self._ack(partner, self._end.result, self._end.mission_type)  # the end again: that ACK was lost
                return None
            # no upload waits for this item (an earlier item of a finished
            # upload, answering a late request, or none at all): say so, the
            # GCS starts over (silence would leave it resending the item)
            self._ack(partner, _M.MAV_MISSION_ERROR, int(getattr(msg, "mission_type", MISSION)))
            return None
        if seq != up.expected:
            if seq > up.expected:
                self._request(up)  # skipped ahead: drop it, ask for the expected one again
            return None  # seq < expected: a late duplicate; the request for `expected` is outstanding
        try:
            item = MissionItem.from_message(msg)
        except ValueError as exc:
            self._abort(up, exc.args[1], f"mission item {seq}: {exc.args[0]}")
            return None
        problem = self._check(item, up.mission_type)
        if problem is not None:
            self._abort(up, *problem)
            return None
        up.items[seq] = item
        up.legacy = up.legacy or msg.get_type() == "MISSION_ITEM"
        up.expected += 1
        up.retries = 0
        if up.expected < up.count:
            self._request(up)
            return None
        self._upload = None
        return up

    def tick(self, t: float) -> None:
        """Re-request a missing item, give up after the retries; forget an old end."""
        up = self._upload
        if up is not None and t >= up.deadline:
            if up.retries < self.retries:
                up.retries += 1
                self._request(up)
            else:
                self._ack(up.partner, _M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
                self._finish(_M.MAV_MISSION_OPERATION_CANCELLED, None)
                self._error(f"mission upload from {up.partner[0]}/{up.partner[1]} timed out waiting for "
                            f"item {up.expected} of {up.count} ({self.retries} re-requests)")
        if self._end is not None and t > self._end.until:
            self._end = None

    def _request(self, up: Upload) -> None:
        self._send(_M.MAVLink_mission_request_int_message(up.partner[0], up.partner[1], up.expected,
                                                          up.mission_type))
        up.deadline = self._now() + self.item_timeout

    def _abort(self, up: Upload, result: int, reason: str) -> None:
        self._ack(up.partner, result, up.mission_type)
        self._finish(result, up.expected)
        self._error(reason)

    def _finish(self, result: int, seq: int | None) -> None:
        """The upload is over, ``result`` its end, repeated to a repeat of item
        ``seq`` (of any item: None) for a while."""
        up = self._upload
        self._upload = None
        if up is not None:
            self._end = UploadEnd(up.partner, seq, result, self._now() + self.idle_limit, up.mission_type)
