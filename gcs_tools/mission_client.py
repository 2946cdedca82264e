"""The ground station's end of the MAVLink mission protocol
(https://mavlink.io/en/services/mission.html), over a
:class:`gcs_tools.message_link.MessageLink`: upload, download and clear,
with the spec's timeouts and retries.

The retry counts are sized for a lossy radio link (tests/hil/test_lossy_links.py:
30 % of the datagrams lost each way, so an exchange succeeds 49 % of the
time): ``retries`` consecutive failed tries of one exchange end it, 0.51 **
(retries + 1) = 6e-4 for 10 retries.
"""
from __future__ import annotations

from typing import Callable

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import ITEM_TIMEOUT, MAX_RETRIES

from .message_link import LinkError, MessageLink

__all__ = ["MissionClient", "RESTART_AFTER", "UPLOAD_RESTARTS"]

_UPLOAD_ANSWERS = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
#: times an upload or download starts over (MISSION_COUNT, MISSION_REQUEST_LIST)
#: because the vehicle no longer runs it, before its answer is returned
UPLOAD_RESTARTS = 3
#: resends of one item without any answer after which an upload starts over:
#: the vehicle re-requests an item every 250 ms, so 3 timeouts of 1.5 s in a
#: row mean it has given up (or gone), not that its requests were lost
RESTART_AFTER = 3


