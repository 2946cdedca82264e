"""QGroundControl's flight-mode menu and joystick (PX4 firmware plugin),
replayed on the wire against the real simulator and autopilot.

What QGroundControl sends and how it decides that a mode change took follow
its source (tests/support/qgc_replay.py names the routines):

* the menu (``FlightModeIndicator.qml`` -> ``Vehicle::setFlightMode``) sends
  one SET_MODE -- the PX4 plugin has no DO_SET_MODE -- with the last
  HEARTBEAT's base_mode (SAFETY_ARMED kept) and the whole PX4 custom_mode;
  the menu shows the new mode when a HEARTBEAT carries it, which is the
  confirmation asserted here: HEARTBEAT.custom_mode equal to the mode asked
  for, Stabilized 0x00070000, Altitude 0x00020000, Position 0x00030000,
  Offboard 0x00060000;
* Offboard is taken only while SET_POSITION_TARGET_* come at more than 2 Hz
  (PX4's rule): refused without them (the mode stays Position), taken with a
  10 Hz SET_POSITION_TARGET_LOCAL_NED stream from the test's own pymavlink
  link holding where the vehicle is;
* the joystick (``Joystick::run`` / ``_handleAxis`` at the default 25 Hz
  "Message frequency", ``Vehicle::sendJoystickDataThreadSafe``): MANUAL_CONTROL
  x = pitch * 1000, y = roll * 1000, z = (throttle + 1) / 2 * 1000, r = yaw *
  1000, from calibrated sticks in [-1, 1].  In Position, throttle up rises,
  pitch forward goes ahead along the heading, yaw right turns clockwise
  (heading increasing), and centred sticks hold the position.

The vehicle starts 3 m deep in lockstep at most 5x real time.  The motions
are judged on the simulator's truth (HIL_STATE_QUATERNION at 20 Hz of
simulated time, relayed to the session's link), each stick held for a span
of *simulated* time (the truth's time_usec); nothing is asserted on the wall
clock.  The truth's position is quantised as HIL_STATE_QUATERNION carries it
(lat/lon in degE7: about 11 mm north, 8 mm east here; alt in mm), far below
the 0.15 m a hold is allowed.  QGroundControl's joystick sends on its wall clock, well inside the
autopilot's COM_RC_LOSS_T (1 s of the wall clock).
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from gcs_tools.flight_record import truth_pose
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from tests.support.hil_harness import HilSession, free_udp_port
from tests.support.qgc_replay import (PX4_MODE_VALUES, QGC_COMPONENT_ID, QGC_SYSTEM_ID, QgcReplay,
                                      flight_mode)

pytestmark = pytest.mark.hil

M = mavlink
#: lockstep that waits out a loaded machine, at most 5x real time, submerged at 3 m heading north
SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5", "--set", "initial.pose=[0.0, 0.0, 3.0, 0.0]"]
#: the truth at 20 Hz of simulated time for the session's link; no CTRL arrays
AUTOPILOT_ARGS = ["--set", "failsafe.sensor_timeout=10.0", "--set", "telemetry.HIL_STATE_QUATERNION=20.0",
                  "--set", "telemetry.DEBUG_FLOAT_ARRAY=0.0"]
#: the menu's names and the custom modes the HEARTBEAT must then carry (PX4's numbering)
MENU = {"Stabilized": Mode.STABILIZED, "Altitude": Mode.ALTITUDE, "Position": Mode.POSITION,
        "Offboard": Mode.OFFBOARD}
#: SET_POSITION_TARGET_LOCAL_NED: position and yaw used; velocity, acceleration, yaw rate ignored
POSITION_AND_YAW = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
#: the offboard computer's rate (wall clock; PX4 wants more than 2 Hz)
SETPOINT_RATE_HZ = 10.0
#: the base_mode bits QGroundControl reads (PX4FirmwarePlugin::flightMode, Vehicle::armed)
QGC_READS = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
#: centred sticks hold the position within this (m, on the truth)
HOLD_TOLERANCE = 0.15


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    port = free_udp_port()
    session = HilSession(tmp_path_factory.mktemp("qgc_joystick"), sim_args=SIM_ARGS,
                         autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]).start()
    yield session, port
    session.stop()


class SetpointStream:
    """SET_POSITION_TARGET_LOCAL_NED from the session's pymavlink link at
    ``rate_hz`` of the wall clock, the same setpoint each time: the pose the
    vehicle estimated when the stream started (LOCAL_POSITION_NED, ATTITUDE.yaw)."""

    def __init__(self, session: HilSession, rate_hz: float = SETPOINT_RATE_HZ):
        link = session.link
        local, attitude = link.latest("LOCAL_POSITION_NED"), link.latest("ATTITUDE")
        assert local is not None and attitude is not None, "no LOCAL_POSITION_NED / ATTITUDE from the autopilot"
        self.target = np.array([local.x, local.y, local.z, attitude.yaw])
        self.link, self.period = link, 1.0 / rate_hz
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="setpoints")
        self._thread.start()

    def _run(self) -> None:
        start = time.monotonic()
        x, y, z, yaw = (float(v) for v in self.target)
        while not self._stop.is_set():
            self.link.send(M.MAVLink_set_position_target_local_ned_message(
                int((time.monotonic() - start) * 1000), 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_AND_YAW,
                x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0))
            self.sent += 1
            self._stop.wait(self.period)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def latest_truth(session):
    truth = session.recorded("HIL_STATE_QUATERNION")
    return truth[-1] if truth else None


def sim_sleep(session, span: float, timeout: float = 60.0) -> tuple[int, int]:
    """Wait ``span`` s of simulated time (the truth's clock); (t0, t1) in us."""
    deadline = time.monotonic() + timeout
    start = None
    while time.monotonic() < deadline:
        now = latest_truth(session)
        if now is not None:
            if start is None:
                start = int(now.time_usec)
            elif int(now.time_usec) >= start + span * 1e6:
                return start, int(now.time_usec)
        time.sleep(0.02)
    raise AssertionError(f"{span} s of simulated time did not pass in {timeout} s (truth from {start})")


def poses(session, t0: int, t1: int) -> np.ndarray:
    """Truth poses [N, E, depth, psi] over [t0, t1] (us), heading unwrapped sample by sample."""
    truth = sorted({int(m.time_usec): m for m in session.recorded("HIL_STATE_QUATERNION")}.items())
    p = np.array([truth_pose(m, session.origin)[0] for t, m in truth if t0 <= t <= t1])
    p[:, 3] = np.unwrap(p[:, 3])
    return p


def spoken(qgc: QgcReplay, since: float = 0.0) -> list[tuple[int, str]]:
    """STATUSTEXTs QGroundControl shows and reads aloud (NOTICE or more severe)."""
    return [(sev, text) for sev, text in qgc.statustexts(since) if sev <= M.MAV_SEVERITY_NOTICE]


def ready_and_armed(qgc: QgcReplay) -> tuple[bool, int | None]:
    """The operator waits for the pre-arm check, then arms from QGroundControl."""
    ready = qgc.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                     timeout=60.0, since=0.0)
    assert ready is not None, "the vehicle never became ready to arm"
    return qgc.arm_and_validate(True)


