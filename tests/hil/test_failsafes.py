"""Failsafes (issue #3, item 4; issue #5, dead peers): a dead simulator, a
dead autopilot, each restarted, a lost ground station.  Real processes,
killed with SIGKILL as a crash would."""
import math
import re
import time

import numpy as np
import pytest

from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.ctrl import CTRL_LAYOUT
from gcs_tools.vehicle_link import helix_mission_items
from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import HilSession

pytestmark = pytest.mark.hil


def _start_mission(session: HilSession) -> None:
    session.link.param_set("MIS_START", 1)  # the helix on the clock: under way at once
    assert session.link.upload_mission(helix_mission_items(session.origin)) == 0
    session.arm_when_ready()
    assert session.link.set_mode(Mode.MISSION) == 0
    assert session.wait_statustext("mission started", 10.0) is not None
    time.sleep(1.0)  # well into the helix


def test_killed_simulator_means_zero_thrust_within_a_second(tmp_path):
    with HilSession(tmp_path) as session:
        _start_mission(session)
        session.sim.kill()
        killed = time.monotonic()
        lost = session.wait_statustext("sensor stream lost", 3.0, since=killed)
        assert lost is not None and lost - killed < 1.0, f"reaction after {None if lost is None else lost - killed}"
        # the autopilot says CRITICAL and shows zero thrust (1500 us) ...
        critical = session.link.wait(lambda m: m.get_type() == "HEARTBEAT"
                                     and m.system_status == mavlink.MAV_STATE_CRITICAL, 2.0)
        assert critical is not None
        zero = session.link.wait(lambda m: m.get_type() == "SERVO_OUTPUT_RAW"
                                 and all(getattr(m, f"servo{i}_raw") == 1500 for i in range(1, 6)), 2.0)
        assert zero is not None
        # ... and keeps running and serving
        time.sleep(1.0)
        assert session.autopilot.poll() is None
        assert session.link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        print(f"sensor loss reported {lost - killed:.3f} s after the simulator was killed")


def test_killed_autopilot_means_zero_thrust_within_a_second(tmp_path):
    with HilSession(tmp_path) as session:
        _start_mission(session)
        session.autopilot.kill()
        killed = time.monotonic()
        deadline = killed + 3.0
        while time.monotonic() < deadline and "autopilot silent" not in session.sim_log():
            time.sleep(0.02)
        noticed = time.monotonic()
        assert "autopilot silent" in session.sim_log()
        assert noticed - killed < 1.0  # the simulator's 0.5 s timeout plus polling here
        match = re.search(r"autopilot silent for ([0-9.]+) s", session.sim_log())
        assert match and float(match.group(1)) <= 0.5 + 0.1
        assert session.sim.poll() is None  # still simulating, unpowered
        print(f"simulator went safe {noticed - killed:.3f} s after the autopilot was killed")


def test_ground_station_loss_triggers_the_configured_action(tmp_path):
    with HilSession(tmp_path) as session:
        link = session.link
        # two heartbeat periods (1 Hz): one heartbeat late on a loaded machine
        # must not trip the failsafe before the heartbeats stop (at 1 s, the
        # period itself, it could, just before they stopped, and stay tripped)
        timeout = 2.0
        assert link.param_set("FS_GCS_TOUT", timeout).value == pytest.approx(timeout)
        assert link.param_set("FS_GCS_ACT", 2).value == 2  # surface
        _start_mission(session)
        assert not [t for t in session.statustexts() if "ground station lost" in t], \
            "the failsafe tripped while the heartbeats ran"
        link.send_heartbeats = False
        stopped = time.monotonic()
        # a wall-clock wait, generous for a loaded machine (the whole suite on
        # two cores once saw nothing within timeout + 3 s)
        lost = session.wait_statustext("ground station lost: surface", timeout + 10.0, since=stopped)
        # the timeout runs from the last heartbeat sent, up to 1 s before
        # they stopped: never sooner than that
        assert lost is not None and lost - stopped > timeout - 1.0, lost
        hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and Mode.from_custom(m.custom_mode) is Mode.SURFACE, 3)
        assert hb is not None
        link.send_heartbeats = True
        assert session.wait_statustext("ground station link back", 4.0, since=lost) is not None


def _truth_ned(session: HilSession, msg) -> tuple[float, float, float]:
    return session.origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)


def _speed(msg) -> float:
    return math.sqrt(msg.vx ** 2 + msg.vy ** 2 + msg.vz ** 2) * 0.01


