"""The simulator's end of the HIL link (docs/hil_protocol.md is the contract).

One step k (period ``dt``, simulation time t_k = k dt, ``time_usec`` =
round(t_k 1e6)) is one datagram: first the sensors, stamped t_k:
VISION_POSITION_ESTIMATE (when the acoustic fix fires), ODOMETRY (when the
DVL fires) and HIL_SENSOR (every step, the last of them: the tick); then the
truth of step k-1, stamped t_{k-1}: WIND_COV (the true ocean current, when
there is one) and HIL_STATE_QUATERNION.  The truth is a step late, and after
the tick, because the autopilot needs none to answer: the simulator builds
step k's truth while the autopilot computes its reply, and sends it with
step k+1 (the last step's alone, when ``--duration`` ends the run).  The
sensors describe the state *at* t_k; the
autopilot's reply for it (HIL_ACTUATOR_CONTROLS echoing ``time_usec``, or a
SERVO_OUTPUT_RAW whose uint32 ``time_usec`` is t_k's low 32 bits) is the
thrust held over [t_k, t_k + dt).

Modes (:class:`Mode`):

``WAITING``    no packet from an autopilot yet: nothing steps.
``LOCKSTEP``   step k is sent; the simulator waits for its reply, resends the
               batch unchanged every ``resend_timeout`` of wall time, and after
               ``autopilot_timeout`` without a reply switches to
``FREEWHEEL``  zero thrust, one step per ``dt`` of wall time, sensors still
               sent; a reply for the current step (or for one of the steps
               sent in the last ``autopilot_timeout``, see below) returns to
               lockstep.
``REALTIME``   (``--realtime``) one step every ``dt / speed`` of wall time with
               the most recent command; a command older than
               ``autopilot_timeout`` counts as zero thrust.

Lockstep may be paced (``--max-speed X``, PX4's speed factor with lockstep):
the reply for step k is held until t_{k+1} / X of wall time has passed since
the pace started (at contact, at a resume after a freewheel, and at every
reply that came later than its due time), so the flight is the same, step
for step, and a ground station watching it sees at most X times the
real-time message rates.  A paced simulator whose autopilot is late does not
hurry to catch up: the pace starts again from the late step.

Choices the contract leaves open, made here:

- A reply that arrives during FREEWHEEL for a step sent in the last
  ``autopilot_timeout`` (rather than for the current one) also ends the
  freewheel: an autopilot slower than ``dt`` per step would otherwise never
  catch the current step of a simulator that advances every ``dt``.  Its
  (old) controls are not applied; the simulator waits, in lockstep, for the
  current step's reply.
- RC_CHANNELS_OVERRIDE carries no time, so it cannot be a lockstep reply: it
  drives the thrusters in real-time mode only and is ignored (said once) in
  lockstep.  It is taken when ``target_system`` is 0 or ours, whatever the
  target component (tools address the vehicle, not our component).
  SERVO_OUTPUT_RAW is taken from ``port`` 0 (servos 1-8) only.
- The peer (where batches go) is the sender of the last *accepted* message:
  a HEARTBEAT that is not a ground station's, a lockstep reply for the
  current step, or a command in real-time mode.  Garbage, stale replies and
  messages from our own identity never move it.  A valid HEARTBEAT does (it
  is how a restarted autopilot is found again), but anyone can send one: until
  a peer heard only by HEARTBEAT answers a step, the last peer that answered
  keeps getting every batch too, and whichever answers first is the peer.  A
  stray HEARTBEAT therefore cannot cut a live autopilot off.
- Each UDP datagram is parsed on its own (MAVLink never splits a frame across
  datagrams): an incomplete frame at the end of one datagram is dropped
  instead of swallowing the next datagrams, as a stream parser would.  A
  datagram with anything unparsable in it counts once as bad.
- HIL_SENSOR fields whose sensor did not fire hold their last value and have
  no ``fields_updated`` bit; the gyro's x and y (exactly zero: roll and pitch
  are fixed) are flagged with z.  ``pressure_alt`` = origin altitude - measured
  depth, ``diff_pressure`` = ``temperature`` = 0, none of them flagged.
- Freewheel steps are marked on the wire: the HIL_SENSOR of a step the
  simulator produced without the autopilot -- integrated at zero thrust
  because no reply came (FREEWHEEL), or in real time because the latest
  command was older than ``autopilot_timeout`` -- carries
  ``HIL_SENSOR_UPDATED_RESET`` (bit 31) in ``fields_updated``
  (:data:`FREEWHEEL`; docs/hil_protocol.md says why that bit).  The
  autopilot cannot tell such steps from lockstep ones otherwise: a stalled
  autopilot reads the queued freewheel batches from its socket one ``dt``
  apart, exactly like lockstep steps.  A resent batch is the same bytes, flag
  included.
- HIL_STATE_QUATERNION ``xacc..zacc`` = true specific force (mG),
  ``ind_airspeed`` = ``true_airspeed`` = speed through the water |[u_r, v_r,
  w_r]| (cm/s; = |[u, v, w]| in still water).  Integer fields are clipped to
  their ranges.
- The ocean current is truth too: when the simulator has one, each truth
  is a WIND_COV right before the HIL_STATE_QUATERNION, with the water's
  velocity in NED (``wind_x``, ``wind_y``, ``wind_z``, m/s, the direction it
  flows to), ``wind_alt`` = the vehicle's altitude (m), ``var_horiz`` =
  ``var_vert`` = NaN (no estimate of variability) and ``horiz_accuracy`` =
  ``vert_accuracy`` = 0 (exact).  In still water there is no WIND_COV.
"""
from __future__ import annotations

