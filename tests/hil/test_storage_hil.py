"""Persistent storage with the real parts (issue 24, part 1; docs/storage.md):
MAVSDK's Param and MissionRaw set a parameter and upload a mission, the
uuv-autopilot process is stopped and started again on the same state
folder, and MAVSDK reads both back; MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
restarts the core in the running process on the stored state; a SIGKILL at
random moments of a stream of parameter writes and mission uploads loses no
acknowledged change (tests/support/kill_harness.py).

UUV_KILLS sets how many kills the SIGKILL test makes (default 200, the
issue's goal)."""
from __future__ import annotations

import asyncio
import os
import time

import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402

from gcs_tools.vehicle_link import waypoint_item  # noqa: E402
from uuv_core.mavlink.link import mavlink as M  # noqa: E402

from tests.hil.test_mavsdk import as_mavsdk, connect, float32, ground_station  # noqa: E402
from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402
from tests.support.kill_harness import KillHarness  # noqa: E402


def mission(origin, n=5):
    lat, lon = round(origin.latitude * 1e7), round(origin.longitude * 1e7)
    return [waypoint_item(i, lat + 150 * i, lon + 90 * i, -1.0 - 0.5 * i) for i in range(n)]


def test_mavsdk_param_and_mission_survive_a_restart_of_the_autopilot(tmp_path):
    port = free_udp_port()
    session = HilSession(tmp_path, autopilot_args=["--gcs", f"127.0.0.1:{port}"])
    items = mission(session.origin)

    async def write():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            params = ParamAsync(system)
            await params.set_param_float("SMC_K1", 61.25)
            await params.set_param_int("MIS_START", 1)
            await MissionRawAsync(system).upload_mission([as_mavsdk(m) for m in items])

    async def read():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            params = ParamAsync(system)
            return (await params.get_param_float("SMC_K1"), await params.get_param_int("MIS_START"),
                    await params.get_param_float("SMC_K2"), await MissionRawAsync(system).download_mission())

    try:
        session.start(sim=False)
        asyncio.run(write())
        session.stop()
        stored = (tmp_path / "autopilot-state" / "parameters.json").read_text()
        assert '"SMC_K1": 61.25' in stored and '"MIS_START": 1' in stored and "SMC_K2" not in stored
        session.start(sim=False)  # a new process, the same state folder
        k1, start, k2, downloaded = asyncio.run(read())
    finally:
        session.stop()
    assert k1 == 61.25 and start == 1 and k2 == float32(50.0)
    assert [(d.seq, d.frame, d.command, d.x, d.y, d.z) for d in downloaded] == [
        (m.seq, m.frame, m.command, m.x, m.y, m.z) for m in items]
    log = "".join(p.read_text() for p in sorted(tmp_path.glob("autopilot-*.log")))
    assert "stored SMC_K1=61.25 over file's 50" in log and "mission of 5 items loaded" in log


def test_reboot_command_restarts_the_core_on_its_stored_state_and_storage_resets(tmp_path):
    session = HilSession(tmp_path).start(sim=False)
    try:
        link = session.link
        assert link.param_set("SMC_K2", 44.5).value == 44.5
        assert link.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 10
        log = tmp_path.glob("autopilot-*.log")
        path = next(log)
        while "rebooted" not in path.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "rebooted: a fresh core" in path.read_text()
        assert "stored SMC_K2=44.5 over file's 50" in path.read_text()
        assert link.param_get("SMC_K2").value == 44.5
        assert link.command(M.MAV_CMD_PREFLIGHT_STORAGE, 2) == M.MAV_RESULT_ACCEPTED  # reset to defaults
        assert link.param_get("SMC_K2").value == 50.0
        assert session.autopilot.poll() is None  # the same process throughout
    finally:
        session.stop()


def test_a_corrupt_state_file_stops_the_start_with_its_name(tmp_path):
    state = tmp_path / "autopilot-state"
    state.mkdir()
    (state / "missions.json").write_text('{"format": "uuv-autopilot-missions", "version": 1, "system_id": 1, "mis')
    session = HilSession(tmp_path)
    session.start_autopilot()
    assert session.autopilot.wait(30) == 2
    session.ap_out.close()
    out = next(tmp_path.glob("autopilot-*.log")).read_text()
    assert f"{state / 'missions.json'}: not valid JSON" in out and "--state-dir none" in out


def test_sigkill_at_random_moments_loses_no_acknowledged_change(tmp_path):
    kills = int(os.environ.get("UUV_KILLS", "200"))
    harness = KillHarness(tmp_path / "state", seed=24)
    start = time.monotonic()
    try:
        for _ in range(kills):
            harness.round()
        harness.start()
        harness.check()  # the state the last kill left
    finally:
        harness.close()
    t = harness.tally
    print(f"{t.kills} SIGKILLs in {time.monotonic() - start:.0f} s ({t.after_ack} right after an "
          f"acknowledgement, {t.mid_operation} within an operation); {t.acked_params} parameter writes and "
          f"{t.acked_missions} mission uploads acknowledged; {t.cut_off} changes in flight at a kill came back "
          f"written; lost: {len(t.lost)}")
    assert t.kills == kills and t.acked_params > kills and t.acked_missions > kills // 4
    assert t.lost == []
