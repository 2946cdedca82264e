"""QGroundControl (PX4 firmware plugin) replayed on the wire against the real
simulator and autopilot: its connect sequence, a plan upload, Start Mission,
the flight to the end of the paper's helix, Return; and Pause / Continue.

What QGroundControl sends, and what it checks of each answer, follow its
source (tests/support/qgc_replay.py says which routine each step is).  The
vehicle must give every answer QGroundControl accepts, and speak (STATUSTEXT
at NOTICE or above, which QGroundControl reads aloud) only when the operator
must hear something.
"""
from __future__ import annotations

import json
import subprocess
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from autopilot.parameters import INT32, autopilot_parameters
from uuv_core.helix import HelixPath
from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import HilSession, _env, free_udp_port, program
from tests.support.qgc_replay import (AVAILABLE_MODES, COMPONENT_INFORMATION, COMPONENT_METADATA,
                                      QgcComponentInformation, QgcReplay, firmware_version, flight_mode,
                                      plan_mission_items)

pytestmark = pytest.mark.hil

ROOT = Path(__file__).resolve().parents[2]
M = mavlink
#: lockstep waits out a loaded machine's scheduling stalls instead of
#: freewheeling after 0.5 s (the failsafes are not what is tested here)
SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0"]
#: the logging streams (truth and controller internals, 50 Hz of simulated
#: time each) are off: QGroundControl does not read them
OVERRIDES = {("failsafe", "sensor_timeout"): 10.0, ("telemetry", "HIL_STATE_QUATERNION"): 0.0,
             ("telemetry", "DEBUG_FLOAT_ARRAY"): 0.0}
AUTOPILOT_ARGS = [arg for (section, key), value in OVERRIDES.items() for arg in ("--set", f"{section}.{key}={value}")]
#: what QGroundControl needs of AUTOPILOT_VERSION.capabilities
CAPABILITIES = {"MAVLINK2": M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, "MISSION_INT": M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                "COMMAND_INT": M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                "PARAM_ENCODE_BYTEWISE": M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                "MISSION_FENCE": M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                "MISSION_RALLY": M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY}
NAKS = {M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_FAILED, M.MAV_RESULT_TEMPORARILY_REJECTED}


def start_vehicle(workdir: Path) -> tuple[HilSession, int]:
    port = free_udp_port()
    session = HilSession(workdir, sim_args=SIM_ARGS,
                         autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]).start()
    return session, port


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    session, port = start_vehicle(tmp_path_factory.mktemp("qgc"))
    yield session, port
    session.stop()


def expected_parameters() -> dict:
    config = tomllib.loads((ROOT / "configs" / "autopilot.toml").read_text())
    for (section, key), value in OVERRIDES.items():
        config[section][key] = value
    return config, {d.name: d for d in autopilot_parameters(config)}


def spoken(qgc: QgcReplay, since: float = 0.0) -> list[tuple[int, str]]:
    """STATUSTEXTs QGroundControl reads aloud (severity NOTICE or more severe)."""
    return [(sev, text) for sev, text in qgc.statustexts(since) if sev <= M.MAV_SEVERITY_NOTICE]


def initial_connect(qgc: QgcReplay) -> dict:
    """InitialConnectStateMachine, in its order; every answer recorded."""
    seen: dict = {"heartbeat": qgc.wait_vehicle()}
    assert seen["heartbeat"] is not None, "no autopilot HEARTBEAT"
    seen["autopilot_version"] = qgc.request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    caps = seen["autopilot_version"][1].capabilities if seen["autopilot_version"][1] is not None else 0
    # PROTOCOL_VERSION is asked for only of a MAVLink 2 vehicle; failing, QGC assumes version 1
    seen["protocol_version"] = (qgc.request_message(M.MAVLINK_MSG_ID_PROTOCOL_VERSION)
                                if caps & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 else (None, None))
    proto = seen["protocol_version"][1]
    max_proto = proto.max_version if proto is not None else 100
    # ComponentInformationManager: COMPONENT_METADATA, falling back to COMPONENT_INFORMATION
    seen["component_metadata"] = qgc.request_message(COMPONENT_METADATA)
    if seen["component_metadata"][0] != M.MAV_RESULT_ACCEPTED:
        seen["component_information"] = qgc.request_message(COMPONENT_INFORMATION)
    # StandardModes (daily builds): AVAILABLE_MODES one index at a time, from 1
    seen["available_modes"] = qgc.request_message(AVAILABLE_MODES, 1.0)
    seen["parameters"] = qgc.load_parameters()
    seen["mission"] = qgc.download(M.MAV_MISSION_TYPE_MISSION)
    seen["fence_supported"] = bool(caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE) and max_proto >= 200
    seen["rally_supported"] = bool(caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY) and max_proto >= 200
    if seen["fence_supported"]:
        seen["fence"] = qgc.download(M.MAV_MISSION_TYPE_FENCE)
    if seen["rally_supported"]:
        seen["rally"] = qgc.download(M.MAV_MISSION_TYPE_RALLY)
    return seen