import collections
import enum
import math
import socket
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from uuv_core.geodesy import Origin
from uuv_core.mavlink.hil import (ABS_PRESSURE, ACCEL_BITS, FREEWHEEL, GYRO_BITS, MAG_BITS, NUM_THRUSTERS, PWM_HALF_RANGE,
                                  PWM_NEUTRAL, PWM_UNUSED)
from uuv_core.mavlink.link import DatagramReader, mavlink, receive, udp_server, wait_readable
from uuv_core.signing import SIM_LINK, describe
from uuv_core.thrusters import saturate
from uuv_core.underwater import GRAVITY, depth_to_pressure_hpa, heading_to_mag

NAN = float("nan")
#: a real-time or freewheel schedule that is this late (wall s) restarts from
#: now instead of stepping in a burst to catch up
MAX_LAG = 0.25
#: the longest wait of the loop (s), so that a stop request is seen promptly
MAX_WAIT = 0.2
_STANDARD_G = 9.80665


class Mode(enum.Enum):
    WAITING = "waiting"
    LOCKSTEP = "lockstep"
    FREEWHEEL = "freewheel"
    REALTIME = "realtime"


@dataclass
class Counters:
    steps: int = 0  #: simulation steps integrated
    replies: int = 0  #: lockstep replies taken (or, in real time, commands taken)
    resends: int = 0  #: step batches sent again
    stale: int = 0  #: replies for another step (ignored)
    bad: int = 0  #: datagrams that did not parse
    errors: int = 0  #: messages whose handling raised (ignored)
    ignored: int = 0  #: valid messages of no concern to the simulator
    freewheels: int = 0  #: episodes of autopilot silence (zero thrust)
    freewheel_steps: int = 0  #: steps integrated at zero thrust for that silence (marked on the wire)

    def line(self) -> str:
        return (f"steps {self.steps}, replies {self.replies}, resends {self.resends}, "
                f"stale {self.stale}, bad {self.bad}, errors {self.errors}, "
                f"ignored {self.ignored}, freewheels {self.freewheels}, "
                f"freewheel_steps {self.freewheel_steps}")


