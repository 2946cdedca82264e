"""The autopilot program: the pipeline of autopilot/ wired to MAVLink sockets.

One thread, one ``select`` loop over the simulator link and the ground
station links:

- each HIL_SENSOR from the simulator is a control step (docs/hil_protocol.md):
  EKF predict + updates, guidance, controller, saturation, HIL_ACTUATOR_CONTROLS,
  then the telemetry streams due at that simulation time;
- ground-station messages go to the parameter server, the mission server and
  the command handler here (arm, modes, mission start, message intervals,
  requests), every command answered with a COMMAND_ACK;
- wall-clock tasks: HEARTBEAT at 1 Hz, failsafes (sensor silence, ground
  station heartbeat loss), mission-protocol timeouts, parameter streaming;
- out of the loop (autopilot/engagement.py: sensor silence, a freewheel
  step, a restarted simulator): zero thrust, no controller, the reference
  paused; re-engaged on a fresh estimate with a fresh controller.

Bad input never reaches the thrusters: messages are validated where they
enter, and the last line before HIL_ACTUATOR_CONTROLS saturates the thrust
(finite, within [-1, 1]).
"""
from __future__ import annotations

import math
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from uuv_core.config import ConfigError, Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink_link import DatagramReader, mavlink, receive, udp_client, udp_server
from uuv_core.signing import GCS_LINK, SIM_LINK, describe, describe_short
from uuv_core.thrusters import saturate

from . import telemetry
from .configuration import CONTROLLERS, AutopilotConfig, RuntimeSettings
from .engagement import (PREDICTED_PEAK_LIMIT, REALIGN_TIMEOUT, Engagement, Interruption, Realignment,
                         predicted_peak, realigned, rest_point)
from .mission_plan import mission_to_trajectory
from .mission_protocol import MissionServer
from .modes import ARDUSUB_MODES, Mode
from .parameters import ParameterServer
from .reference import HoldPose, VerticalLine
from .sim_link import SimLink

#: wall seconds within which a COMMAND_LONG retransmission is answered, not re-executed
COMMAND_REPEAT_WINDOW = 5.0
#: the largest MAVLink message id (SET_MESSAGE_INTERVAL and REQUEST_MESSAGE param1)
MAX_MESSAGE_ID = 16777215


#: telemetry stream name -> MAVLink message id (for SET_MESSAGE_INTERVAL / REQUEST_MESSAGE)
STREAM_IDS = {
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "VFR_HUD": mavlink.MAVLINK_MSG_ID_VFR_HUD,
    "SERVO_OUTPUT_RAW": mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "POSITION_TARGET_LOCAL_NED": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "ODOMETRY": mavlink.MAVLINK_MSG_ID_ODOMETRY,
    "HIL_STATE_QUATERNION": mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
    "DEBUG_FLOAT_ARRAY": mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
    "MISSION_CURRENT": mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
}
ID_STREAMS = {v: k for k, v in STREAM_IDS.items()}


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

    def __post_init__(self):
        self.conn.first_byte = False  # no MAVLink-version auto-switching on hostile input
        if self.signing is not None:
            self.signing.install(self.conn.mav)  # what this link sends is signed
        self.reader = DatagramReader(self.conn.port, self.signing)


@dataclass
class MissionState:
    items: list = field(default_factory=list)
    trajectory: object | None = None
    waypoint_seqs: list[int] = field(default_factory=list)
    waypoint_times: np.ndarray | None = None
    t0: float | None = None  # simulation time the mission started
    next_waypoint: int = 0
    complete: bool = False


