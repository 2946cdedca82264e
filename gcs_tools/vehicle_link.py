"""The ground-station side of MAVLink: one vehicle link with the client ends of
the command, parameter and mission protocols (pymavlink on the wire).

A background thread receives everything (and hands every message to an
optional ``on_message`` callback, e.g. the MCAP logger) and sends the
ground station's HEARTBEAT at 1 Hz; the protocol methods wait on what it
received, with the MAVLink spec's timeouts and retries.

The retry counts are sized for a lossy radio link (tests/hil/test_lossy_links.py:
30 % of the datagrams lost each way, so an exchange succeeds 49 % of the
time): ``retries`` consecutive failed tries of one exchange end it, 0.51 **
(retries + 1) = 6e-4 for 10 retries.  Each exchange first drops from the inbox
the answers that earlier exchanges left there (late or duplicated datagrams),
so that a stale answer is never taken for the new one.
"""
from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

from uuv_core.mavlink.link import DatagramReader, bind_to_route, mavlink, mavutil, receive

from uuv_core.helix import helix_waypoints
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.mission import ITEM_TIMEOUT, MAX_RETRIES
from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.param_encoding import decode, encode
from uuv_core.mavlink.protocol import GCS_COMPONENT_ID, GCS_SYSTEM_ID

#: bytes of socket receive buffer asked for (the kernel may cap it)
RECEIVE_BUFFER = 8 * 1024 * 1024
#: wall s after which a silent peer of a listening (udpin) link is forgotten:
#: pymavlink sends to every peer it has heard, and on Linux a send to a dead
#: one (a restarted autopilot's old port) makes the next send fail with
#: ECONNREFUSED, which would starve the live peer; the vehicle's 1 Hz
#: HEARTBEAT keeps a live one well inside this
PEER_TIMEOUT = 3.0
_UPLOAD_ANSWERS = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
#: times an upload or download starts over (MISSION_COUNT, MISSION_REQUEST_LIST)
#: because the vehicle no longer runs it, before its answer is returned
UPLOAD_RESTARTS = 3
#: resends of one item without any answer after which an upload starts over:
#: the vehicle re-requests an item every 250 ms, so 3 timeouts of 1.5 s in a
#: row mean it has given up (or gone), not that its requests were lost
RESTART_AFTER = 3


class LinkError(RuntimeError):
    """A protocol exchange failed (timeout, refusal); the message says which."""


@dataclass
class ParamValue:
    name: str
    value: float
    type: int
    index: int
    count: int