def test_connect_sequence_gets_every_answer_qgc_checks(vehicle):
    session, port = vehicle
    origin = session.origin
    config, table = expected_parameters()
    with QgcReplay(port) as qgc:
        seen = initial_connect(qgc)
        home = qgc.wait("HOME_POSITION", timeout=10.0, since=0.0)
        landed = qgc.wait("EXTENDED_SYS_STATE", timeout=10.0, since=0.0)
        current = qgc.wait("MISSION_CURRENT", timeout=10.0, since=0.0)
        connect_speech = spoken(qgc)

        # parameter editing: MPC_HORIZON 30 written byte-wise, confirmed with the same bits, and put back
        to_30 = qgc.set_parameter("MPC_HORIZON", 30, M.MAV_PARAM_TYPE_INT32)
        back = qgc.set_parameter("MPC_HORIZON", 25, M.MAV_PARAM_TYPE_INT32)
        reread = qgc.load_parameters()["MPC_HORIZON"].value
        speech = spoken(qgc)

    # HEARTBEAT: a PX4 submarine, component 1, custom modes, a mode QGC names
    hb = seen["heartbeat"]
    assert (hb.autopilot, hb.type, hb.get_srcComponent()) == (M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_SUBMARINE, 1)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & (M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_HIL_ENABLED)
    assert hb.custom_mode & 0xFFFF == 0 and flight_mode(hb) == "Hold"

    # AUTOPILOT_VERSION: the capabilities QGC uses, a version with no popup
    result, version = seen["autopilot_version"]
    assert result == M.MAV_RESULT_ACCEPTED and version is not None
    missing = [name for name, bit in CAPABILITIES.items() if not version.capabilities & bit]
    assert not missing, f"AUTOPILOT_VERSION lacks {missing}"
    assert not version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    major, minor, patch, kind = firmware_version(version.flight_sw_version)
    assert (major, minor, patch) >= (1, 4, 1) and kind == M.FIRMWARE_VERSION_TYPE_OFFICIAL
    assert version.uid != 0
    print(f"AUTOPILOT_VERSION: PX4 {major}.{minor}.{patch}, capabilities {version.capabilities:#x}")

    # PROTOCOL_VERSION 200: MAVLink 2, fence and rally usable
    result, proto = seen["protocol_version"]
    assert result == M.MAV_RESULT_ACCEPTED and proto is not None
    assert proto.version == 200 and proto.min_version <= 200 <= proto.max_version

    # probes for what the vehicle has not: answered, refused quietly (or served)
    for name in ("component_metadata", "component_information", "available_modes"):
        if name in seen:
            result, message = seen[name]
            assert result in NAKS or (result == M.MAV_RESULT_ACCEPTED and message is not None), (name, result)

    # parameters read through mavlink_param_union_t: the configured values
    params = seen["parameters"]
    assert set(params) == set(table)
    assert params["MPC_HORIZON"].value == config["mpc"]["horizon_steps"] == 25
    assert params["CTL_TYPE"].value == 0 and config["control"]["controller"] == "fbstt"
    assert params["FS_GCS_ACT"].value == 1 and config["failsafe"]["gcs_action"] == "hold"
    for name, p in params.items():
        want = table[name]
        assert p.param_type == (INT32 if want.type == INT32 else M.MAV_PARAM_TYPE_REAL32), name
        if p.param_type == INT32:
            assert p.value == want.default, (name, p.value, want.default)
        else:
            assert p.value == pytest.approx(want.default, rel=1e-6), name
    # PX4 setup pages: airframe, no RC, sensors with device ids (Sensors shown: HIL flag off)
    assert params["SYS_AUTOSTART"].value != 0 and params["COM_RC_IN_MODE"].value == 1
    assert all(params[n].value != 0 for n in ("CAL_GYRO0_ID", "CAL_ACC0_ID", "CAL_MAG0_ID"))

    # plans: nothing on a fresh vehicle; fence and rally supported and empty
    assert seen["mission"] == []
    assert seen["fence_supported"] and seen["rally_supported"]
    assert seen["fence"] == [] and seen["rally"] == []

    # streamed state QGC reads: home at the origin, on the ground, no mission
    assert home is not None, "no HOME_POSITION streamed"
    assert (home.latitude, home.longitude) == (round(origin.latitude * 1e7), round(origin.longitude * 1e7))
    assert home.altitude == round(origin.altitude * 1000)
    assert landed is not None and landed.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert current is not None and current.mission_state == M.MISSION_STATE_NO_MISSION

    assert connect_speech == [], f"QGC would read out: {connect_speech}"

    assert to_30 is not None, "PARAM_SET MPC_HORIZON 30 not confirmed by a byte-wise PARAM_VALUE"
    assert back is not None and reread == 25
    assert speech == [], f"QGC would read out: {speech}"


