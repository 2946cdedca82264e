"""The autopilot's persistent state (autopilot/storage.py, docs/storage.md):
the store's files (round trip, atomic replacement, corrupt / truncated /
foreign files named with what is wrong), the precedence (config file, then
the stored values, then --set), and the core writing every change before it
answers it, MAV_CMD_PREFLIGHT_STORAGE (read, write, reset; refused while
armed) and MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN's request, on real pymavlink
messages."""
from __future__ import annotations

import json
import math
import os

import pytest

from autopilot.__main__ import pinned_keys, parse_args, state_store
from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from autopilot.parameters import REAL32
from autopilot.storage import StateStore, StorageError, default_state_dir
from gcs_tools.vehicle_link import waypoint_item
from uuv_core.atomic import atomic_write
from uuv_core.config import Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import MissionItem

GCS = (255, 190)


def wire(msg, src=GCS):
    encoder = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return M.MAVLink(None).decode(bytearray(msg.pack(encoder)))


def item(seq: int, north: float = 0.0) -> MissionItem:
    return MissionItem(seq, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.5, 0.0, math.nan,
                       round(north * 1e4), seq * 10000, 2.0)


# -- the store -------------------------------------------------------------------
def test_round_trip_of_parameters_and_lists(tmp_path):
    store = StateStore(tmp_path / "sys1")
    assert store.load().parameters == {} and store.load().lists["mission"] == []  # nothing yet
    store.save_parameters({"SMC_K1": 2.5, "CTL_TYPE": 2})
    store.save_list("mission", [item(0), item(1, 3.0)])
    back = StateStore(tmp_path / "sys1").load()
    assert back.parameters == {"SMC_K1": 2.5, "CTL_TYPE": 2}
    assert isinstance(back.parameters["CTL_TYPE"], int)
    got = back.lists["mission"]
    assert [(i.seq, i.x, i.y, i.z, i.command) for i in got] == [(0, 0, 0, 2.0, 16), (1, 30000, 10000, 2.0, 16)]
    assert math.isnan(got[0].param4) and back.lists["fence"] == [] and back.lists["rally"] == []
    assert not [p for p in (tmp_path / "sys1").iterdir() if p.name.startswith(".")]  # no temporary left
    assert store.writes == 2


@pytest.mark.parametrize("text,expected", [
    (b"", "empty (truncated?)"),
    (b'{"format": "uuv-autopilot-parameters", "version": 1, "sys', "not valid JSON at line 1"),
    (b"\xff\xfe\x00binary", "not text"),
    (b'{"hello": 1}', 'not an uuv-autopilot state file (expected "format": "uuv-autopilot-parameters")'),
    (b'[1, 2]', "not an uuv-autopilot state file"),
    (b'{"format": "uuv-autopilot-parameters", "version": 7, "system_id": 1, "parameters": {}}', "version 7"),
    (b'{"format": "uuv-autopilot-parameters", "version": 1, "system_id": 2, "parameters": {}}',
     "written by system id 2, this autopilot is system id 1"),
    (b'{"format": "uuv-autopilot-parameters", "version": 1, "system_id": 1, "parameters": {"A": "x"}}',
     "parameter 'A': 'x' is not a finite number"),
    (b'{"format": "uuv-autopilot-parameters", "version": 1, "system_id": 1, "parameters": [1]}',
     '"parameters" is not an object'),
])
def test_a_damaged_or_foreign_parameter_file_is_named_with_what_is_wrong(tmp_path, text, expected):
    (tmp_path / "parameters.json").write_bytes(text)
    with pytest.raises(StorageError) as err:
        StateStore(tmp_path).load()
    assert str(tmp_path / "parameters.json") in str(err.value) and expected in str(err.value)


