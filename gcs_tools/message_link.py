"""The ground station's MAVLink connection to one vehicle (pymavlink on the wire).

A background thread receives everything (and hands every message to an
optional ``on_message`` callback, e.g. the MCAP logger) and sends the
ground station's HEARTBEAT at 1 Hz; :meth:`MessageLink.wait` and its kin
wait on what it received, and ``drain_*`` drop from the inbox what earlier
exchanges left there (late or duplicated datagrams), so that a stale answer
is never taken for a new one.  The protocols' client ends on top of it are
:mod:`gcs_tools.vehicle_link` (commands), :mod:`gcs_tools.param_client` and
:mod:`gcs_tools.mission_client`.
"""
from __future__ import annotations

import select
import socket
import threading
import time
from collections import deque
from typing import Callable

from uuv_core.mavlink.link import DatagramReader, bind_to_route, mavlink, mavutil, receive
from uuv_core.mavlink.protocol import GCS_COMPONENT_ID, GCS_SYSTEM_ID

__all__ = ["LinkError", "MessageLink", "PEER_TIMEOUT", "RECEIVE_BUFFER"]

#: bytes of socket receive buffer asked for (the kernel may cap it)
RECEIVE_BUFFER = 8 * 1024 * 1024
#: wall s after which a silent peer of a listening (udpin) link is forgotten:
#: pymavlink sends to every peer it has heard, and on Linux a send to a dead
#: one (a restarted autopilot's old port) makes the next send fail with
#: ECONNREFUSED, which would starve the live peer; the vehicle's 1 Hz
#: HEARTBEAT keeps a live one well inside this
PEER_TIMEOUT = 3.0


class LinkError(RuntimeError):
    """A protocol exchange failed (timeout, refusal); the message says which."""


class MessageLink:
    """One vehicle's messages: sent (``send``), received into an inbox and
    waited for (``wait``, ``wait_type``), dropped (``drain_*``)."""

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

    def drain_type(self, kind: str) -> None:
        self.drain_where(lambda m: m.get_type() == kind)

    def drain_where(self, predicate: Callable) -> None:
        """Drop the messages satisfying predicate from the inbox."""
        with self._cond:
            keep = [m for m in self._inbox if not predicate(m)]
            self._inbox.clear()
            self._inbox.extend(keep)