class StepTiming:
    """Per-step compute time of the simulator (physics, sensors, encoding,
    sending) and the wall period between steps, for the benchmarks; bounded
    memory (the last ``keep`` steps)."""

    def __init__(self, keep: int = 20_000):
        self.compute = collections.deque(maxlen=keep)
        self.period = collections.deque(maxlen=keep)
        self._last_start: float | None = None

    def step(self, start: float, end: float) -> None:
        self.compute.append(end - start)
        if self._last_start is not None:
            self.period.append(start - self._last_start)
        self._last_start = start

    @staticmethod
    def _stats(values) -> str:
        if not values:
            return "n/a"
        data = np.asarray(values) * 1e6
        return f"p50 {np.percentile(data, 50):.0f} us, p99 {np.percentile(data, 99):.0f} us"

    def line(self) -> str:
        return f"compute per step {self._stats(self.compute)}; step period {self._stats(self.period)}"


@dataclass(frozen=True)
class Command:
    """A thruster command from the wire, already saturated (finite, |T| <= 1)."""

    source: str  #: "hil", "servo" or "rc"
    T_bar: np.ndarray
    time_usec: int | None  #: the step it answers (None for RC_CHANNELS_OVERRIDE)


def pwm_to_thrust(values) -> np.ndarray:
    """ArduSub-style PWM (us) to T_bar; 0 and 65535 (unused) -> 0."""
    out = np.zeros(NUM_THRUSTERS)
    for i, raw in enumerate(list(values)[:NUM_THRUSTERS]):
        pwm = int(raw)
        if pwm in PWM_UNUSED:
            continue
        out[i] = (pwm - PWM_NEUTRAL) / PWM_HALF_RANGE
    return saturate(out)


# -- the socket ---------------------------------------------------------------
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


def _format_address(address) -> str:
    try:
        return f"{address[0]}:{address[1]}"
    except Exception:  # noqa: BLE001
        return str(address)


def _clip_int(value: float, low: int, high: int) -> int:
    if not math.isfinite(value):
        return 0
    return int(min(max(round(value), low), high))