def test_plan_upload_start_mission_fly_and_return(vehicle, tmp_path):
    """The helix plan as QGC uploads it to PX4, Start Mission, the flight to
    the last item, Return (the vehicle rises), Disarm."""
    session, port = vehicle
    origin = session.origin
    subprocess.run(program("uuv-gcs", "gcs_tools") + ["mission", "helix", "--save", str(tmp_path / "helix")],
                   check=True, capture_output=True, timeout=60, env=_env())
    items = plan_mission_items(tmp_path / "helix.plan")
    assert len(items) == 102
    waypoints = [m.seq for m in items if m.command == M.MAV_CMD_NAV_WAYPOINT]
    p_end = HelixPath().pose(100.0)[0]

    with QgcReplay(port) as qgc:
        initial_connect(qgc)
        start = qgc.received[0][0]
        # Plan view "Upload": mission, then the (empty) fence and rally lists
        upload = qgc.upload(items, M.MAV_MISSION_TYPE_MISSION)
        fence = qgc.upload([], M.MAV_MISSION_TYPE_FENCE)
        rally = qgc.upload([], M.MAV_MISSION_TYPE_RALLY)
        stored = qgc.download(M.MAV_MISSION_TYPE_MISSION)
        t_uploaded = time.monotonic()

        # the operator waits for the vehicle to be ready (SYS_STATUS pre-arm check healthy)
        ready = qgc.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                         timeout=60.0)
        before = qgc.wait("EXTENDED_SYS_STATE", timeout=10.0)
        t_start = time.monotonic()
        start_mission = qgc.start_mission()
        in_air = qgc.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 10.0,
                          since=t_start)
        last = qgc.wait("MISSION_ITEM_REACHED", lambda m: m.seq == waypoints[-1], 180.0, since=t_start)
        t_last = qgc.timed("MISSION_ITEM_REACHED", since=t_start)[-1][0] if last is not None else None
        complete = qgc.wait("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_COMPLETE, 10.0,
                            since=t_start)
        hold = qgc.wait("HEARTBEAT", lambda m: flight_mode(m) == "Hold", 5.0, since=t_last or t_start)
        t_hold = time.monotonic()

        # Return: SET_MODE AUTO.RTL, confirmed by HEARTBEAT; the vehicle rises
        depth0 = -qgc.wait("GLOBAL_POSITION_INT", timeout=5.0).relative_alt * 1e-3
        t_return = time.monotonic()
        returned = qgc.set_flight_mode("Return")
        risen = qgc.wait("GLOBAL_POSITION_INT", lambda m: -m.relative_alt * 1e-3 < depth0 - 0.3, 30.0,
                         since=t_return)
        landing = qgc.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING, 10.0,
                           since=t_return)
        t_disarm = time.monotonic()
        disarmed = qgc.arm_and_validate(False)
        on_ground = qgc.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 10.0,
                             since=t_disarm)
        timeline = qgc.received[:]
        speech = spoken(qgc, start)
    print(f"QGC replay: connect and plan upload {t_uploaded - start:.1f} s, helix {t_last - t_start:.1f} s, "
          f"in all {time.monotonic() - start:.1f} s wall")

    # the plan as PX4 takes it from QGC: every item requested (a repeated request is answered again), accepted;
    # fence and rally (empty) accepted
    assert upload[0] == M.MAV_MISSION_ACCEPTED and sorted(set(upload[1])) == list(range(102))
    assert fence == (M.MAV_MISSION_ACCEPTED, []) and rally == (M.MAV_MISSION_ACCEPTED, [])
    assert len(stored) == 102
    for sent, back in zip(items, stored):
        frame = {M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL,
                 M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT}.get(back.frame, back.frame)
        assert (frame, back.command, back.x, back.y, back.autocontinue) == \
            (sent.frame, sent.command, sent.x, sent.y, sent.autocontinue), sent.seq
        assert np.allclose([back.param1, back.param2, back.param3, back.param4, back.z],
                           [sent.param1, sent.param2, sent.param3, sent.param4, sent.z], equal_nan=True), sent.seq

    # Start Mission shown (a plan, not flying), then Mission mode on the first try and arming within 1 s
    assert ready is not None, "the vehicle never became ready to arm"
    assert before is not None and before.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert start_mission == (1, True, M.MAV_RESULT_ACCEPTED), \
        f"Start Mission (Mission-mode try, armed in 1 s, arm ACK): {start_mission}"
    # flying (IN_AIR): QGC now shows Return and Pause
    assert in_air is not None

    # the flight: armed in Mission mode throughout, MISSION_CURRENT active and moving forward, every waypoint reached
    assert last is not None, "the last waypoint was never reached"
    beats = [m for t, m in timeline if m.get_type() == "HEARTBEAT" and qgc.from_vehicle(m) and t_start < t < t_last]
    # (Mission mode is set first, disarmed, then the vehicle is armed)
    in_mission = beats[next(i for i, m in enumerate(beats) if flight_mode(m) == "Mission"):]
    armed = in_mission[next(i for i, m in enumerate(in_mission) if m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED):]
    assert {flight_mode(m) for m in in_mission} == {"Mission"}
    # HEARTBEAT is 1 Hz of wall time: as many as the helix took seconds (lockstep flies it in a few)
    assert all(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for m in armed)
    assert len(armed) >= max(2, int(t_last - t_start) - 2), (len(armed), t_last - t_start)
    reached = [m.seq for t, m in timeline if m.get_type() == "MISSION_ITEM_REACHED" and t >= t_start]
    assert reached == waypoints, f"MISSION_ITEM_REACHED {reached[:5]}...{reached[-5:]}"
    flying = [m for t, m in timeline if m.get_type() == "MISSION_CURRENT" and qgc.from_vehicle(m)
              and t_start < t < t_last and m.mission_state == M.MISSION_STATE_ACTIVE]
    assert len(flying) > 50
    assert all(m.total == 102 and m.mission_mode == 1 for m in flying)
    seqs = [m.seq for m in flying]
    assert seqs == sorted(seqs) and seqs[-1] == waypoints[-1]
    states = {m.landed_state for t, m in timeline if m.get_type() == "EXTENDED_SYS_STATE" and t_start + 1.0 < t < t_hold}
    assert states == {M.MAV_LANDED_STATE_IN_AIR}
    # at the last item, where the helix ends (GLOBAL_POSITION_INT, QGC's map position)
    i_last = next(i for i, (t, m) in enumerate(timeline) if m is last)
    fixes = [m for _, m in timeline[max(0, i_last - 200):i_last + 200] if m.get_type() == "GLOBAL_POSITION_INT"]
    ends = [np.linalg.norm(np.array(origin.to_local(m.lat * 1e-7, m.lon * 1e-7, origin.altitude)[:2] + (
        -m.relative_alt * 1e-3,)) - p_end[:3]) for m in fixes]
    print(f"QGC's map at the last item: {min(ends):.3f} m from the end of the helix")
    assert min(ends) < 0.2

    # the end: COMPLETE, Hold (no Continue: the current item is the last)
    assert complete is not None and complete.seq == waypoints[-1]
    assert hold is not None

    # Return on the first try, the vehicle rising (LANDING: still flying for QGC), then Disarm
    assert returned == 1, f"Return not confirmed by HEARTBEAT (try {returned})"
    assert risen is not None, f"no rise from {depth0:.2f} m after Return"
    print(f"Return: depth {depth0:.2f} m -> {-risen.relative_alt * 1e-3:.2f} m")
    assert landing is not None
    assert disarmed == (True, M.MAV_RESULT_ACCEPTED) and on_ground is not None

    assert speech == [], f"QGC would read out: {speech}"