def test_menu_sets_each_mode_as_the_heartbeat_confirms_and_offboard_only_with_setpoints(vehicle):
    """Stabilized, Altitude, Position from the menu, each shown by the next
    HEARTBEAT; Offboard refused without setpoints (still Position, 3 s of
    HEARTBEATs), taken with a 10 Hz setpoint stream and held on the setpoint;
    back to Position before the stream stops."""
    session, port = vehicle
    with QgcReplay(port) as qgc:
        assert qgc.wait_vehicle() is not None, "no autopilot HEARTBEAT"
        joystick = qgc.joystick()  # enabled, centred: QGC streams MANUAL_CONTROL from now on
        assert ready_and_armed(qgc) == (True, M.MAV_RESULT_ACCEPTED)

        confirmed = {}
        for name in ("Stabilized", "Altitude", "Position"):
            confirmed[name] = qgc.select_flight_mode(name)

        # Offboard with no setpoints: the menu keeps showing Position
        t_refused = time.monotonic()
        refused = qgc.select_flight_mode("Offboard", timeout=3.0)
        beats_refused = qgc.messages("HEARTBEAT", since=t_refused)
        acks_refused = [m for m in qgc.messages("COMMAND_ACK", since=t_refused) if m.command == M.MAV_CMD_DO_SET_MODE]

        # with a 10 Hz stream from the offboard computer (the test's link)
        stream = SetpointStream(session)
        try:
            time.sleep(1.0)  # > 2 setpoints inside PX4's 0.5 s window
            t_offboard = time.monotonic()
            offboard = qgc.select_flight_mode("Offboard")
            t0, t1 = sim_sleep(session, 10.0)
            beats_offboard = qgc.messages("HEARTBEAT", since=t_offboard)
            back = qgc.select_flight_mode("Position")
        finally:
            stream.close()
        after = qgc.heartbeat()
        speech = spoken(qgc)
        joystick.close()
        sent = [m for _, m in joystick.sent]

    for name, beat in confirmed.items():
        assert beat is not None, f"{name}: no HEARTBEAT showed it"
        print(f"menu {name}: HEARTBEAT custom_mode {beat.custom_mode:#010x} base_mode {beat.base_mode:#04x}")
        assert beat.custom_mode == MENU[name].custom_mode == PX4_MODE_VALUES[name]
        # what QGroundControl reads of base_mode: custom modes on, still armed (SET_MODE kept the armed bit)
        assert beat.base_mode & QGC_READS == QGC_READS

    print(f"Offboard without setpoints: {len(beats_refused)} HEARTBEATs, custom_mode "
          f"{sorted({b.custom_mode for b in beats_refused})}, COMMAND_ACK(DO_SET_MODE) "
          f"{[a.result for a in acks_refused]}")
    assert refused is None
    assert len(beats_refused) >= 2
    assert {b.custom_mode for b in beats_refused} == {Mode.POSITION.custom_mode}

    assert offboard is not None, "Offboard not taken with a 10 Hz setpoint stream"
    assert offboard.custom_mode == Mode.OFFBOARD.custom_mode == 0x00060000
    in_offboard = beats_offboard[beats_offboard.index(offboard):]
    assert {b.custom_mode for b in in_offboard} == {Mode.OFFBOARD.custom_mode}
    p = poses(session, t0, t1)
    error = np.linalg.norm(p[:, :3] - stream.target[:3], axis=1)
    print(f"Offboard on the setpoint {np.round(stream.target, 3)}: {stream.sent} setpoints, "
          f"max {error.max() * 1000:.1f} mm off over {(t1 - t0) * 1e-6:.1f} s")
    assert error.max() < HOLD_TOLERANCE
    assert back is not None and back.custom_mode == Mode.POSITION.custom_mode
    assert after.custom_mode == Mode.POSITION.custom_mode

    # QGroundControl's joystick: centred sticks, x y z r = 0 0 500 0, to the vehicle
    assert len(sent) > 20
    assert {(m.target, m.x, m.y, m.z, m.r, m.buttons, m.buttons2, m.enabled_extensions) for m in sent} == \
        {(1, 0, 0, 500, 0, 0, 0, 0)}
    # what QGroundControl shows and speaks: the refused Offboard's reason, nothing else
    assert speech == [(M.MAV_SEVERITY_WARNING, "offboard: no setpoint stream above 2 Hz")], speech