# -- the simulator ------------------------------------------------------------
class HilSimulator:
    """The Falcon simulator on the HIL link.

    ``config`` is a :class:`sim_vehicle.configuration.SimConfig` with a
    ``[hil]`` table; ``link`` a :class:`UdpLink` (or anything with ``send``,
    ``receive``, ``wait``, ``peer``, ``address`` and ``mav``).  :meth:`run`
    loops :meth:`poll_once` until :meth:`stop` or the duration is reached.
    """

    def __init__(self, config, link, *, clock: Callable[[], float] = time.monotonic,
                 realtime: bool = False, speed: float = 1.0, max_speed: float | None = None,
                 noise: bool | None = None, seed: int | None = None, initial_pose=None, duration: float | None = None,
                 quiet: bool = False, status_period: float = 10.0,
                 say: Callable[[str], None] | None = None):
        if config.hil is None:
            raise ValueError("the simulator config has no [hil] table")
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"speed must be a positive number, got {speed}")
        if max_speed is not None and not (math.isfinite(max_speed) and max_speed > 0.0):
            raise ValueError(f"max_speed must be a positive number, got {max_speed}")
        if max_speed is not None and realtime:
            raise ValueError("max_speed paces lockstep; real time is paced by speed")
        if duration is not None and not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        self.settings = config.hil
        self.origin: Origin = config.load_origin()
        self.vehicle = config.build_vehicle(None if initial_pose is None else np.asarray(initial_pose, float))
        self.sensors = config.build_sensors(noise=noise, seed=seed)
        self.link = link
        self.clock = clock
        self.realtime = bool(realtime)
        self.speed = float(speed)
        #: paced lockstep: at most this many times real time (None: as fast as the autopilot)
        self.max_speed = None if max_speed is None else float(max_speed)
        self.duration = duration
        self.quiet = quiet
        self.status_period = status_period
        self._say = say or (lambda line: print(line, flush=True))
        self.system_id = self.settings.system_id
        self.component_id = self.settings.component_id
        self.dt = self.settings.dt
        self.counters = Counters()
        self.mode = Mode.WAITING
        self.k = 0
        self.finished = False
        self._stop = False
        self._batch: list = []
        #: the truth of the last step sent, which goes with the next step's sensors
        self._truth: list = []
        self._said_waiting = False
        self._said_rc_ignored = False
        self._logged_errors: set = set()
        # the sensors' last readings, held in HIL_SENSOR between their samples
        self._held = {"accel": np.array([0.0, 0.0, -GRAVITY]), "yaw_rate": np.zeros(1),
                      "heading": np.zeros(1), "depth": np.zeros(1)}
        self._have_heading = False
        now = self.clock()
        self._sent_first = self._sent_last = now  # wall time the current batch was (re)sent
        self._last_alive = now  # last reply (or contact / resume)
        self._due = now  # next freewheel / real-time step
        self.timing = StepTiming()
        self._recent: collections.deque = collections.deque()  # (time_usec, wall) sent in freewheel
        self._latest: tuple[np.ndarray, float] | None = None  # real time: (T_bar, wall)
        self._silent = False  # real time: the latest command is stale
        self._held_reply: np.ndarray | None = None  # paced lockstep: the current step's T_bar, until due
        self._pace = (now, 0.0)  # paced lockstep: (wall, simulation time) the pace counts from
        self._status_wall = now
        self._status_t = 0.0
        self.started_wall: float | None = None

    # -- time ---------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulation time of the current step (s)."""
        return self.k * self.dt

    @property
    def time_usec(self) -> int:
        return int(round(self.k * self.dt * 1e6))

    # -- control of the loop -------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    @property
    def stopped(self) -> bool:
        return self._stop or self.finished

    def run(self) -> Counters:
        while not self.stopped:
            self.poll_once()
        return self.counters

    def poll_once(self, max_wait: float = MAX_WAIT) -> None:
        """Wait (at most ``max_wait``) for input or the next deadline, handle
        what arrived, then do whatever is due (step, resend, freewheel)."""
        if self.mode is Mode.WAITING and not self._said_waiting:
            self._said_waiting = True
            self._say(f"waiting for an autopilot on {self.link.address}")
        now = self.clock()
        deadline = self._next_deadline()
        wait = max_wait if deadline is None else min(max_wait, deadline - now)
        if wait > 0.0:
            # polling pays only while a lockstep reply is awaited; in real
            # time the next step is a wall step away
            self.link.wait(wait, poll_first=not self.realtime)
        self.handle_input()
        if not self.stopped:
            self.do_due_work()
        self._maybe_status()

    def _next_deadline(self) -> float | None:
        if self.mode is Mode.LOCKSTEP and self._held_reply is not None:
            return self._due
        if self.mode is Mode.LOCKSTEP:
            return min(self._sent_last + self.settings.resend_timeout,
                       self._last_alive + self.settings.autopilot_timeout)
        if self.mode in (Mode.FREEWHEEL, Mode.REALTIME):
            return self._due
        return None

    # -- input ---------------------------------------------------------------
    def handle_input(self) -> None:
        messages, bad = self.link.receive()
        self.counters.bad += bad
        for msg in messages:
            if self.finished:
                return
            try:
                action = self._interpret(msg)
            except Exception as exc:  # noqa: BLE001 -- untrusted input never stops the simulator
                self._count_error(msg, exc)
                continue
            if action is None:
                continue
            self._act(action, getattr(msg, "_hil_from", None))

    def _count_error(self, msg, exc: Exception) -> None:
        self.counters.errors += 1
        try:
            kind = msg.get_type()
        except Exception:  # noqa: BLE001
            kind = "?"
        key = (kind, type(exc).__name__)
        if key not in self._logged_errors:
            self._logged_errors.add(key)
            self._say(f"ignoring a {kind} message that could not be handled "
                      f"({type(exc).__name__}: {exc}); further such errors are only counted")

    def _interpret(self, msg):
        """What a message means: None (ignored), "contact" or a Command."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (self.system_id, self.component_id):
            self.counters.ignored += 1  # our own identity: an echo or an impostor
            return None
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            controls = np.zeros(NUM_THRUSTERS)
            given = [float(c) for c in list(msg.controls)[:NUM_THRUSTERS]]
            controls[:len(given)] = given
            armed = bool(int(msg.mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            T_bar = saturate(controls) if armed else np.zeros(NUM_THRUSTERS)
            return Command("hil", T_bar, int(msg.time_usec))
        if kind == "SERVO_OUTPUT_RAW":
            if int(msg.port) != 0:
                self.counters.ignored += 1
                return None
            T_bar = pwm_to_thrust([msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw,
                                   msg.servo5_raw])
            return Command("servo", T_bar, int(msg.time_usec))
        if kind == "RC_CHANNELS_OVERRIDE":
            if int(msg.target_system) not in (0, self.system_id):
                self.counters.ignored += 1
                return None
            T_bar = pwm_to_thrust([msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw,
                                   msg.chan5_raw])
            return Command("rc", T_bar, None)
        if kind == "HEARTBEAT":
            if int(msg.type) == mavlink.MAV_TYPE_GCS:
                self.counters.ignored += 1
                return None
            return "contact"
        self.counters.ignored += 1
        return None

    def _accept_peer(self, address, answered: bool = True) -> None:
        """Send to ``address`` from now on.  A peer heard only by HEARTBEAT
        (``answered`` False) may be anyone on the network: until it (or the
        previous peer) answers a step, the previous peer keeps getting the
        steps too, so a stray HEARTBEAT cannot cut a live autopilot off."""
        if address is None:
            return
        link = self.link
        if answered:
            link.fallback = None
        elif link.peer is not None and address != link.peer and getattr(link, "fallback", None) is None:
            link.fallback = link.peer
        if address == link.peer:
            return
        previous = link.peer
        link.peer = address
        if previous is not None:
            self._say(f"autopilot now at {_format_address(address)} (was {_format_address(previous)})")

    def _act(self, action, address) -> None:
        now = self.clock()
        if self.mode is Mode.WAITING:
            self._accept_peer(address, answered=isinstance(action, Command))
            self._contact(now)
            if self.realtime and isinstance(action, Command):
                self._take_realtime(action, now)
            return
        if action == "contact":
            self._accept_peer(address, answered=False)
            return
        cmd: Command = action
        if self.mode is Mode.REALTIME:
            self._accept_peer(address)
            self._take_realtime(cmd, now)
            return
        # lockstep or freewheel
        if cmd.source == "rc":
            self.counters.ignored += 1
            if not self._said_rc_ignored:
                self._said_rc_ignored = True
                self._say("RC_CHANNELS_OVERRIDE ignored: it carries no step time, so it only drives "
                          "the thrusters in real-time mode (--realtime)")
            return
        if self._answers(cmd, self.time_usec) and self._held_reply is None:
            self._accept_peer(address)
            self.counters.replies += 1
            if self.mode is Mode.FREEWHEEL:
                self._resume(now, f"a reply for t = {self.t:.2f} s")
            self._last_alive = now
            if self.max_speed is None:
                self._advance(cmd.T_bar)
            else:
                self._hold_until_due(cmd.T_bar, now)
            return
        if self.mode is Mode.FREEWHEEL and any(self._answers(cmd, usec) for usec, _ in self._recent):
            self._accept_peer(address)
            self.counters.replies += 1
            self._resume(now, f"a reply for t = {cmd.time_usec * 1e-6:.2f} s")
            self._last_alive = self._sent_first = self._sent_last = now
            return
        self.counters.stale += 1

    def _hold_until_due(self, T_bar: np.ndarray, now: float) -> None:
        """Paced lockstep: step with ``T_bar`` once t_{k+1} / max_speed of
        wall time has passed since the pace's start; a reply that comes later
        than that is taken at once and the pace starts again from it, so no
        stretch of the flight runs faster than ``max_speed``."""
        wall0, t0 = self._pace
        due = wall0 + (self.t + self.dt - t0) / self.max_speed
        if due <= now:  # on time or behind the pace: step now, and count the pace from here
            self._pace = (now, self.t + self.dt)
            self._advance(T_bar)
        else:
            self._held_reply, self._due = T_bar, due

    @staticmethod
    def _answers(cmd: Command, usec: int) -> bool:
        if cmd.source == "servo":
            return cmd.time_usec == (usec & 0xFFFFFFFF)
        return cmd.time_usec == usec

    def _contact(self, now: float) -> None:
        self.started_wall = now
        self._pace = (now, self.t)
        self._status_wall, self._status_t = now, self.t
        self._last_alive = now
        if self.realtime:
            self.mode = Mode.REALTIME
            self._due = now + self.dt / self.speed
            self._say(f"autopilot at {_format_address(self.link.peer)}: real time x{self.speed:g}, "
                      f"dt {self.dt:g} s")
        else:
            self.mode = Mode.LOCKSTEP
            pace = "" if self.max_speed is None else f" at most x{self.max_speed:g} real time,"
            self._say(f"autopilot at {_format_address(self.link.peer)}: lockstep,{pace} dt {self.dt:g} s")
        self._send_new_batch(now)

    def _resume(self, now: float, why: str) -> None:
        self.mode = Mode.LOCKSTEP
        self._pace = (now, self.t)
        self._recent.clear()
        self._say(f"autopilot answered again ({why}) after {now - self._last_alive:.1f} s: "
                  f"lockstep resumed at t = {self.t:.2f} s")

    def _take_realtime(self, cmd: Command, now: float) -> None:
        self.counters.replies += 1
        self._latest = (cmd.T_bar, now)
        if self._silent:
            self._silent = False
            self._say(f"thruster commands again ({cmd.source}) at t = {self.t:.2f} s")

    # -- stepping ----------------------------------------------------------
    def do_due_work(self) -> None:
        now = self.clock()
        if self.mode is Mode.LOCKSTEP and self._held_reply is not None:
            if now >= self._due:
                T_bar, self._held_reply = self._held_reply, None
                self._last_alive = now  # the wait was ours, not the autopilot's
                self._advance(T_bar)
            return
        if self.mode is Mode.LOCKSTEP:
            if now >= self._last_alive + self.settings.autopilot_timeout:
                self.counters.freewheels += 1
                self._say(f"autopilot silent for {now - self._last_alive:.1f} s: holding zero thrust, "
                          f"freewheeling in real time (t = {self.t:.2f} s)")
                self.mode = Mode.FREEWHEEL
                self._recent.clear()
                self._recent.append((self.time_usec, self._sent_first))
                self._due = now  # the current step has waited long enough
            elif now >= self._sent_last + self.settings.resend_timeout:
                self.counters.resends += 1
                self._send_batch()
                self._sent_last = now
                return
        if self.mode is Mode.FREEWHEEL and now >= self._due:
            self._advance(np.zeros(NUM_THRUSTERS), freewheel=True)
            self._schedule(now, self.dt)
            horizon = now - self.settings.autopilot_timeout
            while self._recent and self._recent[0][1] < horizon:
                self._recent.popleft()
        elif self.mode is Mode.REALTIME and now >= self._due:
            command = self._realtime_command(now)
            # zero thrust for want of a fresh command is a freewheel step too
            self._advance(command, freewheel=not self._fresh_command(now))
            self._schedule(now, self.dt / self.speed)

    def _schedule(self, now: float, period: float) -> None:
        self._due += period
        if now - self._due > MAX_LAG:
            self._due = now + period

    def _fresh_command(self, now: float) -> bool:
        return self._latest is not None and now - self._latest[1] <= self.settings.autopilot_timeout

    def _realtime_command(self, now: float) -> np.ndarray:
        if self._fresh_command(now):
            return self._latest[0]
        since = self._latest[1] if self._latest is not None else self._last_alive
        if not self._silent and now - since > self.settings.autopilot_timeout:
            self._silent = True
            self.counters.freewheels += 1
            self._say(f"autopilot silent for {now - since:.1f} s: holding zero thrust "
                      f"(t = {self.t:.2f} s)")
        return np.zeros(NUM_THRUSTERS)

    def _advance(self, T_bar: np.ndarray, freewheel: bool = False) -> None:
        """Integrate one dt with T_bar held and send the next step's batch;
        ``freewheel``: T_bar is not the autopilot's (zero thrust for its
        silence), which the batch says (FREEWHEEL)."""
        start = time.perf_counter()
        self.vehicle.step(saturate(T_bar), self.dt)
        self.k += 1
        self.counters.steps += 1
        if freewheel:
            self.counters.freewheel_steps += 1
        now = self.clock()
        self._send_new_batch(now, freewheel, start)
        if self.mode is Mode.FREEWHEEL:
            self._recent.append((self.time_usec, now))
        if self.duration is not None and self.t >= self.duration - 1e-9:
            self.finished = True
            self._send_last_truth()

    def _send_new_batch(self, now: float, freewheel: bool = False, start: float | None = None) -> None:
        """Send step k in one datagram: the sensors at t_k (HIL_SENSOR last
        of them), then the truth of step k-1; then build step k's truth, for
        the next datagram, while the autopilot computes its reply: the
        autopilot needs no truth to answer, and answers before it decodes the
        frames after the HIL_SENSOR.  A resend repeats the datagram, truth
        included, so a lost datagram loses no truth either.  ``start``: when
        the step's work began (the timing is of what the autopilot waits
        for: physics to the datagram sent)."""
        self._batch = self.encode_sensors(freewheel) + self._truth
        self._send_batch()
        if start is not None:
            self.timing.step(start, time.perf_counter())
        self._truth = self.encode_truth()
        self._sent_first = self._sent_last = now

    def _send_batch(self) -> None:
        self.link.send_many(self._batch)

    def _send_last_truth(self) -> None:
        """The run ends (``--duration``): its last step's truth, alone, as no step follows."""
        self.link.send_many(self._truth)
        self._truth = []

    # -- encoding ------------------------------------------------------------
    def encode_truth(self) -> list:
        """The truth at t_k: WIND_COV (when there is a current), then HIL_STATE_QUATERNION."""
        usec = self.time_usec
        p, v, v_dot = self.vehicle.p, self.vehicle.v, self.vehicle.v_dot
        out = [] if self.vehicle.current is None else [self._current_message(usec, p)]
        out.append(self._truth_message(usec, p, v, v_dot))
        return out

    def encode_sensors(self, freewheel: bool = False) -> list:
        """Sample the sensors at t_k and return their messages, HIL_SENSOR
        last; ``freewheel``: the step was reached without the autopilot (FREEWHEEL)."""
        usec = self.time_usec
        p, v, v_dot = self.vehicle.p, self.vehicle.v, self.vehicle.v_dot
        fresh = {m.kind: m for m in self.sensors.sample(self.t, p, v, v_dot)}
        out = []
        if "position" in fresh:
            m = fresh["position"]
            cov = [NAN] * 21
            cov[0], cov[6] = float(m.variance[0]), float(m.variance[1])
            out.append(mavlink.MAVLink_vision_position_estimate_message(
                usec, float(m.value[0]), float(m.value[1]), NAN, NAN, NAN, NAN, cov, 0))
        if "velocity" in fresh:
            m = fresh["velocity"]
            cov = [NAN] * 21
            cov[0], cov[6], cov[11] = (float(x) for x in m.variance[:3])
            out.append(mavlink.MAVLink_odometry_message(
                usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                NAN, NAN, NAN, [NAN] * 4,
                float(m.value[0]), float(m.value[1]), float(m.value[2]),
                NAN, NAN, NAN, [NAN] * 21, cov, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 0))
        out.append(self._sensor_message(usec, fresh, freewheel))
        return out

    def _truth_message(self, usec: int, p: np.ndarray, v: np.ndarray, v_dot: np.ndarray):
        x, y, z, psi = (float(a) for a in p)
        u, vv, w, r = (float(a) for a in v)
        c, s = math.cos(psi), math.sin(psi)
        lat, lon, _ = self.origin.to_global_int(x, y, z)
        alt_mm = (self.origin.altitude - z) * 1000.0
        north, east = u * c - vv * s, u * s + vv * c
        f = (float(v_dot[0]) - vv * r, float(v_dot[1]) + u * r, float(v_dot[2]) - GRAVITY)
        u_r, v_r, w_r = (float(a) for a in self.vehicle.v_relative[:3])
        speed = math.sqrt(u_r * u_r + v_r * v_r + w_r * w_r) * 100.0
        i16, i32 = (-32768, 32767), (-2**31, 2**31 - 1)
        return mavlink.MAVLink_hil_state_quaternion_message(
            usec, [math.cos(psi / 2.0), 0.0, 0.0, math.sin(psi / 2.0)], 0.0, 0.0, r,
            _clip_int(lat, *i32), _clip_int(lon, *i32), _clip_int(alt_mm, *i32),
            _clip_int(north * 100.0, *i16), _clip_int(east * 100.0, *i16), _clip_int(w * 100.0, *i16),
            _clip_int(speed, 0, 65535), _clip_int(speed, 0, 65535),
            *(_clip_int(a / _STANDARD_G * 1000.0, *i16) for a in f))

    def _current_message(self, usec: int, p: np.ndarray):
        """WIND_COV with the true ocean current (module docstring)."""
        north, east, down = (float(a) for a in self.vehicle.current_ned)
        return mavlink.MAVLink_wind_cov_message(usec, north, east, down, NAN, NAN,
                                                self.origin.altitude - float(p[2]), 0.0, 0.0)

    def _sensor_message(self, usec: int, fresh: dict, freewheel: bool = False):
        bits = FREEWHEEL if freewheel else 0
        if "accel" in fresh:
            self._held["accel"] = np.array(fresh["accel"].value, dtype=float)
            bits |= ACCEL_BITS
        if "yaw_rate" in fresh:
            self._held["yaw_rate"] = np.array(fresh["yaw_rate"].value, dtype=float)
            bits |= GYRO_BITS
        if "heading" in fresh:
            self._held["heading"] = np.array(fresh["heading"].value, dtype=float)
            self._have_heading = True
            bits |= MAG_BITS
        if "depth" in fresh:
            self._held["depth"] = np.array(fresh["depth"].value, dtype=float)
            bits |= ABS_PRESSURE
        ax, ay, az = (float(a) for a in self._held["accel"])
        gz = float(self._held["yaw_rate"][0])
        mag = heading_to_mag(float(self._held["heading"][0])) if self._have_heading else (0.0, 0.0, 0.0)
        z_measured = float(self._held["depth"][0])
        return mavlink.MAVLink_hil_sensor_message(
            usec, ax, ay, az, 0.0, 0.0, gz, mag[0], mag[1], mag[2],
            depth_to_pressure_hpa(z_measured), 0.0, self.origin.altitude - z_measured, 0.0, bits, 0)

    # -- status ----------------------------------------------------------------
    def _maybe_status(self) -> None:
        if self.mode is Mode.WAITING:
            return
        now = self.clock()
        if now - self._status_wall < self.status_period:
            return
        if not self.quiet:
            self._say(self.status_line(now))
        self._status_wall, self._status_t = now, self.t

    def status_line(self, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        wall = now - self._status_wall
        factor = (self.t - self._status_t) / wall if wall > 0 else 0.0
        return (f"t = {self.t:.2f} s, x{factor:.1f} real time, {self.mode.value}: "
                f"{self.counters.line()}")

    def summary(self) -> str:
        return (f"stopped at t = {self.t:.2f} s ({self.mode.value}): {self.counters.line()}\n"
                f"uuv-sim: timing: {self.timing.line()}")
