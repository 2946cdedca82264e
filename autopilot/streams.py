"""The telemetry streams: what is due when, built from the vehicle's state.

Rates are in *simulation* seconds, so a log holds the same messages per
simulated second at any lockstep speed; SET_MESSAGE_INTERVAL edits them and
REQUEST_MESSAGE asks for one message now.  The builders are the pure
functions of :mod:`autopilot.telemetry`.
"""
from __future__ import annotations

import time

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.protocol import ID_STREAMS

from . import telemetry, version
from .flight_control import FlightControl
from .navigator import Navigator
from .sim_link import SimLink
from .vehicle_state import Outbox, VehicleState


class StreamScheduler:
    """Per-message intervals in simulation seconds; SET_MESSAGE_INTERVAL edits them."""

    def __init__(self, rates_hz: dict[str, float]):
        self.default_interval = {name: (1.0 / rate if rate > 0 else None) for name, rate in rates_hz.items()}
        self.interval = dict(self.default_interval)
        self._next: dict[str, float] = {}

    def set_interval(self, name: str, interval_s: float | None) -> None:
        """None disables the stream; a negative value restores the default."""
        if interval_s is not None and interval_s < 0:
            interval_s = self.default_interval.get(name)
        self.interval[name] = interval_s
        self._next.pop(name, None)

    def due(self, t: float) -> list[str]:
        names = []
        for name, interval in self.interval.items():
            if interval is None:
                continue
            nxt = self._next.get(name)
            if nxt is None or t + 1e-9 >= nxt or t < nxt - 2 * interval:
                names.append(name)
                base = t if nxt is None or t < nxt - 2 * interval or t >= nxt + interval else nxt
                self._next[name] = base + interval
        return names

    def reset(self) -> None:
        self._next.clear()