def test_offboard_refused_from_the_menu_is_answered_as_px4_answers_it(vehicle):
    """The menu's SET_MODE Offboard with no setpoint stream: PX4 acknowledges
    it as MAV_CMD_DO_SET_MODE with TEMPORARILY_REJECTED (QGroundControl has no
    command pending and only logs the ACK) and tells the operator why in a
    STATUSTEXT, which QGroundControl shows and speaks."""
    session, port = vehicle
    with QgcReplay(port) as qgc:
        assert qgc.wait_vehicle() is not None
        if flight_mode(qgc.heartbeat()) != "Position":
            assert qgc.select_flight_mode("Position") is not None
        time.sleep(1.0)  # no setpoint for longer than PX4's 0.5 s window
        t_refused = time.monotonic()
        refused = qgc.select_flight_mode("Offboard", timeout=3.0)
        acks = [m for m in qgc.messages("COMMAND_ACK", since=t_refused) if m.command == M.MAV_CMD_DO_SET_MODE]
        speech = spoken(qgc, t_refused)
    print(f"COMMAND_ACK(DO_SET_MODE) {[(a.result, a.target_system) for a in acks]}, said {speech}")
    assert refused is None
    assert [(a.result, a.target_system, a.target_component) for a in acks] == \
        [(M.MAV_RESULT_TEMPORARILY_REJECTED, QGC_SYSTEM_ID, QGC_COMPONENT_ID)]
    assert len(speech) == 1 and speech[0][0] <= M.MAV_SEVERITY_WARNING and "offboard" in speech[0][1].lower(), speech


