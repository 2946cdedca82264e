"""uuv-gcs as a user runs it, against the real simulator and autopilot;
and MAVProxy, a ground station nobody here wrote (issue #4, items 3-4)."""
import subprocess
import time

import numpy as np
import pytest

from gcs_tools.flight_record import record_from_messages
from autopilot.reference import Helix

from tests.support.hil_harness import HilSession, MavproxyConsole, _env, free_udp_port, mavproxy_path, program

pytestmark = pytest.mark.hil


def gcs(*args, port=None, timeout=120, check=True):
    cmd = program("uuv-gcs", "gcs_tools")
    if port is not None:
        cmd += ["--connect", f"udpin:127.0.0.1:{port}"]
    done = subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=timeout, env=_env())
    if check:
        assert done.returncode == 0, done.stdout + done.stderr
    return done


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """Simulator + autopilot, which also sends to the port uuv-gcs listens on."""
    cli_port = free_udp_port()
    session = HilSession(tmp_path_factory.mktemp("gcs"), autopilot_args=["--gcs", f"127.0.0.1:{cli_port}"]).start()
    yield session, cli_port
    session.stop()


def test_help_explains_every_subcommand():
    out = gcs("--help").stdout
    for word in ("mission", "arm", "disarm", "mode", "start", "param", "log", "fly", "report", "demo"):
        assert word in out
    assert "--save" in gcs("mission", "helix", "--help").stdout
    assert "--max-rate" in gcs("view", "--help").stdout
    for bad in ("-1", "nan"):
        refused = gcs("view", "--max-rate", bad, check=False)
        assert refused.returncode == 2 and "--max-rate" in refused.stderr


def test_helix_save_writes_both_formats(tmp_path):
    gcs("mission", "helix", "--save", str(tmp_path / "helix"))
    plan = (tmp_path / "helix.plan").read_text()
    wpl = (tmp_path / "helix.waypoints").read_text()
    assert '"fileType": "Plan"' in plan
    assert wpl.startswith("QGC WPL 110") and len(wpl.splitlines()) == 1 + 102


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_saved_files_round_trip_through_the_vehicle_unchanged(vehicle, tmp_path, suffix):
    _, port = vehicle
    gcs("mission", "helix", "--save", str(tmp_path / "helix"))
    original = tmp_path / f"helix{suffix}"
    out = gcs("mission", "upload", str(original), port=port).stdout
    assert "MAV_MISSION_ACCEPTED" in out
    back = tmp_path / f"back{suffix}"
    gcs("mission", "download", str(back), port=port)
    assert back.read_bytes() == original.read_bytes()


def test_survey_plan_uploads(vehicle, tmp_path):
    """`mission survey` writes a QGroundControl Survey; `mission upload` expands it and the vehicle takes it."""
    _, port = vehicle
    gcs("mission", "survey", "--polygon", "0,0 0,30 20,30 20,0", "--spacing", "5", "--depth", "2",
        "--speed", "0.5", "--save", str(tmp_path / "box"))
    out = gcs("mission", "upload", str(tmp_path / "box.plan"), port=port).stdout
    assert "mission upload (13 items): MAV_MISSION_ACCEPTED" in out  # speed + 6 transects


def test_params_and_commands_from_the_command_line(vehicle):
    _, port = vehicle
    listing = gcs("param", "list", port=port).stdout
    assert "SMC_K1" in listing and "parameters" in listing
    assert "SMC_K1 = 50" in gcs("param", "get", "SMC_K1", port=port).stdout
    refused = gcs("param", "set", "SMC_R", "2.0", port=port, check=False)
    assert refused.returncode == 1 and "refused" in refused.stdout
    assert "mode: MAV_RESULT_ACCEPTED" in gcs("mode", "hold", port=port).stdout
    bad = gcs("mode", "warp", port=port, check=False)
    assert bad.returncode == 2 and "unknown mode" in bad.stderr


def test_mode_names_the_new_modes_and_sets_position(vehicle):
    """`uuv-gcs mode position` sets PX4's POSCTL (HEARTBEAT custom_mode
    0x00030000); `mode offboard` with no setpoint stream is refused with the
    vehicle's reason; the help names every mode."""
    from uuv_core.mavlink.modes import Mode

    session, port = vehicle
    usage = " ".join(gcs("mode", "--help").stdout.split())
    assert all(m.label in usage for m in Mode) and "poshold" in usage and "alt_hold" in usage
    start = time.monotonic()
    assert gcs("mode", "position", port=port).stdout == "mode: MAV_RESULT_ACCEPTED\n"
    deadline = time.monotonic() + 5.0  # the HEARTBEAT the vehicle sends at once on a mode change
    beats = []
    while time.monotonic() < deadline and not (beats and beats[-1].custom_mode == 0x00030000):
        time.sleep(0.05)
        beats = session.recorded("HEARTBEAT", since=start)
    refused = gcs("mode", "offboard", port=port, check=False)
    gcs("mode", "hold", port=port)
    assert beats and beats[-1].custom_mode == 0x00030000, [hex(b.custom_mode) for b in beats]
    assert refused.returncode == 1
    assert refused.stdout == ("mode: MAV_RESULT_TEMPORARILY_REJECTED\n"
                              "  vehicle says: offboard: no setpoint stream above 2 Hz\n"), refused.stdout


