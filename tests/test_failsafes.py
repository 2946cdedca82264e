"""Failsafes (issue #3, item 4): a dead simulator, a dead autopilot, a lost
ground station.  Real processes, killed with SIGKILL as a crash would."""
import re
import time

import pytest

from autopilot.modes import Mode
from gcs_tools.vehicle_link import helix_mission_items
from uuv_core.mavlink_link import mavlink

from hil_harness import HilSession

pytestmark = pytest.mark.hil


def _start_mission(session: HilSession) -> None:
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
        assert link.param_set("FS_GCS_TOUT", 1.0).value == pytest.approx(1.0)
        assert link.param_set("FS_GCS_ACT", 2).value == 2  # surface
        _start_mission(session)
        link.send_heartbeats = False
        stopped = time.monotonic()
        lost = session.wait_statustext("ground station lost: surface", 4.0, since=stopped)
        # the timeout runs from the last heartbeat sent, up to 1 s before they stopped
        assert lost is not None and 0.0 < lost - stopped < 2.5
        hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and Mode.from_custom(m.custom_mode) is Mode.SURFACE, 3)
        assert hb is not None
        link.send_heartbeats = True
        assert session.wait_statustext("ground station link back", 4.0, since=lost) is not None


def test_restarted_simulator_is_recovered_in_hold(tmp_path):
    """Dead peer back: the autopilot resumes lockstep with a restarted
    simulator, resets its estimator and holds the vehicle where it is."""
    with HilSession(tmp_path) as session:
        _start_mission(session)
        session.sim.kill()
        killed = time.monotonic()
        assert session.wait_statustext("sensor stream lost", 3.0, since=killed) is not None
        session.sim.wait(5)
        session.start_sim()  # the same port, simulation time from 0
        back = session.wait_statustext("sensor stream back", 10.0, since=killed)
        assert back is not None
        assert session.wait_statustext("simulator restarted", 5.0, since=killed) is not None
        hb = session.link.wait(lambda m: m.get_type() == "HEARTBEAT" and Mode.from_custom(m.custom_mode) is Mode.HOLD
                               and m.system_status == mavlink.MAV_STATE_ACTIVE, 5.0)
        assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        time.sleep(2.0)  # lockstep again: the vehicle holds its restart pose (0, -10, 0, 0)
        truth = session.recorded("HIL_STATE_QUATERNION", since=back + 1.0)
        assert truth, "no truth relayed after the restart"
        n, e, d = session.origin.to_local(truth[-1].lat * 1e-7, truth[-1].lon * 1e-7, truth[-1].alt * 1e-3)
        assert abs(n) < 0.5 and abs(e + 10.0) < 0.5 and abs(d) < 0.5
