"""The autopilot's ground-station services over real UDP (issue #3, item 3):
parameters, missions, commands, arming checks, modes, TIMESYNC."""
import math
import time

import pytest

from uuv_core.mavlink.modes import Mode
from gcs_tools.vehicle_link import change_speed_item, helix_mission_items, waypoint_item
from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import HilSession

pytestmark = pytest.mark.hil


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    s = HilSession(tmp_path_factory.mktemp("protocol")).start()
    yield s
    s.stop()


def test_heartbeat_identity(session):
    hb = session.link.wait_heartbeat(5)
    assert hb.type == mavlink.MAV_TYPE_SUBMARINE
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4  # QGroundControl's PX4 plugin, MAVSDK's PX4 path
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert Mode.from_custom(hb.custom_mode) is not None


def test_autopilot_version_capabilities(session):
    link = session.link
    assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    version = link.wait_type("AUTOPILOT_VERSION", 2)
    assert version is not None
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
        assert version.capabilities & cap
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert version.flight_sw_version >> 8 >= (1 << 16) | (4 << 8) | 1  # QGroundControl: PX4 1.4.1 or later
    for msg_id, kind in ((mavlink.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
                         (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")):
        assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id) == 0
        reply = link.wait_type(kind, 2)
        assert reply is not None and reply.latitude == round(session.origin.latitude * 1e7)


def test_parameter_list_read_set_roundtrip(session):
    link = session.link
    params = link.param_list()
    assert len(params) > 20
    assert params["MPC_HORIZON"].value == 25 and params["CTL_TYPE"].value == 0  # INT32, byte-wise
    assert all(len(name) <= 16 for name in params)
    assert params["SMC_K1"].value == 50.0 and params["KIN_K"].value == 2.5
    assert {p.index for p in params.values()} == set(range(len(params)))
    set_to = link.param_set("SMC_LAMBDA", 0.6)
    assert set_to.value == pytest.approx(0.6)
    assert link.param_get("SMC_LAMBDA").value == pytest.approx(0.6)
    assert link.param_set("SMC_LAMBDA", 0.8).value == pytest.approx(0.8)


@pytest.mark.parametrize("name,bad", [("SMC_LAMBDA", math.nan), ("SMC_LAMBDA", math.inf), ("SMC_R", 1.5),
                                      ("FZY_DEAD_ZONE", 0.995), ("KIN_K", -1.0), ("CTL_TYPE", 7)])
def test_bad_parameter_is_refused_and_the_old_value_kept(session, name, bad):
    link = session.link
    old = link.param_get(name).value
    since = time.monotonic()
    answer = link.param_set(name, bad)
    assert answer.value == pytest.approx(old)
    assert link.param_get(name).value == pytest.approx(old)
    assert session.wait_statustext(f"{name} refused", 2.0, since) is not None


def test_controller_choice_is_a_parameter(session):
    link = session.link
    assert link.param_set("CTL_TYPE", 2).value == 2
    assert link.param_set("CTL_TYPE", 0).value == 0


def test_mission_upload_download_clear_roundtrip(session):
    link = session.link
    items = helix_mission_items(session.origin, duration=20.0)
    assert link.upload_mission(items) == mavlink.MAV_MISSION_ACCEPTED
    back = link.download_mission()
    assert len(back) == len(items)
    for a, b in zip(items, back):
        for field in ("seq", "frame", "command", "x", "y", "param1", "param2"):
            assert getattr(a, field) == getattr(b, field)
        assert a.z == pytest.approx(b.z, abs=1e-6)
    assert link.clear_mission() == mavlink.MAV_MISSION_ACCEPTED
    assert link.download_mission() == []


def test_unsupported_mission_item_is_refused_and_the_old_mission_kept(session):
    link = session.link
    good = helix_mission_items(session.origin, duration=10.0)
    assert link.upload_mission(good) == mavlink.MAV_MISSION_ACCEPTED
    bad = list(helix_mission_items(session.origin, duration=10.0))
    home = bad[3]  # a command no submarine mission flies
    bad[3] = mavlink.MAVLink_mission_item_int_message(1, 1, home.seq, home.frame, mavlink.MAV_CMD_DO_SET_HOME, 0, 1,
                                                      0, 0, 0, 0, home.x, home.y, home.z, 0)
    assert link.upload_mission(bad) == mavlink.MAV_MISSION_UNSUPPORTED
    nan = list(good)
    w = nan[2]
    nan[2] = waypoint_item(w.seq, w.x, w.y, math.nan)
    assert link.upload_mission(nan) == mavlink.MAV_MISSION_INVALID_PARAM7
    assert len(link.download_mission()) == len(good)


def test_impossible_mission_is_refused_with_a_reason(session):
    link = session.link
    lat, lon, _ = session.origin.to_global_int(0.0, 0.0, 0.0)
    # each item well formed, the mission impossible: its second waypoint 5 m above the water
    one = [waypoint_item(0, lat, lon, -5.0), change_speed_item(1, 1.0), waypoint_item(2, lat, lon + 100, 5.0)]
    since = time.monotonic()
    assert link.upload_mission(one) == mavlink.MAV_MISSION_ERROR
    assert session.wait_statustext("mission rejected", 2.0, since) is not None


def test_every_command_is_acknowledged(session):
    link = session.link
    assert link.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED  # unknown
    assert link.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED
    assert link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 500_000) == 0
    assert link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 500_000) == mavlink.MAV_RESULT_DENIED
    assert link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0) == 0
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 9, 9) == mavlink.MAV_RESULT_DENIED  # no such mode
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 7) == mavlink.MAV_RESULT_DENIED
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan) == mavlink.MAV_RESULT_DENIED
    # COMMAND_INT is answered as well
    link.send(mavlink.MAVLink_command_int_message(1, 1, 0, 31998, 0, 0, 0, 0, 0, 0, 0, 0, 0.0))
    ack = link.wait_type("COMMAND_ACK", 2, where=lambda m: m.command == 31998)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    # a command for another system gets no answer from us
    link.send(mavlink.MAVLink_command_long_message(42, 1, 31997, 0, 0, 0, 0, 0, 0, 0, 0))
    assert link.wait_type("COMMAND_ACK", 0.5, where=lambda m: m.command == 31997) is None