def test_pause_then_continue_resumes_the_mission(tmp_path):
    """QGC's Pause (DO_REPOSITION with CHANGE_MODE, every position NaN: Hold
    where it is) mid-mission, then Continue Mission (PX4: Start Mission again,
    Mission mode; PX4 resumes at the current item)."""
    subprocess.run(program("uuv-gcs", "gcs_tools") + ["mission", "helix", "--save", str(tmp_path / "helix")],
                   check=True, capture_output=True, timeout=60, env=_env())
    items = plan_mission_items(tmp_path / "helix.plan")
    session, port = start_vehicle(tmp_path)
    try:
        with QgcReplay(port) as qgc:
            initial_connect(qgc)
            assert qgc.upload(items, M.MAV_MISSION_TYPE_MISSION)[0] == M.MAV_MISSION_ACCEPTED
            assert qgc.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                            timeout=60.0) is not None
            t0 = time.monotonic()
            assert qgc.start_mission() == (1, True, M.MAV_RESULT_ACCEPTED)
            assert qgc.wait("MISSION_ITEM_REACHED", lambda m: m.seq >= 30, 120.0, since=t0) is not None
            t_pause = time.monotonic()
            ack = qgc.pause()
            paused = qgc.wait("HEARTBEAT", lambda m: flight_mode(m) == "Hold", 2.0, since=t_pause)
            at_pause = qgc.wait("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_PAUSED, 5.0,
                                since=t_pause)
            seq_paused = max(m.seq for m in qgc.messages("MISSION_ITEM_REACHED", since=t0))
            # hold for a few position reports (5 Hz of simulation time) before Continue
            held, deadline = [], time.monotonic() + 15.0
            while len(held) <= 2 and time.monotonic() < deadline:
                time.sleep(0.05)
                held = qgc.messages("GLOBAL_POSITION_INT", since=t_pause)
            t_continue = time.monotonic()
            continued = qgc.start_mission()
            after = qgc.wait("MISSION_ITEM_REACHED", timeout=60.0, since=t_continue)
            current = qgc.wait("MISSION_CURRENT", timeout=5.0, since=t_continue)
    finally:
        session.stop()
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, "Pause: DO_REPOSITION refused"
    assert paused is not None, "Pause did not switch to Hold"
    assert at_pause is not None, "MISSION_CURRENT never PAUSED"
    assert len(held) > 2
    assert continued == (1, True, None)  # Mission mode; already armed: no arm command
    print(f"paused after item {seq_paused}; after Continue: MISSION_CURRENT {current.seq}, next reached {after.seq}")
    assert current.seq > seq_paused and after.seq > seq_paused, \
        f"Continue restarted the mission: paused after item {seq_paused}, then current {current.seq}, " \
        f"reached {after.seq}"