class Autopilot:
    def __init__(self, config: AutopilotConfig, origin: Origin, sim_address: tuple[str, int],
                 gcs_addresses: list[tuple[str, int]], listen: list[tuple[str, int]] = (),
                 system_id: int = 1, component_id: int = 1, clock=time.monotonic, out=sys.stdout,
                 lockstep: bool = True, spin_wait: float = 0.0, signing=None):
        self.config = config
        self.origin = origin
        self.system_id, self.component_id = system_id, component_id
        self.clock = clock
        self.out = out
        self.lockstep = lockstep
        self.spin_wait = spin_wait
        if config.runtime is None:
            raise ConfigError(f"{config.section.source}: the autopilot program needs [failsafe], [mission], [manual] and [telemetry]")
        self.settings = config.runtime
        self.model = config.model()
        self.ekf = config.build_estimator(self.model)
        self.sim = SimLink()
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
        self.streams = telemetry.StreamScheduler(self.settings.rates)
        self.params = ParameterServer.for_autopilot(config.section.to_dict(), self.send_gcs, on_set=self._param_set,
                                                    reject=self._param_rejected, config_path=config.section.path,
                                                    system_id=system_id, component_id=component_id,
                                                    burst=self.settings.param_stream_per_tick)
        self.missions = MissionServer(self.send_gcs, self.clock, self._mission_uploaded, system_id, component_id,
                                      max_items=self.settings.max_mission_items, on_error=self._mission_refused)
        self.mission = MissionState()
        # vehicle state
        self.armed = False
        self.mode = Mode.HOLD
        self.controller = None
        self.trajectory = None  # what the controller tracks (mission, hold, surface)
        self.t_ref0 = 0.0  # simulation time at which self.trajectory's t = 0
        self.sim_time = 0.0
        self.time_usec = 0
        self.T_applied = np.zeros(5)
        self.T_demand = np.zeros(5)
        self.v_c = np.zeros(4)
        self.p_ref = None
        self.v_ref_world = None
        self.controller_us = float("nan")
        self.estimator_us = float("nan")
        self.autopilot_us = float("nan")
        self.last_tick_wall: float | None = None
        self.sensors_lost = False
        self.engagement = Engagement(config.dt)
        self.realignment: Realignment | None = None  # a mission waiting to resume (autopilot/engagement.py)
        self.gcs_seen = False
        self.last_gcs_heartbeat = None
        self.gcs_lost = False
        self.manual_input = np.zeros(4)
        self.manual_input_wall = None
        self.next_heartbeat = 0.0
        self.next_sim_heartbeat = 0.0
        self.uid = 0x46414C434F4E0001  # "FALCON" + 1
        self._last_command = None
        self.counters = {"ticks": 0, "commands": 0, "bad_datagrams": 0, "sent_gcs": 0, "not_from_sim": 0}
        self.running = True

    # ------------------------------------------------------------------ I/O
    def send_gcs(self, msg) -> None:
        self.counters["sent_gcs"] += 1
        for link in self.gcs_links:
            try:
                link.conn.mav.send(msg)
            except OSError:
                pass  # nobody listening there (yet): UDP

    def send_sim(self, msg) -> None:
        try:
            self.sim_link.conn.mav.send(msg)
        except OSError:
            pass

    def status(self, severity: int, text: str) -> None:
        self.send_gcs(telemetry.statustext(severity, text))
        print(f"[autopilot] {text}", file=self.out, flush=True)

    # ------------------------------------------------------------ main loop
    def run(self, duration: float | None = None) -> None:
        start = self.clock()
        sockets = {link.conn.port.fileno(): link for link in [self.sim_link, *self.gcs_links]}
        while self.running:
            now = self.clock()
            if duration is not None and now - start > duration:
                break
            ready, _, _ = select.select(list(sockets), [], [], 0.0)
            if not ready and self.spin_wait:
                # poll before sleeping: in lockstep the simulator's next step
                # usually arrives within this, and a sleeping process pays a
                # scheduler wake-up on every step
                spin_until = time.perf_counter() + self.spin_wait
                while not ready and time.perf_counter() < spin_until:
                    ready, _, _ = select.select(list(sockets), [], [], 0.0)
            if not ready:
                ready, _, _ = select.select(list(sockets), [], [], 0.005)
            for fd in ready:
                self.poll(sockets[fd])
            self.wall_tasks(self.clock())

    def poll(self, link: Link) -> None:
        messages, bad = receive(link.reader)
        link.bad += bad
        self.counters["bad_datagrams"] += bad
        clients = None if link.is_sim else getattr(link.conn, "clients", None)
        for msg in messages:
            link.received += 1
            if clients is not None and getattr(msg, "_hil_from", None) is not None:
                # a --listen socket answers whoever talks to it: pymavlink's
                # udpin sends to its clients, which our per-datagram reader
                # must tell it about
                clients.add(msg._hil_from)
                link.conn.clients_last_alive[msg._hil_from] = time.time()
            if link.is_sim and getattr(msg, "_hil_from", self.sim_address) != self.sim_address:
                self.counters["not_from_sim"] += 1
                continue
            try:
                if link.is_sim:
                    self.on_sim_message(msg)
                else:
                    self.on_gcs_message(msg)
            except Exception as exc:  # noqa: BLE001 -- one bad message must not stop the vehicle
                self.counters["bad_datagrams"] += 1
                print(f"[autopilot] ignored {msg.get_type()}: {exc!r}", file=self.out, flush=True)

    # ------------------------------------------------------- simulator side
    def on_sim_message(self, msg) -> None:
        tick = self.sim.accept(msg)
        if tick is None:
            return
        if tick.duplicate:
            if self.sim.last_actuator is not None:
                self.send_sim(self.sim.last_actuator)
            return
        now = self.clock()
        if tick.restarted:
            self.status(mavlink.MAV_SEVERITY_WARNING, "simulator restarted: estimator reset")
            self.ekf.reset()
            self.streams.reset()
            # a new vehicle: out of the loop until the fresh estimator has
            # converged, then hold where it is (re_engage)
            self.interrupt("simulator restarted", restart=True)
        if self.sensors_lost:
            self.sensors_lost = False
            self.status(mavlink.MAV_SEVERITY_NOTICE, "sensor stream back")
        dt = tick.time_usec * 1e-6 - self.sim_time if self.last_tick_wall is not None and not tick.restarted else 0.0
        self.last_tick_wall = now
        self.control_step(tick.time_usec, dt, tick.measurements, tick.freewheel)

    def control_step(self, time_usec: int, dt: float, measurements, freewheel: bool = False) -> None:
        """One step; ``freewheel``: the simulator reached it at zero thrust
        without us (docs/hil_protocol.md), so the thrust over the interval
        was zero whatever we had sent, and we are out of the loop."""
        start = time.perf_counter()
        self.time_usec = time_usec
        self.sim_time = time_usec * 1e-6
        if freewheel:
            self.T_applied = np.zeros(5)  # what the simulator applied over the interval
        if dt > 0:
            self.ekf.predict(dt, self.model.thrusters.forces(self.T_applied))
        self.ekf.handle_all(measurements)
        self.estimator_us = (time.perf_counter() - start) * 1e6
        if freewheel and self.interrupt("simulator freewheeling"):
            self.status(mavlink.MAV_SEVERITY_WARNING, "simulator freewheeled: thrust zero")
        if self.engagement.interrupted:
            self.supervise_engagement(dt, freewheel)
        elif self.realignment is not None:
            self.pause_reference(max(0.0, dt))
        self.counters["ticks"] += 1
        demand = self.compute_demand()
        self.T_demand = demand
        # the last line before the thrusters: finite and within [-1, 1]
        self.T_applied = saturate(demand) if self.armed else np.zeros(5)
        actuator = self.sim.actuator_message(time_usec, self.T_applied, self.armed, self.lockstep)
        self.autopilot_us = (time.perf_counter() - start) * 1e6
        self.send_sim(actuator)
        self.stream_telemetry()

    # ------------------------------------------------- out of the loop and back
    def _accepted(self) -> dict[str, int]:
        counters = self.ekf.counters
        return {name: int(counters[name]["accepted"]) for name in self.ekf.settings.converged_sensors}

    def interrupt(self, reason: str, restart: bool = False) -> bool:
        """Out of the loop from this step (autopilot/engagement.py); True if
        a new episode starts.  A realignment in progress is dropped: the
        re-engagement decides afresh."""
        self.T_applied = np.zeros(5)
        self.realignment = None
        return self.engagement.interrupt(reason, self.clock(), self.sim_time, self._accepted(), restart)

    def pause_reference(self, seconds: float) -> None:
        """Stop the reference clock for ``seconds`` of simulation time.

        Out of the loop (and while a mission realigns) the reference waits
        where it stopped: the mission resumes where it was interrupted rather
        than where the reference would have run off to meanwhile -- which the
        vehicle, slowed by the zero-thrust freewheel, could only chase at
        full thrust.  It is what a PX4 or ArduSub user knows of a paused
        mission: PX4 pauses a mission by switching to Hold and resumes it at
        the current item when switched back; ArduPilot's missions resume
        (MIS_RESTART = 0, the default) rather than restart or skip ahead."""
        self.t_ref0 += seconds
        if self.mission.t0 is not None:
            self.mission.t0 += seconds

    def supervise_engagement(self, dt: float, freewheel: bool) -> None:
        """A step while out of the loop: pause the reference by it, or re-engage."""
        pause, engage = self.engagement.step(dt, freewheel, self._accepted(), self.ekf.converged)
        self.pause_reference(pause)
        if engage:
            self.re_engage(self.engagement.end())
            if self.realignment is not None:
                self.pause_reference(max(0.0, dt) - pause)  # a realigning step does not run the mission

    def re_engage(self, it: Interruption) -> None:
        """Back in the loop with a fresh estimate: a fresh controller (as at a
        mission start: the integral sliding surface starts on s = 0, no
        adaptive term).  A mission goes on at once if flying it ahead on the
        model stays clear of the thrust limit, is realigned first otherwise
        (autopilot/engagement.py), and is given up for a hold after more than
        FS_RESUME_T out of the loop."""
        out = f"{it.paused:.1f} s"
        controlled = self.armed and self.mode is not Mode.MANUAL
        if it.restart:
            if controlled:
                # a new vehicle: the old reference means nothing to it
                self.enter_mode(Mode.HOLD, reason="simulator restart")
            self.status(mavlink.MAV_SEVERITY_NOTICE, "estimator converged: control back")
            return
        if not controlled:
            self.status(mavlink.MAV_SEVERITY_NOTICE, f"in the loop again after {out}")
            return
        mission = self.mode is Mode.MISSION and self.mission.t0 is not None
        if mission and it.paused > self.settings.resume_limit:
            # a long outage is an event for the operator, not a glitch: hold
            # where the vehicle is, as PX4 and ArduSub leave a vehicle in its
            # failsafe mode until the operator re-engages the mission
            self.enter_mode(Mode.HOLD, reason=f"{out} out of the loop")
            self.status(mavlink.MAV_SEVERITY_WARNING, f"mission paused {out}: holding")
            return
        self.controller = self.build_controller()
        if mission and self.config.controller != "mpc":
            t_ref = self.sim_time - self.t_ref0
            peak = predicted_peak(self.build_controller(), self.model, self.ekf.p, self.ekf.v, self.trajectory,
                                  t_ref, self.config.dt)
            if not peak <= PREDICTED_PEAK_LIMIT:
                # resuming from this state would take the thrusters to their
                # limit: stop and face the path first, the reference paused
                psi_d = float(self.trajectory.sample(t_ref).p[3])
                x, y, z = rest_point(self.ekf.p, self.ekf.v, self.config.sliding_mode.lam)
                self.realignment = Realignment((x, y, z, psi_d), self.sim_time)
                self.status(mavlink.MAV_SEVERITY_NOTICE, f"control back after {out}: realigning")
                return
        # a glitch the mission rides out: carry on from where the reference stopped
        what = "mission" if mission else self.mode.label
        self.status(mavlink.MAV_SEVERITY_NOTICE, f"control back after {out}: {what} resumed")

    def realign_demand(self, p: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """The demand while a mission realigns (None: realigned, or given up
        for a hold -- the caller goes on with the mode's own reference)."""
        r = self.realignment
        if realigned(v, float(p[3]), r.hold[3]):
            self.realignment = None
            self.controller = self.build_controller()  # from rest, on heading: a mission start
            self.status(mavlink.MAV_SEVERITY_NOTICE,
                        f"realigned in {self.sim_time - r.since_sim:.1f} s: mission resumed")
            return None
        if self.sim_time - r.since_sim > REALIGN_TIMEOUT:
            self.realignment = None
            self.enter_mode(Mode.HOLD, reason="realignment timed out")
            self.status(mavlink.MAV_SEVERITY_WARNING, "mission paused: not realigned, holding")
            return None
        start = time.perf_counter()
        out = self.controller.update(self.sim_time - r.since_sim, p, v, HoldPose(r.hold))
        self.controller_us = (time.perf_counter() - start) * 1e6
        self.v_c = out.v_c
        self.p_ref = out.reference.p
        self.v_ref_world = out.reference.p_dot
        return np.where(np.isfinite(out.T_bar), out.T_bar, 0.0)

    def compute_demand(self) -> np.ndarray:
        self.controller_us = float("nan")
        if not self.armed or self.sensors_lost:
            self.p_ref = None
            return np.zeros(5)
        if self.engagement.interrupted:
            # zero thrust, no controller step (its integrators would wind up
            # against a vehicle it does not drive); show the paused reference
            self.p_ref = self.paused_reference()
            return np.zeros(5)
        p, v = self.ekf.p, self.ekf.v
        if self.mode is Mode.MANUAL:
            self.p_ref = None
            return self.manual_demand()
        if self.mode is Mode.MISSION and self.mission.t0 is None:
            self.start_mission_clock()
        if self.controller is None or self.trajectory is None:
            self.enter_mode(Mode.HOLD, reason="no reference")
        if self.realignment is not None:
            demand = self.realign_demand(p, v)
            if demand is not None:
                return demand
        t_ref = self.sim_time - self.t_ref0
        start = time.perf_counter()
        out = self.controller.update(t_ref, p, v, self.trajectory)
        self.controller_us = (time.perf_counter() - start) * 1e6
        self.v_c = out.v_c
        self.p_ref = out.reference.p
        self.v_ref_world = out.reference.p_dot
        if self.mode is Mode.MISSION:
            self.mission_progress(t_ref)
        return np.where(np.isfinite(out.T_bar), out.T_bar, 0.0)

    def paused_reference(self):
        if self.trajectory is None or self.mode is Mode.MANUAL or (self.mode is Mode.MISSION and self.mission.t0 is None):
            return None
        return self.trajectory.sample(self.sim_time - self.t_ref0).p

    def manual_demand(self) -> np.ndarray:
        wall = self.clock()
        if self.manual_input_wall is None or wall - self.manual_input_wall > self.settings.manual_timeout:
            return np.zeros(5)
        return self.model.B_bar_pinv @ self.manual_input

    # --------------------------------------------------------------- modes
    def build_controller(self):
        return self.config.build_controller(self.config.controller, self.model)

    def enter_mode(self, mode: Mode, reason: str = "", capture: bool = True) -> None:
        previous = self.mode
        self.mode = mode
        self.realignment = None  # a new reference: nothing left to resume
        p = self.ekf.p
        if mode is Mode.HOLD:
            hold = tuple(float(x) for x in (self.p_ref if (not capture and self.p_ref is not None) else p))
            self.trajectory = HoldPose(hold)
            self.t_ref0 = self.sim_time
            self.controller = self.build_controller()
        elif mode is Mode.SURFACE:
            self.trajectory = VerticalLine(tuple(float(x) for x in p), 0.0, self.settings.default_vertical_speed)
            self.t_ref0 = self.sim_time
            self.controller = self.build_controller()
        elif mode is Mode.MISSION:
            self.trajectory = self.mission.trajectory
            self.mission.t0 = None  # starts at the next armed control step
            self.mission.complete = False
            self.mission.next_waypoint = 0
        elif mode is Mode.MANUAL:
            self.controller = None
            self.trajectory = None
        if previous is not mode:
            self.status(mavlink.MAV_SEVERITY_INFO, f"mode {mode.label}" + (f" ({reason})" if reason else ""))

    def start_mission_clock(self) -> None:
        self.mission.t0 = self.sim_time
        self.t_ref0 = self.sim_time
        self.trajectory = self.mission.trajectory
        self.controller = self.build_controller()
        self.missions.send_current(self.mission.waypoint_seqs[0] if self.mission.waypoint_seqs else 0)
        self.status(mavlink.MAV_SEVERITY_INFO, "mission started")

    def mission_progress(self, t_ref: float) -> None:
        m = self.mission
        times = m.waypoint_times
        while m.next_waypoint < len(times) and t_ref >= times[m.next_waypoint] - 1e-9:
            seq = m.waypoint_seqs[m.next_waypoint]
            self.missions.reached(seq)
            m.next_waypoint += 1
            if m.next_waypoint < len(times):
                self.missions.send_current(m.waypoint_seqs[m.next_waypoint])
        if t_ref >= m.trajectory.duration and not m.complete:
            m.complete = True
            self.status(mavlink.MAV_SEVERITY_INFO, "mission complete: holding")
            self.enter_mode(Mode.HOLD, reason="mission complete", capture=False)

    # ----------------------------------------------------- ground stations
    def on_gcs_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self.gcs_seen = True
                self.last_gcs_heartbeat = self.clock()
                if self.gcs_lost:
                    self.gcs_lost = False
                    self.status(mavlink.MAV_SEVERITY_NOTICE, "ground station link back")
            return
        if kind.startswith("PARAM_"):
            self.params.handle(msg)
        elif kind.startswith("MISSION_"):
            self.missions.handle(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.on_command(msg)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.system_id):
                self.set_mode_request(msg.base_mode, msg.custom_mode)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.send_gcs(mavlink.MAVLink_timesync_message(int(self.sim_time * 1e9), msg.ts1))
        elif kind == "SETUP_SIGNING":
            # the spec lets a vehicle take its key from SETUP_SIGNING on a
            # secure link; none of ours is known to be, so the key comes from
            # the key file only (and is never echoed or logged)
            if msg.target_system in (0, self.system_id):
                self.status(mavlink.MAV_SEVERITY_WARNING, "SETUP_SIGNING refused: key comes from key file")
        elif kind == "MANUAL_CONTROL":
            if msg.target in (0, self.system_id):
                self.on_manual_control(msg)

    def on_manual_control(self, msg) -> None:
        values = [msg.x, msg.y, msg.z, msg.r]
        if not all(isinstance(x, (int, float)) and -1000 <= x <= 1000 for x in values):
            return
        # x forward, y right, r yaw in [-1000, 1000]; z the vertical thrust,
        # 500 neutral (ArduSub / QGroundControl convention for submarines),
        # 0 = full up, 1000 = full down
        self.manual_input = np.array([msg.x / 1000.0, msg.y / 1000.0, (msg.z - 500) / 500.0, msg.r / 1000.0])
        self.manual_input = np.clip(self.manual_input, -1.0, 1.0)
        self.manual_input_wall = self.clock()

    # ------------------------------------------------------------ commands
    def ack(self, msg, command: int, result: int) -> None:
        self.send_gcs(mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                          msg.get_srcComponent()))

    def on_command(self, msg) -> None:
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return  # not ours: the addressed component answers
        self.counters["commands"] += 1
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_LONG":
            p += [msg.param5, msg.param6, msg.param7]
        else:
            p += [msg.x, msg.y, msg.z]
        # NaN != NaN: compare the parameters' bit patterns, so that a
        # retransmission with NaN in its unused parameters is recognised too
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command, struct.pack("<7d", *p))
        last = self._last_command
        now = self.clock()
        if (getattr(msg, "confirmation", 0) > 0 and last is not None and last[0] == key
                and now - last[2] < COMMAND_REPEAT_WINDOW):
            # a retransmission (confirmation > 0) of the command just executed:
            # answer it again, do not do it twice (a lost COMMAND_ACK must not
            # restart a mission)
            self.ack(msg, msg.command, last[1])
            return
        result, text = self.execute(msg.command, p)
        self._last_command = (key, result, now)
        self.ack(msg, msg.command, result)
        if text:
            self.status(mavlink.MAV_SEVERITY_WARNING if result != mavlink.MAV_RESULT_ACCEPTED
                        else mavlink.MAV_SEVERITY_INFO, text)

    def execute(self, command: int, p: list) -> tuple[int, str]:
        """(MAV_RESULT, reason) of one command, as common.xml defines the results:
        UNSUPPORTED for an unknown command; DENIED for invalid parameters
        (non-finite, not a whole number where one is meant, out of range, or a
        value this vehicle does not support); TEMPORARILY_REJECTED when waiting
        fixes it (arming before the estimator converged); FAILED when
        something else must be done first (no mission uploaded, not armed)."""
        A, D, T, U, F = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED,
                         mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_UNSUPPORTED,
                         mavlink.MAV_RESULT_FAILED)
        finite = all(isinstance(x, (int, float)) and math.isfinite(x) for x in p[:2])
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not finite or p[0] not in (0.0, 1.0):
                return D, "arm: param1 must be 0 or 1"
            return self.arm(p[0] == 1.0)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            base, main, sub = _whole(p[0], 0, 255), _whole(p[1], 0, 2**32 - 1), _whole(p[2], 0, 255)
            if base is None or main is None or sub is None:
                return D, "mode: parameters must be whole mode numbers"
            return self.set_mode_request(base, do_set_mode_custom(main, sub))
        if command == mavlink.MAV_CMD_MISSION_START:
            if self.mission.trajectory is None:
                return F, "mission start: no mission uploaded"
            if not finite:
                return D, "mission start: non-finite parameters"
            if p[0] != 0.0 or (p[1] not in (0.0, -1.0) and p[1] < len(self.mission.items) - 1):
                return D, "mission start: only the whole mission (first item 0) is supported"
            self.enter_mode(Mode.MISSION, reason="mission start")
            return A, ""
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if not self.armed:
                return F, "surface: not armed"
            self.enter_mode(Mode.SURFACE, reason="return to launch")
            return A, ""
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.set_message_interval(p[0], p[1])
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self.request_message(p[0])
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send_gcs(telemetry.autopilot_version(self.uid))
            return A, ""
        return U, ""

    def arm(self, arm: bool) -> tuple[int, str]:
        if not arm:
            self.armed = False
            self.status(mavlink.MAV_SEVERITY_INFO, "disarmed")
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        reason = self.arming_check()
        if reason:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, f"arming refused: {reason}"
        self.armed = True
        self.status(mavlink.MAV_SEVERITY_INFO, "armed")
        self.enter_mode(self.mode, reason="armed")  # a fresh reference from the current pose
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def arming_check(self) -> str:
        if self.last_tick_wall is None or self.sensors_lost:
            return "no sensor data"
        if not self.ekf.converged:
            return "estimator not converged"
        if self.engagement.interrupted:
            return "simulator freewheeling without us"
        if self.mode is Mode.MISSION and self.mission.trajectory is None:
            return "mission mode without a mission"
        return ""

    def set_mode_request(self, base_mode: int, custom_mode: int) -> tuple[int, str]:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED, "mode: only custom modes (PX4 numbering) are supported"
        mode = Mode.from_custom(custom_mode)
        if mode is None:
            return mavlink.MAV_RESULT_DENIED, f"mode: unknown custom mode {custom_mode:#x}"
        if mode is Mode.MISSION and self.mission.trajectory is None:
            return mavlink.MAV_RESULT_FAILED, "mission mode: no mission uploaded"
        if mode is not self.mode:
            self.enter_mode(mode)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def set_message_interval(self, msg_id: float, interval_us: float) -> tuple[int, str]:
        whole_id = _whole(msg_id, 0, MAX_MESSAGE_ID)
        if whole_id is None or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED, "message interval: bad message id or interval"
        msg_id = whole_id
        name = ID_STREAMS.get(msg_id)
        if name is None:
            return mavlink.MAV_RESULT_DENIED, f"message interval: message {msg_id} is not streamed"
        if interval_us == -1:
            self.streams.set_interval(name, None)
        elif interval_us == 0:
            self.streams.set_interval(name, -1.0)
        elif interval_us > 0:
            self.streams.set_interval(name, interval_us * 1e-6)
        else:
            return mavlink.MAV_RESULT_DENIED, "message interval: interval must be -1, 0 or > 0"
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def request_message(self, msg_id: float) -> tuple[int, str]:
        whole_id = _whole(msg_id, 0, MAX_MESSAGE_ID)
        if whole_id is None:
            return mavlink.MAV_RESULT_DENIED, "request message: bad message id"
        msg_id = whole_id
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.send_gcs(telemetry.autopilot_version(self.uid))
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            self.send_gcs(telemetry.home_position(self.origin, self.time_usec))
        elif msg_id == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            self.send_gcs(telemetry.gps_global_origin(self.origin, self.time_usec))
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.send_gcs(telemetry.heartbeat(self.snapshot()))
        elif msg_id in ID_STREAMS:
            self.send_stream(ID_STREAMS[msg_id], self.snapshot())
        else:
            return mavlink.MAV_RESULT_DENIED, f"request message: message {msg_id} is not available"
        return mavlink.MAV_RESULT_ACCEPTED, ""

    # ----------------------------------------------------------- parameters
    def _param_set(self, name: str, value) -> None:
        """A parameter changed: rebuild the configuration from the parameter
        server's copy.  Gains take effect at the next controller start
        (mode change or mission start), so a running loop is never bumped."""
        self.config = AutopilotConfig.from_section(Section(self.params.config(), self.config.section.source, "",
                                                           self.config.section.path))
        self.settings = self.config.runtime

    def _param_rejected(self, name: str, reason: str) -> None:
        self.status(mavlink.MAV_SEVERITY_WARNING, f"{name} refused: {reason}"[:50])

    # -------------------------------------------------------------- missions
    def _mission_refused(self, reason: str) -> None:
        """The mission server's refusals (a bad item, no space, another upload
        in progress, a timeout, a rejected whole mission) with their reasons."""
        self.status(mavlink.MAV_SEVERITY_WARNING, reason)

    def _mission_uploaded(self, items) -> tuple[int, str]:
        if not items:
            if self.mode is Mode.MISSION and self.armed:
                self.enter_mode(Mode.HOLD, reason="mission cleared")
            self.mission = MissionState()
            return mavlink.MAV_MISSION_ACCEPTED, ""
        try:
            trajectory, seqs = mission_to_trajectory(items, self.origin, self.settings.default_speed,
                                                     self.settings.default_vertical_speed,
                                                     initial_heading=float(self.ekf.p[3]))
        except ValueError as exc:
            return mavlink.MAV_MISSION_ERROR, f"mission rejected: {exc}"  # said by _mission_refused
        if self.mode is Mode.MISSION and self.armed and self.mission.t0 is not None:
            self.enter_mode(Mode.HOLD, reason="new mission uploaded")
        self.mission = MissionState(list(items), trajectory, list(seqs), np.asarray(trajectory.waypoint_times))
        self.status(mavlink.MAV_SEVERITY_INFO, f"mission: {len(seqs)} waypoints, {trajectory.duration:.1f} s")
        return mavlink.MAV_MISSION_ACCEPTED, ""

    # -------------------------------------------------------------- wall clock
    def wall_tasks(self, now: float) -> None:
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + 1.0
            self.send_gcs(telemetry.heartbeat(self.snapshot()))
            if self.last_tick_wall is None or self.sensors_lost:
                # no control steps drive the streams: report the safe state at 1 Hz
                snap = self.snapshot()
                self.send_gcs(telemetry.sys_status(snap))
                self.send_gcs(telemetry.servo_output_raw(snap))
        if now >= self.next_sim_heartbeat:
            self.next_sim_heartbeat = now + 1.0
            self.send_sim(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC,
                                                            0, self.mode.custom_mode, 0, 3))
        self.check_failsafes(now)
        self.missions.tick()
        self.params.tick()
        if self.signing is not None:
            self.signing_tasks(now)

    def signing_tasks(self, now: float) -> None:
        """Timestamps on the clock and reserved on disk; refused packets
        reported (STATUSTEXT to the ground stations with the link's totals
        since start, at most one report per [signing] report_interval)."""
        self.signing.tick()
        warning = self.signing.store_warning()
        if warning is not None:
            self.status(mavlink.MAV_SEVERITY_WARNING, "signing timestamp not stored")
            print(f"[autopilot] {warning}", file=self.out, flush=True)
        for link, counts, kinds in self.signing.report(now):
            self.send_gcs(telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, describe_short(counts)))
            print(f"[autopilot] {link.name}: signing refused {describe(counts)} ({', '.join(kinds)})",
                  file=self.out, flush=True)

    def check_failsafes(self, now: float) -> None:
        if (self.last_tick_wall is not None and not self.sensors_lost
                and now - self.last_tick_wall > self.settings.sensor_timeout):
            self.sensors_lost = True
            self.T_applied = np.zeros(5)
            self.T_demand = np.zeros(5)
            self.status(mavlink.MAV_SEVERITY_CRITICAL, "sensor stream lost: thrust zero")
            self.interrupt("sensor stream lost")
            self.send_gcs(telemetry.heartbeat(self.snapshot()))
            self.send_gcs(telemetry.sys_status(self.snapshot()))
            self.send_gcs(telemetry.servo_output_raw(self.snapshot()))
            if self.sim.last_time_usec is not None:
                self.send_sim(self.sim.actuator_message(self.sim.last_time_usec, np.zeros(5), False, self.lockstep))
        if (self.gcs_seen and not self.gcs_lost and self.last_gcs_heartbeat is not None
                and now - self.last_gcs_heartbeat > self.settings.gcs_timeout):
            self.gcs_lost = True
            action = self.settings.gcs_action
            self.status(mavlink.MAV_SEVERITY_CRITICAL, f"ground station lost: {action}")
            if self.armed and action == "hold" and self.mode is not Mode.HOLD:
                self.enter_mode(Mode.HOLD, reason="ground station lost")
            elif self.armed and action == "surface" and self.mode is not Mode.SURFACE:
                self.enter_mode(Mode.SURFACE, reason="ground station lost")

    # ------------------------------------------------------------ telemetry
    def system_status(self) -> int:
        if self.sensors_lost or (self.armed and self.engagement.interrupted):
            return mavlink.MAV_STATE_CRITICAL
        if self.last_tick_wall is None:
            return mavlink.MAV_STATE_BOOT
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def snapshot(self) -> telemetry.Snapshot:
        mission_time = (self.sim_time - self.mission.t0) if (self.mode is Mode.MISSION and
                                                             self.mission.t0 is not None) else float("nan")
        return telemetry.Snapshot(
            time_usec=self.time_usec, armed=self.armed, mode=self.mode, system_status=self.system_status(),
            p=self.ekf.p, v=self.ekf.v, P=self.ekf.P, T_applied=self.T_applied, T_demand=self.T_demand,
            v_c=self.v_c, p_ref=self.p_ref, v_ref_world=self.v_ref_world, mission_time=mission_time,
            controller_us=self.controller_us, sensors_healthy=not self.sensors_lost,
            estimator_us=self.estimator_us, autopilot_us=self.autopilot_us)

    def stream_telemetry(self) -> None:
        due = self.streams.due(self.sim_time)
        if not due:
            return
        snap = self.snapshot()
        for name in due:
            self.send_stream(name, snap)

    def send_stream(self, name: str, snap: telemetry.Snapshot) -> None:
        if name == "HIL_STATE_QUATERNION":
            if self.sim.truth is not None:
                self.send_gcs(self.sim.truth.message)
            if self.sim.current is not None:
                self.send_gcs(self.sim.current.message)
            return
        if name == "MISSION_CURRENT":
            self.missions.send_current(self.current_seq())
            return
        builder = {
            "SYS_STATUS": telemetry.sys_status, "ATTITUDE": telemetry.attitude,
            "LOCAL_POSITION_NED": telemetry.local_position_ned,
            "GLOBAL_POSITION_INT": lambda s: telemetry.global_position_int(s, self.origin),
            "VFR_HUD": lambda s: telemetry.vfr_hud(s, self.origin), "SERVO_OUTPUT_RAW": telemetry.servo_output_raw,
            "POSITION_TARGET_LOCAL_NED": telemetry.position_target_local_ned, "ODOMETRY": telemetry.odometry,
            "DEBUG_FLOAT_ARRAY": telemetry.ctrl_array,
        }[name]
        msg = builder(snap)
        if msg is not None:
            self.send_gcs(msg)

    def current_seq(self) -> int:
        m = self.mission
        if not m.waypoint_seqs:
            return 0
        return m.waypoint_seqs[min(m.next_waypoint, len(m.waypoint_seqs) - 1)]