class MissionClient:
    """Missions to and from the link's target; ``upload_stats`` and
    ``download_stats`` count the last call's recoveries (for tests and logs)."""

    def __init__(self, link: MessageLink):
        self.link = link
        self.upload_stats: dict[str, int] | None = None
        self.download_stats: dict[str, int] | None = None

    def upload(self, items: list, timeout: float = 1.5, retries: int = 10,
                       mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
                       restarts: int = UPLOAD_RESTARTS) -> int:
        """Send MISSION_ITEM_INT messages (seq 0..n-1) through the mission
        protocol; the final MISSION_ACK's result (MAV_MISSION_ACCEPTED = 0).

        The vehicle drives the transfer: every MISSION_REQUEST(_INT) is
        answered with the item it asks for, whatever its seq (a late or
        duplicated request for an earlier item too: the vehicle drops an item
        it already has).  After ``timeout`` without a request or an ACK the
        GCS resends MISSION_COUNT if no item was asked for yet, else the
        highest item asked for -- the one the vehicle waits for, or, once the
        final item was sent, the final one, which a vehicle whose ACK was
        lost answers with that ACK again.  ``retries`` such timeouts in a row
        end the upload (LinkError).

        The upload starts over with MISSION_COUNT (at most ``restarts``
        times; then the vehicle's answer is returned, or LinkError) when the
        vehicle no longer runs it: after RESTART_AFTER resends of an item
        without an answer, on MAV_MISSION_OPERATION_CANCELLED (the vehicle
        gave up on its own timeout), and on MAV_MISSION_ERROR before the
        final item was sent (the vehicle's answer to an item outside any
        transfer).  MAV_MISSION_ERROR after the final item was sent is either
        the vehicle's verdict on the mission or, when the GCS had answered a
        late request with an earlier item, the vehicle's answer to that item:
        the final item is sent once more, and a vehicle that ended the
        transfer answers it with its verdict again (a second ERROR is
        returned, an ACCEPTED taken).  MAV_MISSION_ACCEPTED before the final
        item was sent is a stale answer (an earlier upload's) and ignored;
        any other result is the vehicle's refusal and returned."""
        def answers(m) -> bool:
            return m.get_type() in _UPLOAD_ANSWERS and getattr(m, "mission_type", 0) == mission_type

        count_msg = mavlink.MAVLink_mission_count_message(self.link.target_system, self.link.target_component,
                                                          len(items), mission_type)
        final = len(items) - 1
        restarts_left = restarts
        #: counters of the last call (restarts, resends, stale answers), for tests and logs
        self.upload_stats = stats = {"restarts": 0, "resends": 0, "stale": 0}

        def start():
            self.link.drain_where(answers)  # what earlier exchanges and attempts left
            self.link.send(count_msg)
            return None, final < 0, False  # (the highest item asked for, final item sent, probing)

        highest, final_sent, probing = start()
        silent = 0  # timeouts in a row
        resent = 0  # resends of the same item in a row
        while True:
            msg = self.link.wait(answers, timeout)
            if msg is None:
                silent += 1
                if silent > retries:
                    raise LinkError("mission upload: the vehicle stopped answering")
                if highest is not None and resent >= RESTART_AFTER and restarts_left > 0:
                    restarts_left -= 1
                    stats["restarts"] += 1
                    highest, final_sent, probing = start()  # nobody waits for that item any more
                    resent = 0
                    continue
                self.link.send(count_msg if highest is None else highest)
                stats["resends"] += 1
                resent += 1
                continue
            silent = 0
            if msg.get_type() != "MISSION_ACK":
                if not 0 <= msg.seq <= final:
                    continue
                item = items[msg.seq]
                if msg.get_type() == "MISSION_REQUEST":
                    item = _item_as_float(item)
                self.link.send(item)
                if highest is None or msg.seq >= highest.seq:
                    resent = 0  # the vehicle still runs the transfer
                    highest = item
                    final_sent = final_sent or msg.seq == final
                else:
                    stats["stale"] += 1  # a late or duplicated request for an earlier item
                continue
            result = msg.type
            if result == mavlink.MAV_MISSION_ACCEPTED:
                if final_sent:
                    return result
                stats["stale"] += 1  # not this transfer's: the final item was not sent yet
                continue
            if result == mavlink.MAV_MISSION_ERROR and final_sent:
                if probing:
                    return result  # the vehicle said it again: its verdict
                probing = True
                self.link.send(count_msg if highest is None else highest)
                stats["resends"] += 1
                continue
            if result in (mavlink.MAV_MISSION_ERROR, mavlink.MAV_MISSION_OPERATION_CANCELLED) and restarts_left > 0:
                restarts_left -= 1
                stats["restarts"] += 1
                highest, final_sent, probing = start()
                resent = 0
                continue
            return result

    def download(self, timeout: float = 1.5, retries: int = 10,
                         mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
                         item_timeout: float = ITEM_TIMEOUT, item_retries: int = MAX_RETRIES,
                         restarts: int = UPLOAD_RESTARTS) -> list:
        """MISSION_REQUEST_LIST (re-sent after ``timeout``, at most ``retries``
        times), then each item with MISSION_REQUEST_INT (re-sent after the
        spec's ``item_timeout``, at most ``item_retries`` times: 5 s per item,
        as long as PX4 re-requests an item of an upload); the MISSION_ITEM_INT
        messages, in order, and a MISSION_ACK (accepted) to end it.

        A MISSION_ACK with an error while items are requested (e.g.
        MAV_MISSION_INVALID_SEQUENCE: the vehicle no longer has the count it
        announced, or MAV_MISSION_OPERATION_CANCELLED), or an item still
        missing after its retries, starts the download over with
        MISSION_REQUEST_LIST, at most ``restarts`` times; then LinkError."""
        def ack(m) -> bool:
            return (m.get_type() == "MISSION_ACK" and getattr(m, "mission_type", 0) == mission_type
                    and m.type != mavlink.MAV_MISSION_ACCEPTED)

        #: counters of the last call (restarts), for tests and logs
        self.download_stats = stats = {"restarts": 0}
        problem = ""
        for attempt in range(restarts + 1):
            if attempt:
                stats["restarts"] += 1
            self.link.drain_where(lambda m: m.get_type() in ("MISSION_COUNT", "MISSION_ITEM_INT") or ack(m))
            for _ in range(retries + 1):
                self.link.send(mavlink.MAVLink_mission_request_list_message(
                    self.link.target_system, self.link.target_component, mission_type))
                count = self.link.wait_type("MISSION_COUNT", timeout,
                                            where=lambda m: getattr(m, "mission_type", 0) == mission_type)
                if count is not None:
                    break
            else:
                raise LinkError("mission download: no MISSION_COUNT")
            items = self._download_items(count.count, mission_type, item_timeout, item_retries, ack)
            if isinstance(items, str):
                problem = items
                continue
            self.link.send(mavlink.MAVLink_mission_ack_message(self.link.target_system, self.link.target_component,
                                                               mavlink.MAV_MISSION_ACCEPTED, mission_type))
            return items
        raise LinkError(f"mission download: {problem} ({restarts} restarts)")

    def _download_items(self, count: int, mission_type: int, item_timeout: float, item_retries: int,
                        ack: Callable):
        """Items 0..count-1, or (a string) why the download must start over."""
        items = []
        for seq in range(count):
            for _ in range(item_retries + 1):
                self.link.send(mavlink.MAVLink_mission_request_int_message(
                    self.link.target_system, self.link.target_component, seq, mission_type))
                got = self.link.wait(lambda m, s=seq: (m.get_type() == "MISSION_ITEM_INT" and m.seq == s
                                                       and getattr(m, "mission_type", 0) == mission_type) or ack(m),
                                     item_timeout)
                if got is None:
                    continue
                if got.get_type() == "MISSION_ACK":
                    return f"item {seq} refused (MAV_MISSION_RESULT {got.type})"
                # earlier items answering late or duplicated requests: never wanted again
                self.link.drain_where(lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq <= s)
                items.append(got)
                break
            else:
                return f"no item {seq}"
        return items

    def clear(self, timeout: float = 1.5, retries: int = 10) -> int:
        self.link.drain_type("MISSION_ACK")
        for _ in range(retries + 1):
            self.link.send(mavlink.MAVLink_mission_clear_all_message(
                self.link.target_system, self.link.target_component, mavlink.MAV_MISSION_TYPE_MISSION))
            ack = self.link.wait_type("MISSION_ACK", timeout)
            if ack is not None:
                return ack.type
        raise LinkError("mission clear: no MISSION_ACK")



def _item_as_float(item):
    """MISSION_ITEM (float lat/lon) for a vehicle that asked with MISSION_REQUEST."""
    local = item.frame in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU)
    scale = 1e-4 if local else 1e-7
    frame = {mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}.get(item.frame, item.frame)
    return mavlink.MAVLink_mission_item_message(item.target_system, item.target_component, item.seq, frame,
                                                item.command, item.current, item.autocontinue, item.param1,
                                                item.param2, item.param3, item.param4, item.x * scale,
                                                item.y * scale, item.z, item.mission_type)

