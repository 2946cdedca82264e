"""The autopilot without I/O: sensor batches and ground-station messages in,
actuator replies and answers out, the clock injected.

:class:`AutopilotCore` composes the modules (PX4's split): the flight control
(estimator and controller, :mod:`autopilot.flight_control`), the navigator
(mission and reference, :mod:`autopilot.navigator`), the commander (arming,
modes, failsafes, :mod:`autopilot.commander`), the recovery from
interruptions (:mod:`autopilot.recovery`), the commands
(:mod:`autopilot.commands`), the parameters (:mod:`autopilot.parameters`) and
the telemetry (:mod:`autopilot.streams`).  Each entry point returns the
:class:`~autopilot.vehicle_state.Output` it produced; the program
(:mod:`autopilot.app`) sends it, an in-process study reads it.

Bad input never reaches the thrusters: messages are validated where they
enter, and the last line before HIL_ACTUATOR_CONTROLS saturates the thrust
(finite, within [-1, 1]).
"""
from __future__ import annotations

import time

import numpy as np

from uuv_core.config import ConfigError, Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.protocol import HEARTBEAT_INTERVAL
from uuv_core.thrusters import saturate

from . import telemetry
from .commander import Commander
from .commands import Commands
from .component_metadata import DIRECTORY as METADATA_DIRECTORY
from .component_metadata import ComponentMetadata
from .configuration import AutopilotConfig
from .engagement import Engagement
from .flight_control import FlightControl
from .ftp import FtpServer, VirtualTree
from .navigator import Navigator
from .offboard import OffboardInput
from .parameters import ParameterServer
from .persistence import Persistence
from .pilot import PilotInput
from .recovery import Recovery
from .sim_link import SimLink
from .streams import Telemetry
from .vehicle_state import Output, Outbox, VehicleState

#: AUTOPILOT_VERSION.uid: "FALCON" + 1
UID = 0x46414C434F4E0001


