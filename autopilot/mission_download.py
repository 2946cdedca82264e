"""Mission downloads (vehicle -> GCS) as the vehicle serves them (socket-free).

Each GCS downloads a snapshot of the mission taken at its
MISSION_REQUEST_LIST (:class:`Download`), so an upload finishing meanwhile
cannot mix two missions; a request without one is served from the mission
stored now.  The GCS drives the timeouts (it re-requests); a session idle for
``idle_limit`` s is dropped.  The protocol's rules are in
:mod:`autopilot.mission_protocol`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import MISSION

__all__ = ["Download", "DownloadSessions"]

_M = mavlink


@dataclass
class Download:
    """One GCS's download: the mission it was told the count of, and when the idle session is dropped."""

    items: tuple
    deadline: float
    mission_type: int = MISSION


class DownloadSessions:
    """The downloads in progress, one per GCS (system, component).

    ``send(msg)`` emits a message, ``ack(partner, result)`` a MISSION_ACK,
    ``now()`` is the clock."""

    def __init__(self, send: Callable[[Any], None], ack: Callable[[tuple[int, int], int], None],
                 now: Callable[[], float], idle_limit: float):
        self._send = send
        self._ack = ack
        self._now = now
        self.idle_limit = idle_limit
        self._sessions: dict[tuple[int, int], Download] = {}

    def start(self, partner: tuple[int, int], items: tuple, mission_type: int = MISSION) -> None:
        """MISSION_REQUEST_LIST: snapshot ``items`` for ``partner``, answer MISSION_COUNT."""
        self._sessions[partner] = Download(items, self._now() + self.idle_limit, mission_type)
        self._send(_M.MAVLink_mission_count_message(partner[0], partner[1], len(items), mission_type))

    def serve(self, partner: tuple[int, int], seq: int, items: tuple, current: int, legacy: bool,
              mission_type: int = MISSION) -> None:
        """MISSION_REQUEST_INT (MISSION_REQUEST if ``legacy``) for item ``seq``,
        from ``partner``'s snapshot of ``mission_type``, else from ``items`` (the stored list)."""
        session = self._sessions.get(partner)
        if session is None or session.mission_type != mission_type:  # no MISSION_REQUEST_LIST first, or expired
            session = self._sessions[partner] = Download(items, 0.0, mission_type)
        session.deadline = self._now() + self.idle_limit
        if not 0 <= seq < len(session.items):
            self._ack(partner, _M.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        item = session.items[seq]
        if legacy:
            self._send(item.to_float_message(partner[0], partner[1], seq == current))
        else:
            self._send(item.to_int_message(partner[0], partner[1], seq == current))

    def end(self, partner: tuple[int, int]) -> None:
        """``partner``'s download is over (its MISSION_ACK, or it moved on)."""
        self._sessions.pop(partner, None)

    def tick(self, t: float) -> None:
        """Drop the idle sessions."""
        for partner in [p for p, s in self._sessions.items() if t >= s.deadline]:
            del self._sessions[partner]