class VehicleLink:
    def __init__(self, url: str = "udpin:127.0.0.1:14550", target_system: int = 1, target_component: int = 1,
                 on_message: Callable | None = None, heartbeat: bool = True,
                 source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID,
                 signing=None):
        self.conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                               dialect="common", robust_parsing=True, udp_timeout=PEER_TIMEOUT)
        #: MAVLink 2 signing (uuv_core.signing.Signing) or None: when on, what
        #: is sent is signed and unsigned or badly signed telemetry is refused
        self.signing = signing
        self.link_signing = signing.link(url) if signing is not None else None
        if self.link_signing is not None:
            self.link_signing.install(self.conn.mav)
        port = getattr(self.conn, "port", None)
        if url.startswith("udpout:") and getattr(self.conn, "destination_addr", None):
            bind_to_route(port, *self.conn.destination_addr)  # not 0.0.0.0 (see udp_client)
        if hasattr(port, "setsockopt"):
            # a lockstep autopilot streams telemetry tens of times faster than
            # real time: a deep receive buffer rides out this thread's pauses
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self.target_system, self.target_component = target_system, target_component
        self.on_message = on_message
        self._cond = threading.Condition()
        self._inbox: deque = deque(maxlen=20000)
        self._latest: dict[str, object] = {}
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self.send_heartbeats = heartbeat
        self.received = 0
        # UDP is read one datagram at a time, each parsed by itself (see
        # uuv_core.mavlink.link.DatagramReader): pymavlink's own reader takes
        # the socket for one byte stream (a stray 2-byte datagram would eat
        # the next genuine frame) and, listening, adds every sender to the
        # peers it sends to before parsing anything; here only senders of
        # accepted (signed, when signing is on) messages become peers
        self._reader = DatagramReader(port, self.link_signing) if isinstance(self.conn, mavutil.mavudp) else None
        self._thread = threading.Thread(target=self._run, name="vehicle-link", daemon=True)
        self._thread.start()

    # -- plumbing ----------------------------------------------------------
    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.signing is not None:
                with self._send_lock:
                    self.signing.tick()
            if self.send_heartbeats and now >= next_hb:  # (udpin drops sends until a peer is heard)
                next_hb = now + 1.0
                self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                            0, 0, mavlink.MAV_STATE_ACTIVE, 3))
            for msg in self._receive(0.05):
                self.received += 1
                if self.on_message is not None:
                    try:
                        self.on_message(msg)
                    except Exception:  # noqa: BLE001
                        pass
                with self._cond:
                    self._inbox.append(msg)
                    self._latest[msg.get_type()] = msg
                    self._cond.notify_all()

    def _receive(self, timeout: float) -> list:
        """What has arrived within ``timeout`` s, valid (and accepted) messages only.
        Parsing holds the send lock: the signing state it updates (the
        timestamp) is the one sending increments."""
        if self._reader is None:  # serial, TCP...: pymavlink's stream parser
            try:
                if self.signing is None:
                    msg = self.conn.recv_match(blocking=True, timeout=timeout)
                else:
                    with self._send_lock:
                        msg = self.conn.recv_match(blocking=False)
                    if msg is None:
                        time.sleep(min(timeout, 0.005))
            except Exception:  # noqa: BLE001 -- garbage on the wire never stops the link
                return []
            return [] if msg is None or msg.get_type() == "BAD_DATA" else [msg]
        try:
            if not select.select([self.conn.port], [], [], timeout)[0]:
                return []
        except (OSError, ValueError):
            return []
        with self._send_lock:
            messages, _ = receive(self._reader)
        if getattr(self.conn, "udp_server", False):
            now = time.time()
            for msg in messages:  # pymavlink's udpin sends to these peers
                self.conn.clients.add(msg._hil_from)
                self.conn.clients_last_alive[msg._hil_from] = now
        return messages

    def send(self, msg) -> None:
        with self._send_lock:
            try:
                self.conn.mav.send(msg)
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.conn.close()
        if self.signing is not None:
            self.signing.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def latest(self, kind: str):
        with self._cond:
            return self._latest.get(kind)

    def wait(self, predicate: Callable, timeout: float, consume: bool = True):
        """The first received message (after now, from the inbox) satisfying predicate."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for i, msg in enumerate(self._inbox):
                    if predicate(msg):
                        if consume:
                            del self._inbox[i]
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, 0.05))

    def drain(self) -> None:
        with self._cond:
            self._inbox.clear()

    def wait_type(self, kind: str, timeout: float, where: Callable | None = None):
        return self.wait(lambda m: m.get_type() == kind and (where is None or where(m)), timeout)

    def wait_heartbeat(self, timeout: float = 10.0):
        msg = self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.target_system
                        and m.get_srcComponent() == self.target_component, timeout)
        if msg is None:
            raise LinkError(f"no HEARTBEAT from vehicle {self.target_system}/{self.target_component} in {timeout} s")
        return msg

    # -- commands ----------------------------------------------------------
    def command(self, command: int, *params: float, timeout: float = 1.0, retries: int = 10) -> int:
        """COMMAND_LONG, resent with an increasing confirmation until its COMMAND_ACK; the MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        self.drain_where(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        for confirmation in range(retries + 1):
            self.send(mavlink.MAVLink_command_long_message(self.target_system, self.target_component, command,
                                                           min(confirmation, 255), *p))
            ack = self.wait_type("COMMAND_ACK", timeout, where=lambda m: m.command == command)
            if ack is not None:
                return ack.result
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def command_int(self, command: int, frame: int, params=(0.0, 0.0, 0.0, 0.0), x: int = 0, y: int = 0,
                    z: float = 0.0, timeout: float = 1.0, retries: int = 10) -> int:
        """COMMAND_INT (positions in degE7), resent until its COMMAND_ACK; the MAV_RESULT."""
        self.drain_where(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        for _ in range(retries + 1):
            self.send(mavlink.MAVLink_command_int_message(self.target_system, self.target_component, frame, command,
                                                          0, 0, *params, int(x), int(y), float(z)))
            ack = self.wait_type("COMMAND_ACK", timeout, where=lambda m: m.command == command)
            if ack is not None:
                return ack.result
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def goto(self, lat_e7: int, lon_e7: int, depth: float, yaw: float = math.nan, speed: float = -1.0) -> int:
        """MAV_CMD_DO_REPOSITION as COMMAND_INT (QGroundControl's *Go to
        location*): fly to the point at ``depth`` (m), ``yaw`` (rad; NaN:
        keep), ``speed`` (m/s; -1: the vehicle's MIS_SPEED), and hold there."""
        return self.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                (float(speed), float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, float(yaw)),
                                lat_e7, lon_e7, -float(depth))

    def arm(self, arm: bool = True) -> int:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def set_mode(self, mode: Mode) -> int:
        main, sub = mode.value
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def start_mission(self) -> int:
        return self.command(mavlink.MAV_CMD_MISSION_START, 0, 0)

    # -- parameters --------------------------------------------------------
    @staticmethod
    def _param(msg) -> ParamValue:
        return ParamValue(decode_text(msg.param_id), decode(msg.param_value, msg.param_type), msg.param_type,
                          msg.param_index, msg.param_count)

    def param_list(self, timeout: float = 60.0, retries: int = 10, quiet: float = 0.5) -> dict[str, ParamValue]:
        """Every parameter: PARAM_REQUEST_LIST, then, each time the stream has
        been ``quiet`` for that long, the missing indices re-requested one by
        one with PARAM_REQUEST_READ (the spec's recovery) -- or, while nothing
        at all has arrived, PARAM_REQUEST_LIST again.  Fails after ``retries``
        such rounds in a row without a new parameter, or after ``timeout``."""
        self.drain_type("PARAM_VALUE")
        request = mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component)
        self.send(request)
        params: dict[int, ParamValue] = {}
        count = None
        deadline = time.monotonic() + timeout
        fruitless = 0
        progress = False
        while time.monotonic() < deadline:
            msg = self.wait_type("PARAM_VALUE", quiet)
            if msg is not None:
                p = self._param(msg)
                count = p.count
                if 0 <= p.index < p.count and p.index not in params:
                    params[p.index] = p
                    progress = True
                if len(params) >= count:
                    break
                continue
            fruitless = 0 if progress else fruitless + 1
            progress = False
            if fruitless > retries:
                break
            if count is None:
                self.send(request)  # the request or the whole answer was lost
                continue
            for index in range(count):
                if index not in params:
                    self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                         b"", index))
        if count is None or len(params) < count:
            raise LinkError(f"parameter list incomplete: {len(params)} of {count}")
        return {p.name: p for p in params.values()}

    def drain_type(self, kind: str) -> None:
        self.drain_where(lambda m: m.get_type() == kind)

    def drain_where(self, predicate: Callable) -> None:
        """Drop the messages satisfying predicate from the inbox."""
        with self._cond:
            keep = [m for m in self._inbox if not predicate(m)]
            self._inbox.clear()
            self._inbox.extend(keep)

    def _drain_param(self, name: str) -> None:
        self.drain_where(lambda m: m.get_type() == "PARAM_VALUE" and self._param(m).name == name)

    def param_get(self, name: str, timeout: float = 1.0, retries: int = 10) -> ParamValue:
        self._drain_param(name)
        for _ in range(retries + 1):
            self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                 name.encode(), -1))
            msg = self.wait_type("PARAM_VALUE", timeout, where=lambda m: self._param(m).name == name)
            if msg is not None:
                return self._param(msg)
        raise LinkError(f"no PARAM_VALUE for {name}")

    def param_set(self, name: str, value: float, param_type: int | None = None, timeout: float = 1.0,
                  retries: int = 10, settle: float = 0.25) -> ParamValue:
        """PARAM_SET; the vehicle's PARAM_VALUE answer (the old value if it refused).

        A PARAM_VALUE is the same message whether it answers this write or an
        earlier read or write, and a late, duplicated or not yet read answer
        to one of those can arrive after the write is sent.  So an answer
        with another value than the one written is not taken at once: the
        answer to this write may still follow it, and is waited for during
        ``settle`` seconds.  Only when the write, sent again after that (the
        stale answers meanwhile arrived and were dropped), is answered with
        another value once more is that answer taken for a refusal."""
        if param_type is None:
            param_type = self.param_get(name).type
        if param_type == mavlink.MAV_PARAM_TYPE_INT32 and float(value) != int(value):
            raise LinkError(f"{name} is an integer parameter: {value!r} is not a whole number")
        wanted = decode(encode(value, param_type), param_type)  # as PARAM_VALUE carries it

        def written(m) -> bool:
            answer = self._param(m)
            return answer.name == name and (answer.value == wanted
                                            or (math.isnan(wanted) and math.isnan(answer.value)))

        refused = None
        for _ in range(retries + 1):
            self._drain_param(name)
            self.send(mavlink.MAVLink_param_set_message(self.target_system, self.target_component, name.encode(),
                                                        encode(value, param_type), param_type))
            msg = self.wait_type("PARAM_VALUE", timeout, where=lambda m: self._param(m).name == name)
            if msg is None:
                continue
            if written(msg):
                return self._param(msg)
            late = self.wait_type("PARAM_VALUE", settle, where=written)
            if late is not None:
                return self._param(late)  # the first answer was a stale one
            if refused is not None:
                return self._param(msg)  # refused twice: the vehicle kept its value
            refused = self._param(msg)
        if refused is not None:
            return refused
        raise LinkError(f"no PARAM_VALUE answering PARAM_SET {name}")

    # -- missions ----------------------------------------------------------
    def upload_mission(self, items: list, timeout: float = 1.5, retries: int = 10,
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

        count_msg = mavlink.MAVLink_mission_count_message(self.target_system, self.target_component, len(items),
                                                          mission_type)
        final = len(items) - 1
        restarts_left = restarts
        #: counters of the last call (restarts, resends, stale answers), for tests and logs
        self.upload_stats = stats = {"restarts": 0, "resends": 0, "stale": 0}

        def start():
            self.drain_where(answers)  # what earlier exchanges and attempts left
            self.send(count_msg)
            return None, final < 0, False  # (the highest item asked for, final item sent, probing)

        highest, final_sent, probing = start()
        silent = 0  # timeouts in a row
        resent = 0  # resends of the same item in a row
        while True:
            msg = self.wait(answers, timeout)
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
                self.send(count_msg if highest is None else highest)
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
                self.send(item)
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
                self.send(count_msg if highest is None else highest)
                stats["resends"] += 1
                continue
            if result in (mavlink.MAV_MISSION_ERROR, mavlink.MAV_MISSION_OPERATION_CANCELLED) and restarts_left > 0:
                restarts_left -= 1
                stats["restarts"] += 1
                highest, final_sent, probing = start()
                resent = 0
                continue
            return result

    def download_mission(self, timeout: float = 1.5, retries: int = 10,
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
            self.drain_where(lambda m: m.get_type() in ("MISSION_COUNT", "MISSION_ITEM_INT") or ack(m))
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_mission_request_list_message(self.target_system, self.target_component,
                                                                       mission_type))
                count = self.wait_type("MISSION_COUNT", timeout,
                                       where=lambda m: getattr(m, "mission_type", 0) == mission_type)
                if count is not None:
                    break
            else:
                raise LinkError("mission download: no MISSION_COUNT")
            items = self._download_items(count.count, mission_type, item_timeout, item_retries, ack)
            if isinstance(items, str):
                problem = items
                continue
            self.send(mavlink.MAVLink_mission_ack_message(self.target_system, self.target_component,
                                                          mavlink.MAV_MISSION_ACCEPTED, mission_type))
            return items
        raise LinkError(f"mission download: {problem} ({restarts} restarts)")

    def _download_items(self, count: int, mission_type: int, item_timeout: float, item_retries: int,
                        ack: Callable):
        """Items 0..count-1, or (a string) why the download must start over."""
        items = []
        for seq in range(count):
            for _ in range(item_retries + 1):
                self.send(mavlink.MAVLink_mission_request_int_message(self.target_system, self.target_component,
                                                                      seq, mission_type))
                got = self.wait(lambda m, s=seq: (m.get_type() == "MISSION_ITEM_INT" and m.seq == s
                                                  and getattr(m, "mission_type", 0) == mission_type) or ack(m),
                                item_timeout)
                if got is None:
                    continue
                if got.get_type() == "MISSION_ACK":
                    return f"item {seq} refused (MAV_MISSION_RESULT {got.type})"
                # earlier items answering late or duplicated requests: never wanted again
                self.drain_where(lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq <= s)
                items.append(got)
                break
            else:
                return f"no item {seq}"
        return items

    def clear_mission(self, timeout: float = 1.5, retries: int = 10) -> int:
        self.drain_type("MISSION_ACK")
        for _ in range(retries + 1):
            self.send(mavlink.MAVLink_mission_clear_all_message(self.target_system, self.target_component,
                                                                mavlink.MAV_MISSION_TYPE_MISSION))
            ack = self.wait_type("MISSION_ACK", timeout)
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


def waypoint_item(seq: int, lat_e7: int, lon_e7: int, relative_alt: float, target=(1, 1)):
    """A MAV_CMD_NAV_WAYPOINT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (depth = -alt)."""
    return mavlink.MAVLink_mission_item_int_message(target[0], target[1], seq,
                                                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                    mavlink.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
                                                    0.0, 0.0, 0.0, math.nan, lat_e7, lon_e7, float(relative_alt),
                                                    mavlink.MAV_MISSION_TYPE_MISSION)


def change_speed_item(seq: int, speed: float, speed_type: int = 1, target=(1, 1)):
    """MAV_CMD_DO_CHANGE_SPEED (speed type 1 = ground speed)."""
    return mavlink.MAVLink_mission_item_int_message(target[0], target[1], seq, mavlink.MAV_FRAME_MISSION,
                                                    mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, float(speed_type),
                                                    float(speed), -1.0, 0.0, 0, 0, 0.0,
                                                    mavlink.MAV_MISSION_TYPE_MISSION)


def helix_mission_items(origin, radius=10.0, omega=0.1, climb_rate=0.5, duration=100.0, spacing_s=1.0,
                        start=(0.0, 0.0, 0.0, 0.0), target=(1, 1)):
    """The paper's helix as a ground station uploads it: waypoints every
    ``spacing_s`` seconds of the helix (global frame, relative altitude =
    -depth), with MAV_CMD_DO_CHANGE_SPEED to R * omega after the first."""
    waypoints, speed = helix_waypoints(radius, omega, climb_rate, duration, spacing_s=spacing_s, start=start)
    items = []
    for i, (n, e, d) in enumerate(waypoints):
        lat, lon, _ = origin.to_global_int(float(n), float(e), 0.0)
        items.append(waypoint_item(len(items), lat, lon, -float(d), target))
        if i == 0:
            items.append(change_speed_item(len(items), speed, 1, target))
    return items