def test_component_information_download_as_qgc_does_it(vehicle):
    """ComponentInformationManager: COMPONENT_METADATA, the general metadata
    over MAVLink FTP (FTPManager's burst download), then the parameter
    metadata it lists: every parameter with its description and range, the
    files' CRCs as declared, nothing spoken."""
    from autopilot.component_metadata import ComponentMetadata
    from autopilot.ftp import crc32

    _, port = vehicle
    config, table = expected_parameters()
    served = ComponentMetadata(list(table.values())).files
    with QgcReplay(port) as qgc:
        assert qgc.wait_vehicle() is not None
        since = time.monotonic()
        info = QgcComponentInformation(qgc).run()
        speech = spoken(qgc, since)
    message = info["message"]
    assert message.get_type() == "COMPONENT_METADATA" and message.uri == "mftp:///metadata/general.json"
    general = json.dumps(info["general"], indent=1).encode()
    assert general == served["general.json"] and message.file_crc == crc32(served["general.json"])
    (uri, crc, data) = info["files"][1]  # COMP_METADATA_TYPE_PARAMETER
    assert uri == "mftp:///metadata/parameters.json" and data == served["parameters.json"] and crc == crc32(data)
    parameters = {p["name"]: p for p in json.loads(data)["parameters"]}
    assert set(parameters) == set(table)
    assert all(p["shortDesc"] for p in parameters.values())
    assert parameters["FS_SENS_TOUT"]["default"] == 10.0  # the configuration's value, as the parameter's
    assert speech == []
