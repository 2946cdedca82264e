"""A lossy UDP link for the tests: a relay between two programs that drops,
duplicates, delays and reorders datagrams at configured rates.

``LossyRelay(listen_port, forward_to)`` binds ``127.0.0.1:listen_port`` (0 =
a free port, see :attr:`LossyRelay.port`) and forwards, in its own thread:

- client -> server: whatever arrives on the listening socket goes to
  ``forward_to`` from a second (ephemeral) socket, the relay's "outside"
  address, as a NAT would; the client is learned from the first datagram
  (and followed if its address changes, e.g. a restarted program);
- server -> client: whatever ``forward_to`` sends to that second socket goes
  back to the client from the listening socket (datagrams from any other
  address are counted as ``foreign`` and dropped).

The impairments are applied independently in each direction, per datagram,
in this order:

``drop``       probability that the datagram is not forwarded at all;
``duplicate``  probability that a second copy is sent after it (with its own
               delay draw);
``delay``      ``(low, high)`` seconds: each copy is held a uniform random time
               in that range (jitter reorders too when low < high);
``reorder``    probability that the datagram is held back until the next
               datagram of the same direction has gone out (at most
               ``REORDER_HOLD`` seconds more), so that the two swap places.

Every datagram draws the same number of random numbers from its direction's
own generator (seeded from ``seed`` and the direction), so the fate of the
n-th datagram each way depends only on the seed and n: a run is reproducible
as far as the programs send the same datagrams in the same order.

Loopback only (``forward_to`` must be a loopback address) and bounded in
time: the relay stops by itself after ``lifetime`` seconds, and :meth:`close`
(or leaving the ``with`` block) stops it, dropping whatever is still held.
:attr:`stats` counts per direction what was received, dropped, duplicated,
delayed, reordered and sent; :meth:`pause` stalls the link (everything held,
then released in order); :meth:`blackout` cuts it (everything that arrives
in the window is dropped, both ways, counted in ``dropped`` and
``blacked_out``).

``isolated=True`` runs the same loop in a child process instead of a thread
(this file run as a script, commands and counters as JSON lines on its
standard input and output).
For a lockstep link that matters: in a thread the relay shares the test
process's interpreter lock with the ground-station link's thread, which
parses thousands of telemetry messages a second; on a loaded two-core machine
the relay then missed its turn for up to 0.5 s (measured), long enough for
the simulator to declare the autopilot dead.  A child process is scheduled on
its own.
"""
from __future__ import annotations

import heapq
import ipaddress
import json
import os
import random
import select
import socket
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass

__all__ = ["LossyRelay", "DirectionStats", "REORDER_HOLD", "TO_SERVER", "TO_CLIENT"]

#: longest extra time (s) a datagram picked for reordering waits for a successor
REORDER_HOLD = 0.05
#: receive buffer asked for on both sockets (telemetry bursts at lockstep speed)
_BUFFER = 4 * 1024 * 1024
#: longest wait of the loop (s): how quickly a stop request or the lifetime is seen
_MAX_WAIT = 0.05
TO_SERVER, TO_CLIENT = "to_server", "to_client"


@dataclass
class DirectionStats:
    received: int = 0  #: datagrams that entered the relay in this direction
    dropped: int = 0  #: not forwarded
    duplicated: int = 0  #: sent twice
    delayed: int = 0  #: copies held a non-zero (drawn) time
    reordered: int = 0  #: held back and overtaken by the next datagram
    sent: int = 0  #: copies that left the relay
    foreign: int = 0  #: datagrams from an unexpected address (not forwarded)
    blacked_out: int = 0  #: dropped because they arrived during a blackout (also in ``dropped``)

    def as_dict(self) -> dict:
        return asdict(self)


