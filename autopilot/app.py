"""The autopilot program: :class:`~autopilot.core.AutopilotCore` on MAVLink sockets.

One thread, one ``select`` loop over the simulator link and the ground
station links.  Every datagram is parsed on its own (a bad one is counted
and dropped), each message goes to the core, and whatever the core answers
is sent: to the simulator first (the lockstep reply), then to every ground
station.  Between datagrams the core's wall-clock tasks run (HEARTBEAT,
failsafes, protocol timeouts, the parameter stream), and the MAVLink 2
signing's timestamps and refusal reports (uuv_core/signing.py).  Nothing
here decides anything about the vehicle.
"""
from __future__ import annotations

import select
import socket
import sys
import time
from dataclasses import dataclass

from uuv_core.config import ConfigError
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import (DatagramBatcher, DatagramReader, mavlink, udp_client, udp_server,
                                   wait_readable)
from uuv_core.signing import GCS_LINK, SIM_LINK, describe, describe_short

from . import telemetry
from .configuration import AutopilotConfig
from .core import AutopilotCore
from .storage import StateStore
from .vehicle_state import Output

#: wall s since the simulator's last datagram within which it counts as
#: stepping in lockstep (a lockstep step takes about a millisecond; an idle
#: autopilot, or one whose simulator stopped, sleeps rather than polls)
SIM_STEPPING = 0.02


@dataclass
class Link:
    """One MAVLink socket with its role."""

    name: str
    conn: object
    is_sim: bool = False
    received: int = 0
    bad: int = 0
    reader: DatagramReader | None = None
    #: MAVLink 2 signing of this link (uuv_core.signing.LinkSigning), or None
    signing: object | None = None
    #: what is sent on this link, packed and put in as few datagrams as fit
    batcher: DatagramBatcher | None = None

    def __post_init__(self):
        self.conn.first_byte = False  # no MAVLink-version auto-switching on hostile input
        if self.signing is not None:
            self.signing.install(self.conn.mav)  # what this link sends is signed
        self.reader = DatagramReader(self.conn.port, self.signing)
        self.batcher = DatagramBatcher(self.conn)