def test_timesync_answers_in_simulation_time(session):
    link = session.link
    link.send(mavlink.MAVLink_timesync_message(0, 123456789))
    reply = link.wait_type("TIMESYNC", 2, where=lambda m: m.ts1 == 123456789)
    assert reply is not None and reply.tc1 > 0


def test_modes_are_px4_numbered_and_settable(session):
    link = session.link
    assert link.set_mode(Mode.MANUAL) == 0
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and Mode.from_custom(m.custom_mode) is Mode.MANUAL, 3)
    assert hb is not None and (hb.custom_mode >> 16) & 0xFF == 1
    # SET_MODE message (no ACK in the protocol): hold = AUTO / LOITER (4, 3)
    link.send(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.HOLD.custom_mode))
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and Mode.from_custom(m.custom_mode) is Mode.HOLD, 3)
    assert hb is not None


def test_arming_refused_without_sensors(tmp_path):
    session = HilSession(tmp_path)
    session.start(sim=False)  # no simulator: no sensor data
    try:
        since = time.monotonic()
        assert session.link.arm(True) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert session.wait_statustext("arming refused: no sensor data", 2.0, since) is not None
        hb = session.link.wait_heartbeat(3)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        session.stop()


def test_arming_refused_before_the_ekf_converges(tmp_path):
    """A simulator whose acoustic positioning is off: the EKF never knows x, y."""
    sensors = tmp_path / "sensors.toml"
    from uuv_core.config import CONFIG_DIR
    text = (CONFIG_DIR / "sensors.toml").read_text().replace("[sensors.position]", "[sensors.position]\nenabled = false")
    sensors.write_text(text)
    sim_cfg = tmp_path / "sim.toml"
    sim_cfg.write_text((CONFIG_DIR / "sim.toml").read_text()
                       .replace('file = "sensors.toml"', f'file = "{sensors}"')
                       .replace('file = "falcon.toml"', f'file = "{CONFIG_DIR / "falcon.toml"}"')
                       .replace('origin = "site.toml"', f'origin = "{CONFIG_DIR / "site.toml"}"'))
    session = HilSession(tmp_path, sim_args=["--config", str(sim_cfg)]).start()
    try:
        time.sleep(1.0)  # sensors flowing, EKF without position fixes
        since = time.monotonic()
        assert session.link.arm(True) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert session.wait_statustext("arming refused: estimator not converged", 2.0, since) is not None
    finally:
        session.stop()


def test_manual_mode_drives_the_thrusters_from_manual_control(session):
    link = session.link
    assert link.set_mode(Mode.MANUAL) == 0
    session.arm_when_ready()
    try:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            link.send(mavlink.MAVLink_manual_control_message(1, 1000, 0, 500, 0, 0))  # full ahead, heave neutral
            time.sleep(0.05)
        link.drain_type("SERVO_OUTPUT_RAW")
        link.send(mavlink.MAVLink_manual_control_message(1, 1000, 0, 500, 0, 0))
        servo = session.link.wait_type("SERVO_OUTPUT_RAW", 2)
        forward = [getattr(servo, f"servo{i}_raw") for i in range(1, 6)]
        assert all(pwm > 1700 for pwm in forward[:4]) and forward[4] == 1500
        # pilot input stops: thrust back to zero after the manual timeout
        time.sleep(1.5)
        link.drain_type("SERVO_OUTPUT_RAW")
        servo = session.link.wait_type("SERVO_OUTPUT_RAW", 2)
        assert all(getattr(servo, f"servo{i}_raw") == 1500 for i in range(1, 6))
    finally:
        assert link.arm(False) == 0
        assert link.set_mode(Mode.HOLD) == 0


def test_listen_socket_answers_whoever_talks_to_it(tmp_path):
    from gcs_tools.processes import free_udp_port
    from gcs_tools.vehicle_link import VehicleLink

    port = free_udp_port()
    session = HilSession(tmp_path, autopilot_args=["--listen", f"127.0.0.1:{port}"]).start(sim=False)
    try:
        with VehicleLink(f"udpout:127.0.0.1:{port}") as client:  # sends first, like MAVSDK's udpout
            client.wait_heartbeat(5)
            assert client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    finally:
        session.stop()


def test_a_retransmitted_command_is_acknowledged_not_repeated(session):
    """COMMAND_LONG resent with confirmation > 0 (its ACK was lost): the same
    answer again, executed once (one 'mode ...' STATUSTEXT, not two)."""
    link = session.link
    assert link.set_mode(Mode.HOLD) == 0
    since = time.monotonic()
    main, sub = Mode.MANUAL.value
    for confirmation in (0, 1):
        link.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, confirmation,
                                                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                                                       0, 0, 0, 0))
        ack = link.wait_type("COMMAND_ACK", 2, where=lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == 0
    time.sleep(0.3)
    assert sum("mode manual" in t for t in session.statustexts(since)) == 1
    assert link.set_mode(Mode.HOLD) == 0