def _check_rate(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
    return value


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Direction:
    """The impairments of one direction: its generator, the datagram held back, counters."""

    def __init__(self, name: str, seed, drop: float, duplicate: float, delay: tuple[float, float],
                 reorder: float):
        self.name = name
        self.rng = random.Random(f"{seed}/{name}")
        self.drop, self.duplicate, self.reorder = drop, duplicate, reorder
        self.delay = delay
        self.stats = DirectionStats()
        self.held: tuple[float, bytes] | None = None  # (deadline, datagram) waiting to be overtaken

    def fates(self) -> tuple[bool, bool, bool, float, float]:
        """(dropped, duplicated, reordered, delay of the copy, delay of the duplicate):
        five draws whatever the outcome, so that the n-th datagram's fate depends on n only."""
        r_drop, r_dup, r_reorder = self.rng.random(), self.rng.random(), self.rng.random()
        low, high = self.delay
        d1, d2 = self.rng.uniform(low, high), self.rng.uniform(low, high)
        return r_drop < self.drop, r_dup < self.duplicate, r_reorder < self.reorder, d1, d2


class _Core:
    """The sockets and the loop (in a thread, or in the child process)."""

    def __init__(self, listen_port: int, forward_to: tuple[str, int], rates: dict, seed, lifetime: float):
        self.forward_to = forward_to
        self.dirs = {TO_SERVER: _Direction(TO_SERVER, seed, **rates), TO_CLIENT: _Direction(TO_CLIENT, seed, **rates)}
        self.inside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the client talks to this one
        self.outside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # this one talks to the server
        try:
            for sock in (self.inside, self.outside):
                for option in (socket.SO_RCVBUF, socket.SO_SNDBUF):
                    try:
                        sock.setsockopt(socket.SOL_SOCKET, option, _BUFFER)
                    except OSError:
                        pass
                sock.setblocking(False)
            self.inside.bind(("127.0.0.1", int(listen_port)))
            self.outside.bind(("127.0.0.1", 0))
        except OSError:
            self.close()
            raise
        self.port: int = self.inside.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.send_errors = 0
        self.longest_gap = 0.0  # the longest time (s) between two turns of the loop
        self.paused_until = 0.0
        self.blackout_until = 0.0
        self.blackouts: list[tuple[float, float]] = []  # (start, end) monotonic, as ordered
        self.end = time.monotonic() + lifetime
        self._queue: list = []  # heap of (due, order, direction, datagram)
        self._order = 0

    def close(self) -> None:
        for sock in (self.inside, self.outside):
            sock.close()

    def report(self) -> dict:
        return {"stats": {name: d.stats.as_dict() for name, d in self.dirs.items()}, "client": self.client,
                "send_errors": self.send_errors, "longest_gap": self.longest_gap, "blackouts": self.blackouts}

    def start_blackout(self, seconds: float) -> None:
        now = time.monotonic()
        self.blackout_until = now + float(seconds)
        self.blackouts.append((now, self.blackout_until))

    def run(self, stopped, control=None, on_control=None) -> None:
        """Loop until ``stopped()`` or the lifetime; ``control``: one more readable
        object (the child's pipe) handed to ``on_control`` when readable."""
        watched = [self.inside, self.outside] + ([control] if control is not None else [])
        last = time.monotonic()
        while not stopped():
            now = time.monotonic()
            self.longest_gap = max(self.longest_gap, now - last)
            last = now
            if now >= self.end:
                break
            wait = min(_MAX_WAIT, self.end - now)
            due = self._next_due()
            if due is not None:
                wait = max(0.0, min(wait, due - now))
            try:
                ready, _, _ = select.select(watched, [], [], wait)
            except (OSError, ValueError):
                break
            for item in ready:
                if item is control:
                    if not on_control():
                        return
                else:
                    self._drain(item)
            self._flush(time.monotonic())

    def _next_due(self) -> float | None:
        candidates = [d.held[0] for d in self.dirs.values() if d.held is not None]
        if self._queue:
            candidates.append(self._queue[0][0])
        return min(candidates) if candidates else None

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(256):  # bounded: the other socket and the queue get their turn
            try:
                data, source = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the next call
                continue
            if sock is self.inside:
                self.client = source
                self._arrive(self.dirs[TO_SERVER], data)
            elif source == self.forward_to:
                self._arrive(self.dirs[TO_CLIENT], data)
            else:
                self.dirs[TO_CLIENT].stats.foreign += 1

    def _arrive(self, d: _Direction, data: bytes) -> None:
        now = time.monotonic()
        d.stats.received += 1
        dropped, duplicated, reordered, delay1, delay2 = d.fates()  # drawn anyway: fates stay per-n
        if now < self.blackout_until:
            d.stats.dropped += 1
            d.stats.blacked_out += 1
            return
        if dropped:
            d.stats.dropped += 1
            return
        previous, d.held = d.held, None
        if reordered and previous is None:
            d.held = (now + delay1 + REORDER_HOLD, data)  # goes out after the next one
        else:
            self._schedule(d, data, now + delay1, delay1)
        if previous is not None:  # this datagram overtakes the one held back
            d.stats.reordered += 1
            self._schedule(d, previous[1], now + delay1 + 1e-6, delay1)
        if duplicated:
            d.stats.duplicated += 1
            self._schedule(d, data, now + max(delay1, delay2) + 2e-6, delay2)

    def _schedule(self, d: _Direction, data: bytes, due: float, delay: float) -> None:
        if delay > 0.0:
            d.stats.delayed += 1
        self._order += 1
        heapq.heappush(self._queue, (max(due, self.paused_until), self._order, d.name, data))

    def _flush(self, now: float) -> None:
        for d in self.dirs.values():
            if d.held is not None and now >= d.held[0]:  # nothing overtook it in time: send it anyway
                held, d.held = d.held, None
                self._schedule(d, held[1], now, 0.0)
        while self._queue and self._queue[0][0] <= now:
            _, _, name, data = heapq.heappop(self._queue)
            if name == TO_SERVER:
                sock, target = self.outside, self.forward_to
            else:
                sock, target = self.inside, self.client
            if target is None:
                continue
            try:
                sock.sendto(data, target)
                self.dirs[name].stats.sent += 1
            except OSError:  # the peer is not listening (yet): UDP
                self.send_errors += 1


def _serve(config: dict) -> None:
    """The child process of an isolated relay: the loop; commands (JSON lines)
    on stdin, answers on stdout; stdin closed = stop."""
    def say(obj) -> None:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    try:
        core = _Core(config["listen_port"], tuple(config["forward_to"]), config["rates"], config["seed"],
                     config["lifetime"])
    except Exception as exc:  # noqa: BLE001 -- reported to the parent
        say({"error": f"{type(exc).__name__}: {exc}"})
        return
    say({"port": core.port})
    control = sys.stdin.fileno()
    pending = b""

    def on_control() -> bool:
        nonlocal pending
        chunk = os.read(control, 4096)
        if not chunk:  # the parent is gone
            return False
        pending += chunk
        while b"\n" in pending:
            line, pending = pending.split(b"\n", 1)
            command = json.loads(line)
            if command["cmd"] == "pause":
                core.paused_until = time.monotonic() + float(command["seconds"])
            elif command["cmd"] == "blackout":
                core.start_blackout(command["seconds"])
            elif command["cmd"] == "report":
                say(core.report())
            elif command["cmd"] == "stop":
                say(core.report())
                return False
        return True

    try:
        core.run(lambda: False, control, on_control)
    finally:
        core.close()


class LossyRelay:
    """A UDP relay with impairments between one client and one server (see the module docstring)."""

    def __init__(self, listen_port: int, forward_to: tuple[str, int], drop: float = 0.0, duplicate: float = 0.0,
                 delay: tuple[float, float] = (0.0, 0.0), reorder: float = 0.0, seed=0,
                 lifetime: float = 600.0, isolated: bool = False, name: str = "lossy-relay"):
        host, port = forward_to
        if not _loopback(host):
            raise ValueError(f"the relay forwards on loopback only, not to {host!r}")
        low, high = float(delay[0]), float(delay[1])
        if not 0.0 <= low <= high <= 10.0:
            raise ValueError(f"delay must be (low, high) with 0 <= low <= high <= 10 s, got {delay}")
        if not lifetime > 0:
            raise ValueError("lifetime must be > 0 s")
        self.rates = dict(drop=_check_rate("drop", drop), duplicate=_check_rate("duplicate", duplicate),
                          delay=(low, high), reorder=_check_rate("reorder", reorder))
        self.forward_to = ("127.0.0.1" if host == "localhost" else host, int(port))
        self.seed = seed
        self.lifetime = float(lifetime)
        self.isolated = bool(isolated)
        self._closed = False
        self._final: dict | None = None
        self._lock = threading.Lock()
        if self.isolated:
            config = dict(listen_port=int(listen_port), forward_to=list(self.forward_to), rates=self.rates,
                          seed=seed, lifetime=self.lifetime)
            self._process = subprocess.Popen([sys.executable, os.path.abspath(__file__), json.dumps(config)],
                                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
            first = self._answer(30.0)
            if first is None or "port" not in first:
                self._process.kill()
                self._process.wait(5.0)
                raise OSError(f"the relay process did not start: {first}")
            self.port: int = first["port"]
        else:
            self._core = _Core(listen_port, self.forward_to, self.rates, seed, self.lifetime)
            self.port = self._core.port
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._core.run, args=(self._stop.is_set,),
                                            name=f"{name}:{self.port}", daemon=True)
            self._thread.start()

    # -- public ---------------------------------------------------------------
    @property
    def address(self) -> str:
        """'127.0.0.1:PORT': what to give a program instead of the server's address."""
        return f"127.0.0.1:{self.port}"

    @property
    def running(self) -> bool:
        return self._process.poll() is None if self.isolated else self._thread.is_alive()

    def _command(self, command: dict, answer: bool) -> dict | None:
        """Send one command to the relay process (and wait for its answer)."""
        with self._lock:
            try:
                self._process.stdin.write(json.dumps(command) + "\n")
                self._process.stdin.flush()
            except (OSError, ValueError):
                return None
            return self._answer(5.0) if answer else None

    def _answer(self, timeout: float) -> dict | None:
        out = self._process.stdout
        if not select.select([out], [], [], timeout)[0]:
            return None
        line = out.readline()
        return json.loads(line) if line else None

    def report(self) -> dict:
        """{"stats": {direction: counters}, "client", "send_errors", "longest_gap"}."""
        if self._final is not None:
            return self._final
        if not self.isolated:
            return self._core.report()
        answer = None if self._closed else self._command({"cmd": "report"}, answer=True)
        if answer is None:
            raise RuntimeError("the relay process ended without its counters")
        return answer

    @property
    def stats(self) -> dict[str, DirectionStats]:
        """Counters per direction: ``stats["to_server"]``, ``stats["to_client"]``."""
        return {name: DirectionStats(**values) for name, values in self.report()["stats"].items()}

    @property
    def longest_gap(self) -> float:
        """The longest time (s) between two turns of the relay's loop: how long it ever stalled."""
        return self.report()["longest_gap"]

    def summary(self) -> str:
        parts = []
        for name, s in self.stats.items():
            parts.append(f"{name}: {s.received} in, {s.dropped} dropped, {s.duplicated} duplicated, "
                         f"{s.delayed} delayed, {s.reordered} reordered, {s.sent} out")
        return "; ".join(parts)

    def pause(self, seconds: float) -> None:
        """Hold every datagram (both ways) for the next ``seconds``, then let
        them all go in their order: a stalled link, not a lossy one."""
        if self.isolated:
            self._command({"cmd": "pause", "seconds": float(seconds)}, answer=False)
        else:
            self._core.paused_until = time.monotonic() + float(seconds)

    def blackout(self, seconds: float) -> None:
        """Cut the link (both ways) for the next ``seconds``: every datagram
        that arrives meanwhile is dropped; what is already in flight (held
        for its delay) still goes out.  A dead link, not a stalled one."""
        if self.isolated:
            self._command({"cmd": "blackout", "seconds": float(seconds)}, answer=False)
        else:
            self._core.start_blackout(seconds)

    def close(self) -> None:
        """Stop the relay (what it still holds is dropped); the counters stay readable."""
        if self._closed:
            return
        self._closed = True
        if self.isolated:
            self._final = self._command({"cmd": "stop"}, answer=True)
            try:
                self._process.stdin.close()
            except OSError:
                pass
            try:
                self._process.wait(5.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(5.0)
            self._process.stdout.close()
        else:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._final = self._core.report()
            self._core.close()

    def __enter__(self) -> "LossyRelay":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


if __name__ == "__main__":  # the child process of LossyRelay(isolated=True)
    _serve(json.loads(sys.argv[1]))
