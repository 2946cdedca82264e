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

The pieces: :class:`HilSimulator` (the modes, the stepping and its pace,
here), :mod:`sim_vehicle.hil_link` (the socket and whom it sends to),
:mod:`sim_vehicle.hil_commands` (what a received message means) and
:mod:`sim_vehicle.hil_step` (a step's messages, its datagram and timing).
"""
from __future__ import annotations

import collections
import enum
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from uuv_core.geodesy import Origin
from uuv_core.mavlink.hil import NUM_THRUSTERS
from uuv_core.thrusters import saturate

from .hil_commands import CONTACT, Command, LatestCommand, answers, interpret
from .hil_link import MAX_WAIT, follow_peer
from .hil_step import StepEncoder, StepSender

__all__ = ["HilSimulator", "Mode", "Counters", "RunOptions", "LockstepPace"]

#: a real-time or freewheel schedule that is this late (wall s) restarts from
#: now instead of stepping in a burst to catch up
MAX_LAG = 0.25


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


@dataclass(frozen=True)
class RunOptions:
    """How a run steps: in lockstep (at most ``max_speed`` times real time;
    None: as fast as the autopilot answers) or in ``realtime`` at ``speed``
    times real time; for ``duration`` s of simulation time (None: until
    stopped).  Checked on construction."""

    realtime: bool = False
    speed: float = 1.0
    max_speed: float | None = None
    duration: float | None = None

    def __post_init__(self):
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ValueError(f"speed must be a positive number, got {self.speed}")
        if self.max_speed is not None and not (math.isfinite(self.max_speed) and self.max_speed > 0.0):
            raise ValueError(f"max_speed must be a positive number, got {self.max_speed}")
        if self.max_speed is not None and self.realtime:
            raise ValueError("max_speed paces lockstep; real time is paced by speed")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")


class LockstepPace:
    """Paced lockstep (``--max-speed``, the module docstring): the reply for
    the step to t_{k+1} is held until t_{k+1} / ``max_speed`` of wall time has
    passed since the pace started; a reply that comes later than that is
    taken at once and the pace starts again from it, so no stretch of the
    flight runs faster than ``max_speed``."""

    def __init__(self, max_speed: float | None, now: float):
        self.max_speed = max_speed
        self._start = (now, 0.0)  # (wall, simulation time) the pace counts from
        self.held: np.ndarray | None = None  # the current step's T_bar, until due
        self.due = now  # wall time the held reply is taken

    def restart(self, now: float, t: float) -> None:
        """Count the pace from simulation time ``t`` at wall time ``now``."""
        self._start = (now, t)

    def take(self, T_bar: np.ndarray, now: float, t_next: float) -> bool:
        """The reply ``T_bar`` for the step to ``t_next``: True to step at
        once (on time or behind the pace, which then counts from here), False
        when it is held until :attr:`due`."""
        wall0, t0 = self._start
        due = wall0 + (t_next - t0) / self.max_speed
        if due <= now:
            self._start = (now, t_next)
            return True
        self.held, self.due = T_bar, due
        return False

    def release(self, now: float) -> np.ndarray | None:
        """The held reply, once it is due."""
        if self.held is None or now < self.due:
            return None
        T_bar, self.held = self.held, None
        return T_bar


def _format_address(address) -> str:
    try:
        return f"{address[0]}:{address[1]}"
    except Exception:  # noqa: BLE001
        return str(address)


# -- the simulator ------------------------------------------------------------
class HilSimulator:
    """The Falcon simulator on the HIL link.

    ``config`` is a :class:`sim_vehicle.configuration.SimConfig` with a
    ``[hil]`` table; ``link`` a :class:`sim_vehicle.hil_link.UdpLink` (or anything with ``send``,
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
        run = RunOptions(bool(realtime), speed, max_speed, duration)
        self.settings = config.hil
        self.origin: Origin = config.load_origin()
        self.vehicle = config.build_vehicle(None if initial_pose is None else np.asarray(initial_pose, float))
        self.sensors = config.build_sensors(noise=noise, seed=seed)
        self.link = link
        self.clock = clock
        self.realtime = run.realtime
        self.speed = float(run.speed)
        #: paced lockstep: at most this many times real time (None: as fast as the autopilot)
        self.max_speed = None if run.max_speed is None else float(run.max_speed)
        self.duration = run.duration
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
        self._said_waiting = False
        self._said_rc_ignored = False
        self._logged_errors: set = set()
        now = self.clock()
        self.sender = StepSender(StepEncoder(self.origin, self.vehicle, self.sensors), link, now)
        self._last_alive = now  # last reply (or contact / resume)
        self._due = now  # next freewheel / real-time step
        self._recent: collections.deque = collections.deque()  # (time_usec, wall) sent in freewheel
        self._latest = LatestCommand(self.settings.autopilot_timeout)  # real time
        self._pace = LockstepPace(self.max_speed, now)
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
        if self.mode is Mode.LOCKSTEP and self._pace.held is not None:
            return self._pace.due
        if self.mode is Mode.LOCKSTEP:
            return min(self.sender.last + self.settings.resend_timeout,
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
                action = interpret(msg, self.system_id, self.component_id)
            except Exception as exc:  # noqa: BLE001 -- untrusted input never stops the simulator
                self._count_error(msg, exc)
                continue
            if action is None:
                self.counters.ignored += 1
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

    def _accept_peer(self, address, answered: bool = True) -> None:
        """Send to ``address`` from now on (:func:`follow_peer`: ``answered``
        False, a peer heard only by HEARTBEAT, keeps the previous one too)."""
        previous = follow_peer(self.link, address, answered)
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
        if action == CONTACT:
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
        if answers(cmd, self.time_usec) and self._pace.held is None:
            self._accept_peer(address)
            self.counters.replies += 1
            if self.mode is Mode.FREEWHEEL:
                self._resume(now, f"a reply for t = {self.t:.2f} s")
            self._last_alive = now
            if self.max_speed is None or self._pace.take(cmd.T_bar, now, self.t + self.dt):
                self._advance(cmd.T_bar)
            return
        if self.mode is Mode.FREEWHEEL and any(answers(cmd, usec) for usec, _ in self._recent):
            self._accept_peer(address)
            self.counters.replies += 1
            self._resume(now, f"a reply for t = {cmd.time_usec * 1e-6:.2f} s")
            self._last_alive = self.sender.first = self.sender.last = now
            return
        self.counters.stale += 1

    def _contact(self, now: float) -> None:
        self.started_wall = now
        self._pace.restart(now, self.t)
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
        self.sender.send_step(self.t, self.time_usec, now)

    def _resume(self, now: float, why: str) -> None:
        self.mode = Mode.LOCKSTEP
        self._pace.restart(now, self.t)
        self._recent.clear()
        self._say(f"autopilot answered again ({why}) after {now - self._last_alive:.1f} s: "
                  f"lockstep resumed at t = {self.t:.2f} s")

    def _take_realtime(self, cmd: Command, now: float) -> None:
        self.counters.replies += 1
        if self._latest.take(cmd, now):
            self._say(f"thruster commands again ({cmd.source}) at t = {self.t:.2f} s")

    # -- stepping ----------------------------------------------------------
    def do_due_work(self) -> None:
        now = self.clock()
        if self.mode is Mode.LOCKSTEP and self._pace.held is not None:
            T_bar = self._pace.release(now)
            if T_bar is not None:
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
                self._recent.append((self.time_usec, self.sender.first))
                self._due = now  # the current step has waited long enough
            elif now >= self.sender.last + self.settings.resend_timeout:
                self.counters.resends += 1
                self.sender.resend(now)
                return
        if self.mode is Mode.FREEWHEEL and now >= self._due:
            self._advance(np.zeros(NUM_THRUSTERS), freewheel=True)
            self._schedule(now, self.dt)
            horizon = now - self.settings.autopilot_timeout
            while self._recent and self._recent[0][1] < horizon:
                self._recent.popleft()
        elif self.mode is Mode.REALTIME and now >= self._due:
            command, silence = self._latest.thrust(now, self._last_alive)
            if silence is not None:
                self.counters.freewheels += 1
                self._say(f"autopilot silent for {silence:.1f} s: holding zero thrust (t = {self.t:.2f} s)")
            # zero thrust for want of a fresh command is a freewheel step too
            self._advance(command, freewheel=not self._latest.fresh(now))
            self._schedule(now, self.dt / self.speed)

    def _schedule(self, now: float, period: float) -> None:
        self._due += period
        if now - self._due > MAX_LAG:
            self._due = now + period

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
        self.sender.send_step(self.t, self.time_usec, now, freewheel, start)
        if self.mode is Mode.FREEWHEEL:
            self._recent.append((self.time_usec, now))
        if self.duration is not None and self.t >= self.duration - 1e-9:
            self.finished = True
            self.sender.send_last_truth()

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
                f"uuv-sim: timing: {self.sender.timing.line()}")