class Autopilot:
    """The program: sockets, the loop, and the core it feeds."""

    def __init__(self, config: AutopilotConfig, origin: Origin, sim_address: tuple[str, int],
                 gcs_addresses: list[tuple[str, int]], listen: list[tuple[str, int]] = (),
                 system_id: int = 1, component_id: int = 1, clock=time.monotonic, out=sys.stdout,
                 lockstep: bool = True, spin_wait: float = 0.0, signing=None, gcs_batch_wait: float = 0.0,
                 store: StateStore | None = None, pinned: frozenset[str] = frozenset()):
        #: what a fresh core is built from (at start and on MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
        self._core_args = (config, origin, clock, system_id, component_id, lockstep)
        self.store, self.pinned = store, frozenset(pinned)
        self.core = self.new_core(store.load() if store is not None else None)  # StorageError: refuse to start
        self.clock = clock
        self.out = out
        #: wall s of polling before sleeping, while a lockstep simulator is
        #: stepping (:meth:`run`); never in real time, where the next step is
        #: a wall step away
        self.spin_wait = spin_wait if lockstep else 0.0
        #: the clock when the last simulator datagram was read (None: never)
        self.sim_seen: float | None = None
        #: wall s a control step's telemetry may wait for the next steps' to
        #: share its datagrams (lockstep only: in real time a step's goes at once)
        self.gcs_batch_wait = gcs_batch_wait if lockstep else 0.0
        #: MAVLink 2 signing (uuv_core.signing.Signing) or None
        self.signing = signing

        def signed(kind: str, name: str):
            return signing.link(name, kind) if signing is not None and signing.signs(kind) else None

        self.sim_link = Link("sim", udp_client(*sim_address, system_id, component_id), is_sim=True,
                             signing=signed(SIM_LINK, "sim"))
        # UDP takes datagrams from anyone: on the simulator socket only the
        # simulator's are the simulator's (a stray HIL_SENSOR would be a step)
        self.sim_address = _resolved(sim_address)
        self.gcs_links = [Link(f"gcs {h}:{p}", udp_client(h, p, system_id, component_id),
                               signing=signed(GCS_LINK, f"gcs {h}:{p}")) for h, p in gcs_addresses]
        self.gcs_links += [Link(f"listen {h}:{p}", udp_server(h, p, system_id, component_id),
                                signing=signed(GCS_LINK, f"listen {h}:{p}")) for h, p in listen]
        self.counters = {"bad_datagrams": 0, "not_from_sim": 0}
        self.running = True

    # ------------------------------------------------------------------ I/O
    def send(self, output: Output, step: bool = False) -> None:
        """The simulator's messages first, at once (the lockstep reply), then
        the ground stations', in as few datagrams as they fit
        (:class:`~uuv_core.mavlink.link.DatagramBatcher`).  The telemetry of
        a control step (``step``) may wait up to ``gcs_batch_wait`` (wall) to
        share datagrams with the next steps' (in lockstep many steps pass per
        wall millisecond: one ground-station wake-up per full datagram, not
        one per step); anything else, e.g. a protocol answer, goes at once,
        after what waited, in order."""
        if not (output.sim or output.gcs or output.log):
            return  # most messages produce nothing to send
        now = self.clock()
        self._flush(self.sim_link, output.sim)
        for link in self.gcs_links:
            if step and output.gcs:
                self._flush(link, output.gcs, now, self.gcs_batch_wait)
            elif output.gcs:
                self._flush(link, output.gcs)
        for line in output.log:
            self.log(line)

    @staticmethod
    def _flush(link: Link, messages=(), now: float | None = None, wait: float | None = None) -> None:
        """Add ``messages`` to the link's datagrams and send them all, or
        (``wait`` given) only once the oldest has waited ``wait`` s at ``now``.

        A datagram nobody is listening for (ECONNREFUSED on loopback UDP) is
        dropped by pymavlink's ``mavudp.write``, which swallows socket errors:
        a UDP link sends on whether or not a ground station is there yet."""
        link.batcher.add(messages, now)
        since = link.batcher.since
        if wait is None or (since is not None and now - since >= wait):
            link.batcher.flush()

    def log(self, line: str) -> None:
        print(f"[autopilot] {line}", file=self.out, flush=True)

    def stopped_counters(self) -> dict:
        core = self.core
        return {"ticks": core.ticks, "commands": core.commands.count, "sent_gcs": core.outbox.sent_gcs,
                **self.counters}

    # ------------------------------------------------------------ main loop
    def run(self, duration: float | None = None) -> None:
        start = self.clock()
        sockets = {link.conn.port.fileno(): link for link in [self.sim_link, *self.gcs_links]}
        while self.running:
            now = self.clock()
            if duration is not None and now - start > duration:
                break
            ready, _, _ = select.select(list(sockets), [], [], 0.0)
            if not ready:
                # poll before sleeping only while a lockstep simulator is stepping
                stepping = self.sim_seen is not None and now - self.sim_seen < SIM_STEPPING
                ready = wait_readable(list(sockets), 0.005, self.spin_wait if stepping else 0.0)
            for fd in ready:
                self.poll(sockets[fd])
            self.wall_tasks(self.clock())

    def poll(self, link: Link, limit: int = 100) -> None:
        """Handle the datagrams waiting on ``link`` (at most ``limit``), each
        message as it is decoded: a HIL_SENSOR is answered before the frames
        after it (the truth) are decoded, and each simulator datagram's
        telemetry is built once its messages are handled."""
        for _ in range(limit):
            messages = link.reader.next_datagram()
            if messages is None:
                return
            if link.is_sim:
                self.sim_seen = self.clock()
            handled = False
            while True:
                try:
                    msg = next(messages, None)
                except Exception:  # noqa: BLE001 -- nothing bad on the wire may stop the vehicle
                    msg = mavlink.MAVLink_bad_data(bytearray(), "undecodable")
                    messages = iter(())
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    link.bad += 1
                    self.counters["bad_datagrams"] += 1
                    continue
                handled = self.handle(link, msg) or handled
            if link.is_sim and handled:
                # the datagram's step answered: its telemetry is built while the simulator steps
                try:
                    self.send(self.core.step_telemetry(), step=True)
                except Exception as exc:  # noqa: BLE001 -- telemetry must not stop the vehicle
                    self.send(self.core.outbox.drain())
                    self.log(f"telemetry failed: {exc!r}")

    def handle(self, link: Link, msg) -> bool:
        """One message from ``link`` to the core, and what it produced sent;
        False for a simulator message not from the simulator's address."""
        link.received += 1
        clients = None if link.is_sim else getattr(link.conn, "clients", None)
        if clients is not None and getattr(msg, "_hil_from", None) is not None:
            # a --listen socket answers whoever talks to it: pymavlink's
            # udpin sends to its clients, which our per-datagram reader
            # must tell it about
            clients.add(msg._hil_from)
            link.conn.clients_last_alive[msg._hil_from] = time.time()
        if link.is_sim and getattr(msg, "_hil_from", self.sim_address) != self.sim_address:
            self.counters["not_from_sim"] += 1
            return False
        try:
            if link.is_sim:
                self.send(self.core.handle_sim(msg), step=True)  # the reply, when msg is a HIL_SENSOR
            else:
                self.send(self.core.handle_gcs(msg))
                if self.core.persistence.reboot_requested:  # its ACK has gone
                    self.reboot()
        except Exception as exc:  # noqa: BLE001 -- one bad message must not stop the vehicle
            self.counters["bad_datagrams"] += 1
            self.send(self.core.outbox.drain())  # what it said before failing
            self.log(f"ignored {msg.get_type()}: {exc!r}")
        return True

    def new_core(self, stored=None) -> AutopilotCore:
        core = AutopilotCore(*self._core_args, store=self.store, stored=stored, pinned=self.pinned)
        # the lockstep reply leaves before the step's telemetry is built: the
        # simulator integrates the next step meanwhile
        core.reply_first = core.lockstep
        return core

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: a fresh core from the
        configuration and the stored state, on the same sockets (as a PX4
        reboot: the estimator converges again, the vehicle is disarmed).  A
        stored state that cannot be read keeps the running core."""
        self.core.persistence.reboot_requested = False
        try:
            core = self.new_core(self.store.load() if self.store is not None else None)
        except (ValueError, ConfigError) as exc:
            self.core.outbox.status(mavlink.MAV_SEVERITY_ERROR, "reboot failed: stored state unreadable")
            self.core.outbox.note(f"reboot failed: {exc}")
            self.send(self.core.output())
            return
        self.core = core
        self.log("rebooted: a fresh core from the configuration and the stored state")
        self.send(core.output())  # its start-up notes

    def wall_tasks(self, now: float) -> None:
        self.send(self.core.tick(now))
        for link in self.gcs_links:  # telemetry that has waited long enough for company
            self._flush(link, (), now, self.gcs_batch_wait)
        if self.signing is not None:
            self.signing_tasks(now)

    def signing_tasks(self, now: float) -> None:
        """Timestamps on the clock and reserved on disk; refused packets
        reported (STATUSTEXT to the ground stations with the link's totals
        since start, at most one report per [signing] report_interval)."""
        self.signing.tick()
        warning = self.signing.store_warning()
        out = Output()
        if warning is not None:
            out.gcs.append(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, "signing timestamp not stored"))
            out.log += ["signing timestamp not stored", warning]
        for link, counts, kinds in self.signing.report(now):
            out.gcs.append(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, describe_short(counts)))
            out.log.append(f"{link.name}: signing refused {describe(counts)} ({', '.join(kinds)})")
        self.send(out)

    def close(self) -> None:
        for link in [self.sim_link, *self.gcs_links]:
            self._flush(link)
            link.conn.close()


def _resolved(address: tuple[str, int]) -> tuple[str, int]:
    """(IP, port) as recvfrom reports a sender (a host name resolved once)."""
    host, port = address
    try:
        return socket.gethostbyname(host), int(port)
    except OSError:
        return host, int(port)


__all__ = ["Autopilot", "Link"]