def test_joystick_in_position_moves_the_vehicle_the_right_way(vehicle):
    """Position from the menu, then QGroundControl's sticks, each held for a
    span of simulated time with centred spans between: centred holds, throttle
    up rises, pitch forward goes ahead, yaw right turns clockwise, centred
    again holds where the sticks left the vehicle."""
    session, port = vehicle
    spans: dict[str, tuple[int, int]] = {}
    with QgcReplay(port) as qgc:
        assert qgc.wait_vehicle() is not None
        joystick = qgc.joystick()
        armed = qgc.arm_and_validate(True) if qgc.armed() else ready_and_armed(qgc)
        assert armed[0], armed
        position = qgc.select_flight_mode("Position")
        assert position is not None and position.custom_mode == 0x00030000
        sim_sleep(session, 3.0)  # whatever the last test left, settled

        plan = [("centred", {}, 5.0), ("up", {"throttle": 1.0}, 4.0), ("settle_up", {}, 4.0),
                ("forward", {"pitch": 1.0}, 4.0), ("settle_forward", {}, 4.0),
                ("clockwise", {"yaw": 1.0}, 4.0), ("settle_clockwise", {}, 4.0), ("held", {}, 5.0)]
        axes: dict[str, set] = {}
        for name, sticks, span in plan:
            joystick.set(**sticks)
            t_wall = time.monotonic()
            spans[name] = sim_sleep(session, span)
            axes[name] = {(m.x, m.y, m.z, m.r) for t, m in joystick.sent if t > t_wall + 0.1}
        joystick.set()
        modes = {flight_mode(b) for b in qgc.messages("HEARTBEAT", since=0.0)[-5:]}
        sent = joystick.sent[:]
        joystick.close()

    wall = sent[-1][0] - sent[0][0]
    print(f"\njoystick: {len(sent)} MANUAL_CONTROL in {wall:.1f} s of wall time ({(len(sent) - 1) / wall:.1f} Hz)")
    # what QGroundControl sent for each stick (x pitch, y roll, z thrust, r yaw)
    assert axes["centred"] == axes["held"] == {(0, 0, 500, 0)}
    assert axes["up"] == {(0, 0, 1000, 0)}
    assert axes["forward"] == {(1000, 0, 500, 0)}
    assert axes["clockwise"] == {(0, 0, 500, 1000)}
    assert modes == {"Position"}

    report = {}
    for name in spans:
        p = poses(session, *spans[name])
        d = p[-1] - p[0]
        psi0 = p[0, 3]
        ahead = d[0] * math.cos(psi0) + d[1] * math.sin(psi0)
        aside = -d[0] * math.sin(psi0) + d[1] * math.cos(psi0)
        spread = float(np.max(np.linalg.norm(p[:, :3] - p[0, :3], axis=1)))
        report[name] = (ahead, aside, d[2], math.degrees(d[3]), spread)
        print(f"{name:16s} {(spans[name][1] - spans[name][0]) * 1e-6:4.1f} s from [{p[0, 0]:+.2f} {p[0, 1]:+.2f} "
              f"{p[0, 2]:.2f} m {math.degrees(psi0):+6.1f} deg]: ahead {ahead:+.3f} aside {aside:+.3f} "
              f"ddepth {d[2]:+.3f} m dpsi {math.degrees(d[3]):+6.1f} deg, at most {spread * 1000:.1f} mm off the start")

    # centred: held, before and after the sticks moved
    for name in ("centred", "held"):
        ahead, aside, ddepth, dpsi, spread = report[name]
        assert spread < HOLD_TOLERANCE, (name, spread)
        assert abs(dpsi) < 2.0, (name, dpsi)
    # throttle up: rises, holding the horizontal position and heading
    ahead, aside, ddepth, dpsi, spread = report["up"]
    assert ddepth < -0.5, ddepth
    assert math.hypot(ahead, aside) < HOLD_TOLERANCE and abs(dpsi) < 2.0, (ahead, aside, dpsi)
    # pitch forward: ahead along the heading, hardly aside, level and straight
    ahead, aside, ddepth, dpsi, spread = report["forward"]
    assert ahead > 0.8 and abs(aside) < 0.05 * ahead, (ahead, aside)
    assert abs(ddepth) < HOLD_TOLERANCE and abs(dpsi) < 2.0, (ddepth, dpsi)
    # yaw right: clockwise seen from above, the heading increasing, on the spot
    ahead, aside, ddepth, dpsi, spread = report["clockwise"]
    assert dpsi > 60.0, dpsi
    assert spread < HOLD_TOLERANCE and abs(ddepth) < HOLD_TOLERANCE, (spread, ddepth)