def _wait_log(session: HilSession, text: str, timeout: float, after: int = 0) -> float | None:
    """Wall time at which the simulator's console (beyond its first ``after``
    characters) showed ``text``, polled every 10 ms."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in session.sim_log()[after:]:
            return time.monotonic()
        time.sleep(0.01)
    return None


def test_restarted_simulator_is_recovered_in_hold(tmp_path):
    """Dead peer back: the autopilot goes safe within a second of the
    simulator's death (zero thrust, STATUSTEXT, CRITICAL), resumes lockstep
    with the restarted simulator, resets its estimator, and once it has
    converged holds the new vehicle where it is."""
    with HilSession(tmp_path) as session:
        _start_mission(session)
        session.sim.kill()
        killed = time.monotonic()
        lost = session.wait_statustext("sensor stream lost", 3.0, since=killed)
        assert lost is not None and lost - killed < 1.0, f"reaction after {None if lost is None else lost - killed}"
        critical = session.link.wait(lambda m: m.get_type() == "HEARTBEAT"
                                     and m.system_status == mavlink.MAV_STATE_CRITICAL, 2.0)
        zero = session.link.wait(lambda m: m.get_type() == "SERVO_OUTPUT_RAW"
                                 and all(getattr(m, f"servo{i}_raw") == 1500 for i in range(1, 6)), 2.0)
        assert critical is not None and zero is not None
        session.sim.wait(5)
        session.start_sim()  # the same port, simulation time from 0
        restarted = time.monotonic()
        back = session.wait_statustext("sensor stream back", 10.0, since=killed)
        assert back is not None
        assert session.wait_statustext("simulator restarted", 5.0, since=killed) is not None
        engaged = session.wait_statustext("estimator converged: control back", 5.0, since=back)
        assert engaged is not None, session.statustexts(since=killed)
        hb = session.link.wait(lambda m: m.get_type() == "HEARTBEAT" and Mode.from_custom(m.custom_mode) is Mode.HOLD
                               and m.system_status == mavlink.MAV_STATE_ACTIVE, 5.0)
        assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        time.sleep(2.0)  # lockstep again: the vehicle holds its restart pose (0, -10, 0, 0)
        truth = session.recorded("HIL_STATE_QUATERNION", since=engaged + 1.0)
        assert len(truth) > 10, "no truth relayed after the restart"
        span = (truth[-1].time_usec - truth[0].time_usec) * 1e-6
        assert span > 1.0  # the steps advance
        n, e, d = _truth_ned(session, truth[-1])
        assert abs(n) < 0.2 and abs(e + 10.0) < 0.2 and abs(d) < 0.2, (n, e, d)
        ctrl = session.recorded("DEBUG_FLOAT_ARRAY", since=engaged)
        applied = np.array([list(m.data)[CTRL_LAYOUT["T_applied"]] for m in ctrl])
        assert applied.size and np.all(np.isfinite(applied)) and np.max(np.abs(applied)) <= 1.0
        print(f"simulator killed: autopilot at zero thrust, CRITICAL {lost - killed:.3f} s later; restarted: "
              f"sensors back {back - restarted:.3f} s, control back (estimator converged, hold) "
              f"{engaged - restarted:.3f} s after its start; held within "
              f"{math.hypot(n, e + 10.0):.3f} m horizontally, {abs(d):.3f} m in depth")


def test_restarted_autopilot_resumes_lockstep_disarmed(tmp_path):
    """The other dead peer: the simulator goes safe within a second of the
    autopilot's death (zero thrust, freewheeling, said on its console), and a
    new autopilot -- another process, another port, disarmed -- takes up
    lockstep: the steps advance again, at zero thrust."""
    with HilSession(tmp_path) as session:
        _start_mission(session)
        before = session.recorded("HIL_STATE_QUATERNION")[-1]
        log_mark = len(session.sim_log())
        session.autopilot.kill()
        killed = time.monotonic()
        silent = _wait_log(session, "autopilot silent", 3.0, after=log_mark)
        assert silent is not None and silent - killed < 1.0, session.sim_log()[log_mark:]
        match = re.search(r"autopilot silent for ([0-9.]+) s: holding zero thrust", session.sim_log()[log_mark:])
        assert match and float(match.group(1)) <= 0.5 + 0.1
        session.autopilot.wait(5)
        time.sleep(1.0)  # the vehicle coasts, unpowered
        session.start_autopilot()
        started = time.monotonic()
        resumed = _wait_log(session, "lockstep resumed", 20.0, after=log_mark)
        assert resumed is not None, session.sim_log()[log_mark:]
        assert "autopilot now at" in session.sim_log()[log_mark:]  # followed to the new process's port
        heartbeat = session.link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.system_status in (
            mavlink.MAV_STATE_STANDBY, mavlink.MAV_STATE_BOOT), 10.0)
        assert heartbeat is not None and not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        time.sleep(1.5)  # lockstep with the new autopilot
        truth = session.recorded("HIL_STATE_QUATERNION", since=resumed)
        assert len(truth) > 10, "the new autopilot relays no truth"
        times = [m.time_usec for m in truth]
        assert times[-1] - times[0] > 1_000_000 and all(b >= a for a, b in zip(times, times[1:]))  # advancing
        # the simulator freewheeled in real time at zero thrust while no autopilot answered
        assert (truth[0].time_usec - before.time_usec) * 1e-6 > 0.5
        assert _speed(truth[0]) < 0.8 * _speed(before), (_speed(before), _speed(truth[0]))
        # disarmed: zero thrust, finite, shown as such
        ctrl = session.recorded("DEBUG_FLOAT_ARRAY", since=resumed)
        applied = np.array([list(m.data)[CTRL_LAYOUT["T_applied"]] for m in ctrl])
        assert applied.size and np.all(applied == 0.0)
        servo = session.recorded("SERVO_OUTPUT_RAW", since=resumed)
        assert servo and all(getattr(m, f"servo{i}_raw") == 1500 for m in servo for i in range(1, 6))
        assert session.sim.poll() is None
        print(f"autopilot killed: simulator at zero thrust (freewheeling) {silent - killed:.3f} s later "
              f"(its own count: {match.group(1)} s of silence); new autopilot: lockstep resumed "
              f"{resumed - started:.3f} s after its start (process start-up included); speed "
              f"{_speed(before):.2f} -> {_speed(truth[0]):.2f} m/s over the unpowered "
              f"{(truth[0].time_usec - before.time_usec) * 1e-6:.1f} s")