class Telemetry:
    """The vehicle's streams to the ground stations."""

    def __init__(self, rates_hz: dict[str, float], origin: Origin, state: VehicleState, outbox: Outbox,
                 flight: FlightControl, navigator: Navigator, sim: SimLink, system_status, armable, uid: int):
        self.streams = StreamScheduler(rates_hz)
        #: the step times whose truth is due and has not arrived yet
        self._wanted: set[int] = set()
        self.origin = origin
        self.state = state
        self.outbox = outbox
        self.flight = flight
        self.navigator = navigator
        self.sim = sim
        self.system_status = system_status
        #: () -> bool: arming would pass its checks now
        self.armable = armable
        self.uid = uid
        #: the wall clock SYSTEM_TIME reports (Unix seconds)
        self.wall = time.time
        #: message id -> builder of the messages other modules serve on MAV_CMD_REQUEST_MESSAGE
        #: (COMPONENT_METADATA, COMPONENT_INFORMATION: autopilot.component_metadata)
        self.requestable: dict = {}

    def snapshot(self) -> telemetry.Snapshot:
        s, ekf = self.state, self.flight.ekf
        return telemetry.Snapshot(
            time_usec=s.time_usec, armed=s.armed, mode=s.mode, system_status=self.system_status(),
            p=ekf.p, v=ekf.v, P=ekf.P, T_applied=s.T_applied, T_demand=s.T_demand,
            v_c=s.v_c, p_ref=s.p_ref, v_ref_world=s.v_ref_world, mission_time=self.navigator.mission_time(),
            controller_us=s.controller_us, sensors_healthy=not s.sensors_lost,
            estimator_us=s.estimator_us, autopilot_us=s.autopilot_us, mode_flags=s.mode_flags,
            estimate_converged=bool(ekf.converged), armable=self.armable(),
            p_mission=s.p_mission, path_lag=s.path_lag, disturbance=ekf.disturbance,
            supply_voltage=self.navigator.settings.supply_voltage)

    def heartbeat(self) -> None:
        self.outbox.to_gcs(telemetry.heartbeat(self.snapshot()))

    def safe_state(self) -> None:
        """HEARTBEAT, SYS_STATUS and SERVO_OUTPUT_RAW now (no control step drives the streams)."""
        snap = self.snapshot()
        self.outbox.to_gcs(telemetry.heartbeat(snap))
        self.outbox.to_gcs(telemetry.sys_status(snap))
        self.outbox.to_gcs(telemetry.servo_output_raw(snap))

    def stream(self) -> None:
        """The streams due at the current simulation time.  The truth is due
        by the step's time, as every stream is, so it stays in step with
        CTRL at any rates; the truth of this step comes after the step (with
        the next one, docs/hil_protocol.md), so it is relayed when it arrives
        (:meth:`relay_truth`), unless it is already here."""
        due = self.streams.due(self.state.sim_time)
        if not due:
            return
        snap = self.snapshot()
        for name in due:
            if name == "HIL_STATE_QUATERNION":
                self._truth_of_step(self.state.time_usec)
            else:
                self.send(name, snap)

    def _truth_of_step(self, time_usec: int) -> None:
        truth = self.sim.truth
        if truth is not None and truth.time_usec == time_usec:
            self.send("HIL_STATE_QUATERNION")  # a simulator that sends the truth before the tick
        elif truth is None and self.sim.current is not None:
            self.outbox.to_gcs(self.sim.current.message)  # a current without a truth: relayed at its rate
        else:
            self._wanted.add(time_usec)

    def relay_truth(self) -> None:
        """The simulator's truth has arrived: relay it (with the true current,
        which comes just before it) if its step wanted it."""
        time_usec = self.sim.truth.time_usec
        if time_usec in self._wanted:
            self.send("HIL_STATE_QUATERNION")
        # a step's truth comes once, right after it (a resend repeats it): older wishes are void
        self._wanted = {t for t in self._wanted if t > time_usec}

    def reset(self) -> None:
        """Start the streams again (a new simulator)."""
        self.streams.reset()
        self._wanted.clear()

    def send(self, name: str, snap: telemetry.Snapshot | None = None) -> None:
        if name == "HIL_STATE_QUATERNION":
            if self.sim.truth is not None:
                self.outbox.to_gcs(self.sim.truth.message)
            if self.sim.current is not None:
                self.outbox.to_gcs(self.sim.current.message)
            return
        snap = self.snapshot() if snap is None else snap
        if name == "MISSION_CURRENT":
            self.navigator.send_current()
            return
        if name == "HOME_POSITION":
            self.outbox.to_gcs(telemetry.home_position(self.origin, self.state.time_usec))
            return
        if name == "FENCE_STATUS":
            self.outbox.to_gcs(self.navigator.fence.status_message())
            return
        builder = {
            "SYS_STATUS": telemetry.sys_status, "ATTITUDE": telemetry.attitude,
            "LOCAL_POSITION_NED": telemetry.local_position_ned,
            "GLOBAL_POSITION_INT": lambda s: telemetry.global_position_int(s, self.origin),
            "VFR_HUD": lambda s: telemetry.vfr_hud(s, self.origin), "SERVO_OUTPUT_RAW": telemetry.servo_output_raw,
            "POSITION_TARGET_LOCAL_NED": telemetry.position_target_local_ned, "ODOMETRY": telemetry.odometry,
            "DEBUG_FLOAT_ARRAY": telemetry.ctrl_array, "EXTENDED_SYS_STATE": telemetry.extended_sys_state,
            "ATTITUDE_QUATERNION": telemetry.attitude_quaternion, "BATTERY_STATUS": telemetry.battery_status,
            "POWER_STATUS": telemetry.power_status,
            "SYSTEM_TIME": lambda s: telemetry.system_time(s, int(self.wall() * 1e6)),
        }[name]
        msg = builder(snap)
        if msg is not None:
            self.outbox.to_gcs(msg)

    def set_interval(self, msg_id: int, interval_us: float) -> tuple[int, str]:
        """MAV_CMD_SET_MESSAGE_INTERVAL for a validated message id."""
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

    def request(self, msg_id: int) -> tuple[int, str]:
        """MAV_CMD_REQUEST_MESSAGE for a validated message id."""
        s = self.state
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.outbox.to_gcs(telemetry.autopilot_version(self.uid, version.git_hash(), version.software_version()))
        elif msg_id == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            self.outbox.to_gcs(telemetry.gps_global_origin(self.origin, s.time_usec))
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.heartbeat()
        elif msg_id == mavlink.MAVLINK_MSG_ID_PROTOCOL_VERSION:
            self.outbox.to_gcs(telemetry.protocol_version())
        elif msg_id in ID_STREAMS:
            self.send(ID_STREAMS[msg_id])
        elif msg_id in self.requestable:
            self.outbox.to_gcs(self.requestable[msg_id]())
        else:
            return mavlink.MAV_RESULT_DENIED, f"request message: message {msg_id} is not available"
        return mavlink.MAV_RESULT_ACCEPTED, ""