@pytest.mark.parametrize("rows,expected", [
    ('"x"', '"mission" is not a list of items'),
    ('[[1, 2, 3]]', "mission item 0: not a list of 11 fields"),
    ('[[1, 16, 0, 1, 0, 0, 0, 0, 1.5, 0, 0]]', "field 8 is 1.5, not an integer"),
    ('[[1, 16, 0, 1, "a", 0, 0, 0, 1, 0, 0]]', "field 4 is 'a', not a number"),
])
def test_a_damaged_mission_file_is_named_with_the_item(tmp_path, rows, expected):
    (tmp_path / "missions.json").write_text(
        f'{{"format": "uuv-autopilot-missions", "version": 1, "system_id": 1, "mission": {rows}}}')
    with pytest.raises(StorageError, match="missions.json") as err:
        StateStore(tmp_path).load()
    assert expected in str(err.value)


def test_every_truncation_of_a_written_file_is_refused_never_half_read(tmp_path):
    store = StateStore(tmp_path)
    store.save_parameters({"SMC_K1": 2.5, "KIN_K": 0.25})
    whole = store.parameters_path.read_bytes()
    for n in range(len(whole) - 1):  # every cut before the closing brace (the last byte is a newline)
        store.parameters_path.write_bytes(whole[:n])
        with pytest.raises(StorageError):
            store.load()


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path, monkeypatch):
    target = tmp_path / "f"
    atomic_write(target, b"old")
    assert target.read_bytes() == b"old" and oct(target.stat().st_mode & 0o777) == "0o600"

    def failing_fsync(fd):
        raise OSError(5, "I/O error")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        atomic_write(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f"]  # the temporary is gone


def test_default_folder_is_per_user_and_per_system_id(tmp_path):
    assert default_state_dir(3, {"XDG_STATE_HOME": str(tmp_path)}) == tmp_path / "uuv-autopilot" / "sys3"
    home = default_state_dir(1, {"XDG_STATE_HOME": "relative/ignored"})
    assert home.parts[-4:] == (".local", "state", "uuv-autopilot", "sys1")
    assert state_store("none", 1) is None and state_store("NONE", 1) is None
    assert state_store(str(tmp_path), 1).directory == tmp_path
    args = parse_args(["--set", "sliding_mode.k1=2", "--set", "control.dt = 0.05", "--controller", "mpc"])
    assert pinned_keys(args) == {"sliding_mode.k1", "control.dt", "control.controller"}


def test_the_tests_never_use_the_users_folder():
    """tests/conftest.py points XDG_STATE_HOME at a temporary folder, for the
    programs the tests start too."""
    assert "pytest" in os.environ["XDG_STATE_HOME"] or os.environ["XDG_STATE_HOME"].startswith("/tmp")


# -- the core -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def config():
    return AutopilotConfig.load()


def core_with(config, store, pinned=frozenset(), overrides=()):
    if overrides:
        section = config.section.with_overrides(list(overrides))
        config = AutopilotConfig.from_section(section)
    return AutopilotCore(config, Origin.load(), clock=lambda: 0.0, store=store,
                         stored=store.load() if store is not None else None, pinned=pinned)


def param_set(core, name, value):
    out = core.handle_gcs(wire(M.MAVLink_param_set_message(1, 1, name.encode(), value, REAL32)))
    return [m for m in out.gcs if m.get_type() == "PARAM_VALUE"]


def command(core, cmd, p1=0.0):
    out = core.handle_gcs(wire(M.MAVLink_command_long_message(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0)))
    return next(m.result for m in out.gcs if m.get_type() == "COMMAND_ACK"), out


def upload(core, messages):
    answers = [core.handle_gcs(wire(M.MAVLink_mission_count_message(1, 1, len(messages), 0)))]
    answers += [core.handle_gcs(wire(m)) for m in messages]
    return [m for out in answers for m in out.gcs if m.get_type() == "MISSION_ACK"]


def test_a_parameter_is_on_disk_before_its_param_value_and_only_if_changed(config, tmp_path):
    store = StateStore(tmp_path)
    core = core_with(config, store)
    seen = []
    original = core.outbox.to_gcs

    def to_gcs(msg):  # the PARAM_VALUE that acknowledges the set: the file already holds it
        if msg.get_type() == "PARAM_VALUE":
            seen.append(json.loads(store.parameters_path.read_text())["parameters"])
        original(msg)

    core.outbox.to_gcs = core.params._send = to_gcs
    default = core.params["SMC_K1"]
    assert param_set(core, "SMC_K1", default * 2)[0].param_value == pytest.approx(default * 2)
    assert seen == [{"SMC_K1": pytest.approx(default * 2)}]
    param_set(core, "SMC_K1", default)  # back to the default: no longer stored
    assert json.loads(store.parameters_path.read_text())["parameters"] == {}
    writes = store.writes
    for _ in range(50):  # control steps write nothing
        core.step(0, 0.02, [])
    assert store.writes == writes


def test_precedence_file_then_stored_then_set(config, tmp_path):
    store = StateStore(tmp_path)
    first = core_with(config, store)
    k1, dt_default = first.params["SMC_K1"], first.params["KIN_K"]
    param_set(first, "SMC_K1", k1 * 2)
    param_set(first, "KIN_K", dt_default * 3)
    second = core_with(config, store)  # the stored values over the file's, said at start-up
    assert second.params["SMC_K1"] == pytest.approx(k1 * 2)
    assert second.config.section.to_dict()["sliding_mode"]["K1"] == pytest.approx(k1 * 2)
    notes = [m.text for m in second.output().gcs if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("stored SMC_K1=") and "over file's" in t for t in notes)
    # a parameter's default is still the file's: reset goes back to it
    assert second.params.definition("SMC_K1").default == pytest.approx(k1)
    key = second.params.definition("SMC_K1").key
    third = core_with(config, store, pinned=frozenset({key}), overrides=[f"{key}={k1 * 5}"])  # --set wins
    assert third.params["SMC_K1"] == pytest.approx(k1 * 5)
    assert third.params["KIN_K"] == pytest.approx(dt_default * 3)
    notes = [m.text for m in third.output().gcs if m.get_type() == "STATUSTEXT"]
    assert any("ignored: --set" in t for t in notes)


def test_a_stored_value_no_longer_valid_or_known_is_left_out_with_a_warning(config, tmp_path):
    store = StateStore(tmp_path)
    store.save_parameters({"NO_SUCH_PARAM": 1.0, "SMC_K1": -1e9})
    core = core_with(config, store)
    notes = [m.text for m in core.output().gcs if m.get_type() == "STATUSTEXT"]
    assert any("NO_SUCH_PARAM ignored" in t for t in notes) and any("SMC_K1 ignored" in t for t in notes)


def test_a_mission_is_stored_before_its_ack_and_loaded_at_start(config, tmp_path):
    store = StateStore(tmp_path)
    core = core_with(config, store)
    origin = Origin.load()
    items = [waypoint_item(i, round(origin.latitude * 1e7) + 100 * i, round(origin.longitude * 1e7), -2.0)
             for i in range(4)]
    acks = upload(core, items)
    assert [a.type for a in acks] == [M.MAV_MISSION_ACCEPTED]
    assert len(json.loads(store.missions_path.read_text())["mission"]) == 4
    again = core_with(config, store)
    assert [(i.x, i.y, i.z) for i in again.navigator.missions.items] == [(m.x, m.y, m.z) for m in items]
    assert again.navigator.mission.uploaded
    upload(again, [])  # cleared: stored empty
    assert core_with(config, store).navigator.missions.items == ()


def test_a_write_that_fails_refuses_the_change(config, tmp_path, monkeypatch):
    store = StateStore(tmp_path)
    core = core_with(config, store)
    default = core.params["SMC_K1"]

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store, "_write", full)
    answer = param_set(core, "SMC_K1", default * 2)
    assert answer[0].param_value == pytest.approx(default)  # the old value: refused
    assert core.params["SMC_K1"] == default
    origin = Origin.load()
    acks = upload(core, [waypoint_item(0, round(origin.latitude * 1e7), round(origin.longitude * 1e7), -2.0)])
    assert acks[0].type == M.MAV_MISSION_ERROR and not core.navigator.mission.uploaded