class AutopilotCore:
    def __init__(self, config: AutopilotConfig, origin: Origin, clock=time.monotonic, system_id: int = 1,
                 component_id: int = 1, lockstep: bool = True, store=None, stored=None, pinned=frozenset()):
        """``store``, ``stored``, ``pinned``: the persistent state (autopilot/persistence.py)."""
        if config.runtime is None:
            raise ConfigError(f"{config.section.source}: the autopilot program needs [failsafe], [mission], "
                              "[manual] and [telemetry]")
        self.persistence = Persistence(config, store, stored, pinned)  # the stored values over the file's
        config = self.config = self.persistence.config
        self.origin = origin
        self.clock = clock
        self.system_id, self.component_id = system_id, component_id
        self.lockstep = lockstep
        #: a control step leaves its telemetry for :meth:`step_telemetry`, so
        #: that the program sends the actuator reply before the telemetry is built
        self.reply_first = False
        self._telemetry_due = False
        #: the lockstep step, us (the next HIL_SENSOR's time_usec is this much later)
        self._step_us = round(config.dt * 1e6)
        settings = config.runtime
        self.state = VehicleState()
        self.outbox = Outbox()
        self.sim = SimLink()
        self.engagement = Engagement(config.dt)
        self.flight = FlightControl(config, self.state)
        self.navigator = Navigator(settings, origin, self.state, self.outbox, self.engagement, clock,
                                   self.upload_mission,
                                   system_id, component_id)
        self.pilot = PilotInput()
        self.offboard = OffboardInput()
        self.commander = Commander(settings, self.state, self.outbox, self.flight, self.navigator,
                                   self.engagement, clock, self.pilot, self.offboard)
        self.recovery = Recovery(config, self.state, self.outbox, self.engagement, self.flight, self.navigator,
                                 self.commander, clock)
        self.telemetry = Telemetry(settings.rates, origin, self.state, self.outbox, self.flight, self.navigator,
                                   self.sim, self.commander.system_status,
                                   lambda: not self.commander.arming_check(), UID)
        self.commands = Commands(self.commander, self.navigator, self.telemetry, self.outbox, clock,
                                 system_id, component_id)
        self.params = ParameterServer.for_autopilot(self.persistence.defaults.section.to_dict(), self.outbox.to_gcs,
                                                    reject=self._param_rejected,
                                                    config_path=config.section.path, system_id=system_id,
                                                    component_id=component_id, burst=settings.param_stream_per_tick)
        self.persistence.attach(self)  # every change written before it is acknowledged
        # MAVLink FTP (read-only) over a virtual tree: the component metadata
        # now; another directory (the onboard logs) mounts on self.files
        self.metadata = ComponentMetadata(self.params.definitions)
        self.files = VirtualTree()
        self.files.mount(METADATA_DIRECTORY, self.metadata.directory())
        self.ftp = FtpServer(self.files)
        boot_ms = lambda: int(self.state.time_usec // 1000) & 0xFFFFFFFF  # noqa: E731
        self.telemetry.requestable.update({
            mavlink.MAVLINK_MSG_ID_COMPONENT_METADATA: lambda: self.metadata.component_metadata(boot_ms()),
            mavlink.MAVLINK_MSG_ID_COMPONENT_INFORMATION: lambda: self.metadata.component_information(boot_ms())})
        self.next_heartbeat = 0.0
        self.next_sim_heartbeat = 0.0
        self.ticks = 0
        self._announced = (self.state.armed, self.state.mode)

    # -- inputs ------------------------------------------------------------------
    def handle_sim(self, msg) -> Output:
        """One message from the simulator; a HIL_SENSOR closes a step and is
        answered; the truth (the step before's, docs/hil_protocol.md) is
        relayed, at its own stream's rate."""
        tick = self.sim.accept(msg)
        if tick is None:
            if self.sim.truth is not None and self.sim.truth.message is msg:
                # after the HIL_SENSOR in its datagram, so after the reply
                self.telemetry.relay_truth()
        else:
            if tick.duplicate:
                if self.sim.last_actuator is not None:
                    self.outbox.to_sim(self.sim.last_actuator)
            else:
                # a simulator that puts several steps in one datagram: the
                # step before's telemetry first, so none is lost
                self._step_telemetry()
                self._sensor_tick(tick)
        return self.output()

    def _sensor_tick(self, tick) -> None:
        s = self.state
        if tick.restarted:
            self.outbox.status(mavlink.MAV_SEVERITY_WARNING, "simulator restarted: estimator reset")
            self.flight.ekf.reset()
            self.telemetry.reset()
            # a new vehicle: out of the loop until the fresh estimator has
            # converged, then hold where it is
            self.recovery.interrupt("simulator restarted", restart=True)
        if s.sensors_lost:
            s.sensors_lost = False
            self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, "sensor stream back")
        dt = tick.time_usec * 1e-6 - s.sim_time if s.last_tick_wall is not None and not tick.restarted else 0.0
        s.last_tick_wall = self.clock()
        self._control_step(tick.time_usec, dt, tick.measurements, tick.freewheel)

    def step(self, time_usec: int, dt: float, measurements, freewheel: bool = False) -> Output:
        """One control step on a sensor batch (the simulator link's decoding
        done by the caller): the actuator reply and the step's telemetry."""
        self.state.last_tick_wall = self.clock()
        self._control_step(time_usec, dt, measurements, freewheel)
        return self.output()

    def _control_step(self, time_usec: int, dt: float, measurements, freewheel: bool) -> None:
        """``freewheel``: the simulator reached this step at zero thrust
        without us (docs/hil_protocol.md), so the thrust over the interval was
        zero whatever we had sent, and we are out of the loop."""
        start = time.perf_counter()
        s = self.state
        s.time_usec = time_usec
        s.sim_time = time_usec * 1e-6
        if freewheel:
            s.T_applied = np.zeros(5)  # what the simulator applied over the interval
        self.flight.estimate(dt, measurements)
        # the geofence on this estimate: its action's mode flies this very step
        breach_mode = self.navigator.fence.check(self.flight.ekf.p, self.flight.ekf.converged)
        if breach_mode is not None:
            self.commander.enter_mode(breach_mode, reason="geofence breach")
        if freewheel and self.recovery.interrupt("simulator freewheeling"):
            self.outbox.status(mavlink.MAV_SEVERITY_WARNING, "simulator freewheeled: thrust zero")
        if self.engagement.interrupted:
            self.recovery.supervise(dt, freewheel)
        elif self.navigator.realignment is not None:
            self.navigator.pause(max(0.0, dt))
        self.ticks += 1
        demand = self._demand(max(0.0, dt))
        s.T_demand = demand
        # the last line before the thrusters: finite and within [-1, 1]
        s.T_applied = saturate(demand) if s.armed else np.zeros(5)
        actuator = self.sim.actuator_message(time_usec, s.T_applied, s.armed, self.lockstep)
        s.autopilot_us = (time.perf_counter() - start) * 1e6
        self.outbox.to_sim(actuator)
        if self.reply_first:
            self._telemetry_due = True
        else:
            self.telemetry.stream()

    def step_telemetry(self) -> Output:
        """With ``reply_first``: the telemetry of the last control step (nothing if it is out)."""
        self._step_telemetry()
        return self.output()

    def _step_telemetry(self) -> None:
        if self._telemetry_due:
            self._telemetry_due = False
            self.telemetry.stream()
            # the next step is dt later; its dt as _sensor_tick will compute it
            s = self.state
            self.flight.predict_ahead((s.time_usec + self._step_us) * 1e-6 - s.sim_time)

    def _demand(self, dt: float) -> np.ndarray:
        """The active mode's demand, out of the loop zero, while a mission
        realigns the realignment's."""
        s, nav = self.state, self.navigator
        s.controller_us = float("nan")
        s.p_mission, s.path_lag = None, float("nan")  # until a controller step tracks a reference
        if not s.armed or s.sensors_lost:
            s.p_ref = None
            return np.zeros(5)
        if self.engagement.interrupted:
            # zero thrust, no controller step (its integrators would wind up
            # against a vehicle it does not drive); show the paused reference
            s.p_ref = self.commander.active.paused_reference()
            return np.zeros(5)
        if nav.realignment is not None:
            demand = self.recovery.realign_demand()
            if demand is not None:
                return demand
        for _ in range(len(self.commander.modes)):
            demand = self.commander.active.on_active(dt)
            if demand is not None:
                return demand
        raise RuntimeError("the modes switched in a circle without a demand")

    def handle_gcs(self, msg) -> Output:
        """One message from a ground station, and what it is answered with."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self.commander.on_gcs_heartbeat()
        elif kind.startswith("PARAM_"):
            self.params.handle(msg)
        elif kind.startswith("MISSION_"):
            self.navigator.missions.handle(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands.handle(msg)
        elif kind == "SET_MODE":
            # answered as PX4 answers it: as MAV_CMD_DO_SET_MODE, with the reason of a refusal
            if msg.target_system in (0, self.system_id):
                result, reason = self.commander.set_mode_request(msg.base_mode, msg.custom_mode)
                self.outbox.to_gcs(mavlink.MAVLink_command_ack_message(
                    mavlink.MAV_CMD_DO_SET_MODE, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
                if reason:
                    self.outbox.status(mavlink.MAV_SEVERITY_WARNING, reason)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            if msg.target_system in (0, self.system_id) and msg.target_component in (0, self.component_id):
                for payload in self.ftp.handle(msg.payload):
                    self.outbox.to_gcs(mavlink.MAVLink_file_transfer_protocol_message(
                        0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.outbox.to_gcs(mavlink.MAVLink_timesync_message(int(self.state.sim_time * 1e9), msg.ts1))
        elif kind == "SETUP_SIGNING":
            # the spec lets a vehicle take its key from SETUP_SIGNING on a
            # secure link; none of ours is known to be, so the key comes from
            # the key file only (and is never echoed or logged)
            if msg.target_system in (0, self.system_id):
                self.outbox.status(mavlink.MAV_SEVERITY_WARNING, "SETUP_SIGNING refused: key comes from key file")
        elif kind == "MANUAL_CONTROL":
            # x forward, y right, z 0..1000 (500 neutral, 1000 up), r clockwise;
            # INT16_MAX or a bad axis neutral, the others taken; buttons not
            # read (PilotInput.set)
            if msg.target in (0, self.system_id):
                warning = self.pilot.set(msg.x, msg.y, msg.z, msg.r, self.clock())
                if warning:
                    self.outbox.status(mavlink.MAV_SEVERITY_WARNING, warning)
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            # kept in any mode, flown in OFFBOARD (autopilot/offboard.py)
            if msg.target_system in (0, self.system_id):
                warning = self.offboard.handle(msg, self.flight.ekf.p, self.origin, self.clock())
                if warning:
                    self.outbox.status(mavlink.MAV_SEVERITY_WARNING, warning)
        return self.output()

    def tick(self, now: float) -> Output:
        """The wall-clock tasks: HEARTBEATs, failsafes, protocol timeouts, the parameter stream."""
        s = self.state
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + HEARTBEAT_INTERVAL
            self.telemetry.heartbeat()
            if s.last_tick_wall is None or s.sensors_lost:
                # no control steps drive the streams: report the safe state at 1 Hz
                snap = self.telemetry.snapshot()
                self.outbox.to_gcs(telemetry.sys_status(snap))
                self.outbox.to_gcs(telemetry.servo_output_raw(snap))
        if now >= self.next_sim_heartbeat:
            self.next_sim_heartbeat = now + HEARTBEAT_INTERVAL
            self.outbox.to_sim(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE,
                                                                 mavlink.MAV_AUTOPILOT_GENERIC, 0,
                                                                 s.mode.custom_mode, 0, 3))
        if self.commander.sensors_timed_out(now):
            self.recovery.interrupt("sensor stream lost")
            self.telemetry.safe_state()
            if self.sim.last_time_usec is not None:
                self.outbox.to_sim(self.sim.actuator_message(self.sim.last_time_usec, np.zeros(5), False,
                                                             self.lockstep))
        self.commander.check_gcs(now)
        self.navigator.missions.tick()
        self.params.tick()
        return self.output()

    def output(self) -> Output:
        """What the input produced; a HEARTBEAT at once when armed or mode
        changed (QGroundControl confirms an arm or a mode change by the
        HEARTBEAT within 1 s)."""
        s = self.state
        now = (s.armed, s.mode)
        if now != self._announced:
            self._announced = now
            self.telemetry.heartbeat()
        return self.outbox.drain()

    # -- missions ------------------------------------------------------------------
    def upload_mission(self, items) -> tuple[int, str]:
        """A complete mission (the mission server's ``on_upload``, or a caller
        in process): (MAV_MISSION_RESULT, reason).  A vehicle flying the old
        mission holds where it is."""
        s, nav = self.state, self.navigator
        if not items:
            if s.mode is Mode.MISSION and s.armed:
                self.commander.enter_mode(Mode.HOLD, reason="mission cleared")
            nav.clear()
            return mavlink.MAV_MISSION_ACCEPTED, ""
        try:
            steps = nav.plan(items)
        except ValueError as exc:
            return mavlink.MAV_MISSION_ERROR, f"mission rejected: {exc}"  # said by the navigator
        if s.mode is Mode.MISSION and s.armed and nav.mission.t0 is not None:
            self.commander.enter_mode(Mode.HOLD, reason="new mission uploaded")
        nav.store(items, steps)
        return mavlink.MAV_MISSION_ACCEPTED, ""

    # -- parameters ----------------------------------------------------------------
    def _param_set(self, name: str, value) -> None:
        """A parameter changed: rebuild the configuration from the parameter
        server's copy.  Gains take effect at the next controller start (mode
        change or mission start), so a running loop is never bumped."""
        section = self.config.section
        config = AutopilotConfig.from_section(Section(self.params.config(), section.source, "", section.path))
        self.config = self.flight.config = self.recovery.config = config
        self.commander.settings = self.navigator.settings = config.runtime
        self.flight.ekf.configure_disturbance(config.estimator)

    def _param_rejected(self, name: str, reason: str) -> None:
        self.outbox.status(mavlink.MAV_SEVERITY_WARNING, f"{name} refused: {reason}"[:50])