def _resolved(address: tuple[str, int]) -> tuple[str, int]:
    """(IP, port) as recvfrom reports a sender (a host name resolved once)."""
    host, port = address
    try:
        return socket.gethostbyname(host), int(port)
    except OSError:
        return host, int(port)


def _whole(value: float, lo: int, hi: int) -> int | None:
    """A command parameter that carries an integer (a mode number, a message
    id) as that integer; None if it is not a whole number within [lo, hi]."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value == math.floor(value)
            and lo <= value <= hi):
        return None
    return int(value)


def do_set_mode_custom(param2: int, param3: int) -> int:
    """The custom_mode meant by MAV_CMD_DO_SET_MODE's param2/param3.

    PX4 tools (MAVSDK) send the main mode in param2 and the sub mode in
    param3; ArduPilot-style tools send the whole custom mode in param2, and
    MAVProxy, seeing MAV_TYPE_SUBMARINE, uses ArduSub's numbers ("mode AUTO"
    = 3).  An ArduSub number with param3 = 0 is read as ArduSub's: the one
    clash is 3, PX4's POSCTL (sub mode 0), which a submarine ground station
    does not send -- MAVSDK's missions use AUTO (4) / MISSION (4).
    """
    if param3 == 0 and param2 in ARDUSUB_MODES:
        return param2
    if param2 >= 1 << 16:
        return param2  # a whole custom_mode
    return (param2 << 16) | (param3 << 24)


__all__ = ["Autopilot", "RuntimeSettings", "CONTROLLERS"]