def test_preflight_storage_read_write_reset_and_refused_while_armed(config, tmp_path):
    store = StateStore(tmp_path)
    core = core_with(config, store)
    default = core.params["SMC_K1"]
    param_set(core, "SMC_K1", default * 2)
    store.save_parameters({"SMC_K1": default * 3})  # the file changed behind its back
    result, out = command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 0)  # read: the file's values
    assert result == M.MAV_RESULT_ACCEPTED and core.params["SMC_K1"] == pytest.approx(default * 3)
    assert any(m.get_type() == "PARAM_VALUE" for m in out.gcs)
    store.parameters_path.unlink()
    assert command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 1)[0] == M.MAV_RESULT_ACCEPTED  # write
    assert store.load().parameters == {"SMC_K1": pytest.approx(default * 3)}
    assert command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 2)[0] == M.MAV_RESULT_ACCEPTED  # reset to defaults
    assert core.params["SMC_K1"] == default and store.load().parameters == {}
    assert command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 7)[0] == M.MAV_RESULT_DENIED
    core.state.armed = True
    assert command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 2)[0] == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert command(core, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)[0] == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert not core.persistence.reboot_requested
    core.state.armed = False
    assert command(core, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)[0] == M.MAV_RESULT_ACCEPTED
    assert core.persistence.reboot_requested
    assert command(core, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2)[0] == M.MAV_RESULT_UNSUPPORTED


