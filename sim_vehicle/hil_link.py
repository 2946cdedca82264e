"""The simulator's socket on the HIL link (docs/hil_protocol.md).

:class:`UdpLink` binds host:port (loopback by default; a port already taken
is an error, not a silent second bind), sends to the current peer only (and,
while a new peer heard only by HEARTBEAT has not answered, to the last peer
that did: :class:`sim_vehicle.hil.HilSimulator` decides who), batches a
step's messages into one datagram, and parses each datagram on its own; with
MAVLink 2 signing on, an unsigned or badly signed message is refused and
counted.
"""
from __future__ import annotations

import socket
import time
from typing import Callable

from uuv_core.mavlink.link import DatagramReader, mavlink, receive, udp_server, wait_readable
from uuv_core.signing import SIM_LINK, describe

__all__ = ["UdpLink", "MAX_WAIT", "follow_peer"]

#: the longest wait of the simulator's loop (s), so that a stop request is seen promptly
MAX_WAIT = 0.2


class UdpLink:
    """The simulator's socket: bound to host:port (loopback by default), sends
    to the current peer only, parses each datagram on its own."""

    def __init__(self, host: str, port: int, system: int, component: int, spin_wait: float = 0.0,
                 signing=None, say: Callable[[str], None] | None = None):
        self.host, self.port = host, port
        self.spin_wait = spin_wait
        # pymavlink's udpin sets SO_REUSEADDR, with which Linux lets a second
        # simulator bind the same port silently: probe without it first
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind((host, port))  # OSError (EADDRINUSE) if the port is taken
        self._conn = udp_server(host, port, system, component)
        self._conn.first_byte = False  # no protocol auto-switching on hostile input
        self.sock: socket.socket = self._conn.port
        self.mav = mavlink.MAVLink(self, srcSystem=system, srcComponent=component)
        #: MAVLink 2 signing (uuv_core.signing.Signing) or None; when on, an
        #: unsigned or badly signed actuator command is refused and counted
        self.signing = signing
        self._say = say or (lambda line: print(line, flush=True))
        self.link_signing = signing.link("autopilot", SIM_LINK) if signing is not None else None
        if self.link_signing is not None:
            self.link_signing.install(self.mav)
        self._reader = DatagramReader(self.sock, self.link_signing)
        self.peer: tuple | None = None
        #: the last peer that answered, still sent to while a new peer (heard
        #: by HEARTBEAT only) has not answered yet
        self.fallback: tuple | None = None
        self.send_errors = 0
        self._pending: list[bytes] | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    # pymavlink's file interface (MAVLink.send -> write)
    def write(self, buf: bytes) -> None:
        if self._pending is not None:
            self._pending.append(buf)
            return
        for peer in (self.peer, self.fallback if self.fallback != self.peer else None):
            if peer is None:
                continue
            try:
                self.sock.sendto(buf, peer)
            except OSError:
                self.send_errors += 1

    def send(self, msg) -> None:
        self.mav.send(msg)

    def send_many(self, messages) -> None:
        """One step's messages in one datagram (MAVLink over UDP allows
        several packets per datagram): one wake-up of the autopilot per
        step instead of one per message."""
        self._pending = []
        try:
            for msg in messages:
                self.mav.send(msg)
        finally:
            frames, self._pending = self._pending, None
        if frames:
            self.write(b"".join(frames))

    def receive(self) -> tuple[list, int]:
        """(messages with ``_hil_from``, bad datagram count), never raising."""
        if self.signing is not None:
            self._signing_tasks()
        return receive(self._reader)

    def _signing_tasks(self) -> None:
        self.signing.tick()
        warning = self.signing.store_warning()
        if warning is not None:
            self._say(warning)
        for link, counts, kinds in self.signing.report(time.monotonic()):
            self._say(f"signing refused: {describe(counts)} ({', '.join(kinds)})")

    def wait(self, timeout: float, poll_first: bool = True) -> None:
        """Block until a datagram is readable or ``timeout`` (s) has passed;
        with ``poll_first``, poll for ``spin_wait`` s before sleeping."""
        try:
            wait_readable([self.sock], timeout, self.spin_wait if poll_first else 0.0)
        except (OSError, ValueError):
            time.sleep(max(0.0, min(timeout, MAX_WAIT)))

    def close(self) -> None:
        self._conn.close()



def follow_peer(link, address, answered: bool = True):
    """Send to ``address`` from now on; the previous peer if there was
    another one.  A peer heard only by HEARTBEAT (``answered`` False) may be
    anyone on the network: until it (or the previous peer) answers a step,
    the previous peer keeps getting the steps too (``link.fallback``), so a
    stray HEARTBEAT cannot cut a live autopilot off.  ``link``: a
    :class:`UdpLink`, or anything with ``peer`` (and ``fallback``)."""
    if address is None:
        return None
    if answered:
        link.fallback = None
    elif link.peer is not None and address != link.peer and getattr(link, "fallback", None) is None:
        link.fallback = link.peer
    if address == link.peer:
        return None
    previous, link.peer = link.peer, address
    return previous