def test_goto_flies_to_a_local_point_and_holds(vehicle):
    """`uuv-gcs goto N E DEPTH --local --yaw DEG` (DO_REPOSITION as COMMAND_INT):
    the vehicle goes there and holds, judged on the simulator's truth."""
    from gcs_tools.flight_record import truth_pose

    session, port = vehicle
    refused = gcs("goto", "1", "2", "3", "--local", port=port, check=False)
    assert refused.returncode == 1 and "FAILED" in refused.stdout and "not armed" in refused.stdout
    assert gcs("goto", "1", "2", "-1", "--local", port=port, check=False).returncode == 2  # above the surface
    session.arm_when_ready()
    try:
        out = gcs("goto", "6", "-4", "3", "--local", "--yaw", "45", port=port).stdout
        assert "goto: MAV_RESULT_ACCEPTED" in out
        start = session.recorded("HIL_STATE_QUATERNION")[-1].time_usec
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            last = session.recorded("HIL_STATE_QUATERNION")[-1]
            if last.time_usec > start + 40e6:  # 40 s of simulation time
                break
            time.sleep(0.1)
        pose, _ = truth_pose(last, session.origin)
    finally:
        session.link.arm(False)
    assert np.linalg.norm(pose[:3] - [6.0, -4.0, 3.0]) < 0.15, pose
    assert abs(np.degrees(pose[3]) - 45.0) < 3.0, pose


def test_no_vehicle_is_a_clear_error():
    port = free_udp_port()
    done = gcs("--timeout", "1", "arm", port=port, check=False)
    assert done.returncode == 1 and "no HEARTBEAT" in done.stderr


@pytest.mark.skipif(mavproxy_path() is None, reason="MAVProxy not installed (pip install '.[test]')")
def test_mavproxy_flies_the_helix(tmp_path):
    """MAVProxy (from PyPI, driven through its console) downloads the
    parameters, loads the helix WPL file, arms, switches to the mission mode,
    and the vehicle tracks the helix."""
    gcs("mission", "helix", "--save", str(tmp_path / "helix"))
    mp_port = free_udp_port()
    session = HilSession(tmp_path, autopilot_args=["--gcs", f"127.0.0.1:{mp_port}"]).start()
    try:
        with MavproxyConsole(tmp_path, mp_port, "wp,param,mode,arm,cmdlong,misc") as mavproxy:
            time.sleep(4.0)  # MAVProxy connects and starts its modules
            mavproxy.say("param fetch", 4.0)
            mavproxy.say(f"wp load {tmp_path / 'helix.waypoints'}", 5.0)
            mavproxy.say("arm throttle", 2.0)
            start = time.monotonic()
            # MAVProxy's "mode MISSION" hands PX4's (base, main, sub) tuple to a
            # setter that takes a name, and fails; its own DO_SET_MODE with
            # PX4's numbers is what that setter means to send
            mavproxy.say("long DO_SET_MODE 1 4 4", 0.1)
            assert session.wait_statustext("mission started", 20.0, since=start - 2.0) is not None, \
                mavproxy.log()[-3000:]
            assert session.wait_statustext("mission complete", 240.0, since=start) is not None
    finally:
        messages = session.recorded("HIL_STATE_QUATERNION") + session.recorded("DEBUG_FLOAT_ARRAY")
        session.stop()
    log = (tmp_path / "mavproxy.log").read_text()
    assert "Received" in log and "parameters" in log  # "Received N parameters"
    assert "Loaded 102 waypoints" in log or "Sent all 102 waypoints" in log or "102" in log
    record = record_from_messages(messages, session.origin)
    helix = Helix()
    end = np.argmin(np.abs(record.t - 100.0))
    error = helix.sample(record.t[end]).p[:3] - record.p_true[end, :3]
    last = record.t >= record.t[-1] - 50
    desired = np.array([helix.sample(t).p[:3] for t in record.t[last]])
    rms = float(np.sqrt(np.mean(np.sum((desired - record.p_true[last, :3]) ** 2, axis=1))))
    print(f"MAVProxy flight: final error {np.round(error, 4)} m, RMS(last 50 s) {rms:.4f} m")
    assert np.all(np.abs(error) < 0.1) and rms < 0.15