def test_storage_off(config):
    core = core_with(config, None)
    default = core.params["SMC_K1"]
    param_set(core, "SMC_K1", default * 2)
    assert command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 1)[0] == M.MAV_RESULT_FAILED
    assert command(core, M.MAV_CMD_PREFLIGHT_STORAGE, 2)[0] == M.MAV_RESULT_ACCEPTED
    assert core.params["SMC_K1"] == default


def test_section_overrides_as_main_reads_them(config):
    """--set goes through Section.with_overrides, as main applies it."""
    section = Section.load("autopilot.toml").with_overrides(["sliding_mode.K1=3.5"])
    assert section.to_dict()["sliding_mode"]["K1"] == 3.5


def test_a_fence_is_stored_before_its_ack_and_loaded_at_start(config, tmp_path):
    """The fence as the mission server keeps it (MISSION_TYPE_FENCE), once it accepts fence uploads."""
    store = StateStore(tmp_path)
    core = core_with(config, store)
    if getattr(core.navigator.missions, "on_fence", None) is None:
        pytest.skip("the mission server keeps no fence")
    origin = Origin.load()
    lat, lon, _ = origin.to_global_int(0.0, 0.0, 0.0)
    circle = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_INT,
                                                M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1, 50.0, 0.0, 0.0, 0.0,
                                                lat, lon, 0.0, M.MAV_MISSION_TYPE_FENCE)
    replies = core.handle_gcs(wire(M.MAVLink_mission_count_message(1, 1, 1, M.MAV_MISSION_TYPE_FENCE))).gcs
    assert any(r.get_type() == "MISSION_REQUEST_INT" for r in replies)
    acks = [r for r in core.handle_gcs(wire(circle)).gcs if r.get_type() == "MISSION_ACK"]
    assert [a.type for a in acks] == [M.MAV_MISSION_ACCEPTED]
    assert len(json.loads(store.missions_path.read_text())["fence"]) == 1
    again = core_with(config, store)
    assert [(i.command, i.param1, i.x, i.y) for i in again.navigator.missions.fence] == [
        (M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 50.0, lat, lon)]
