"""Parameter protocol (autopilot.parameters), driven by real pymavlink messages
packed and parsed as on the wire: list streaming with index/count, read by name
and index, PARAM_SET answered with PARAM_VALUE (new value, or the old one when
refused), unknown names answered with nothing (spec), C-cast INT32 encoding,
target filtering, and the autopilot's table mapped into its configuration."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.parameters import (CONTROLLER_CHOICES, INT32, REAL32, ParameterDefinition, ParameterServer,
                                  apply_parameters, autopilot_parameters, validate_autopilot_config)
from uuv_core.config import Section
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.param_encoding import decode

GCS = (255, 190)
US = (1, 1)


def wire(msg, src=GCS):
    """Pack ``msg`` as ``src`` would send it and parse it back (a real round trip)."""
    encoder = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(encoder)))


class Link:
    """What the server sends, re-parsed (so every message must be packable)."""

    def __init__(self):
        self.out = []

    def __call__(self, msg):
        self.out.append(wire(msg, US))

    def take(self):
        out, self.out = self.out, []
        return out


@pytest.fixture(scope="module")
def config():
    return Section.load("autopilot.toml").to_dict()


def make(config, **kwargs):
    link, rejected, changes = Link(), [], []
    server = ParameterServer.for_autopilot(config, link, lambda n, v: changes.append((n, v)),
                                           reject=lambda n, r: rejected.append((n, r)), **kwargs)
    return server, link, rejected, changes


def param_set(name, value, ptype=REAL32, target=US):
    return wire(mavlink.MAVLink_param_set_message(target[0], target[1], name.encode(), value, ptype))


def read_name(name, target=US):
    return wire(mavlink.MAVLink_param_request_read_message(target[0], target[1], name.encode(), -1))


def read_index(index, target=US):
    return wire(mavlink.MAVLink_param_request_read_message(target[0], target[1], b"", index))


def f32(x):
    return float(np.float32(x))


# -- the table -----------------------------------------------------------------
def test_table_names_types_defaults(config):
    defs = autopilot_parameters(config)
    names = [d.name for d in defs]
    assert len(set(names)) == len(names)
    assert all(len(n) <= 16 and n.isascii() and n == n.upper() for n in names)
    expected = {"CTL_TYPE", "KIN_K", "KIN_K_Z", "KIN_K_PSI", "FZY_DEAD_ZONE", "FZY_SATURATION",
                "FZY_VM_X", "FZY_VM_Y", "FZY_VM_Z", "FZY_VM_PSI", "SMC_K1", "SMC_K2", "SMC_LAMBDA",
                "SMC_R", "SMC_GAMMA", "SMC_TAUEST_LIM", "MPC_HORIZON", "MPC_Q_X", "MPC_Q_PSI",
                "MPC_Q_U", "MPC_Q_R", "MPC_R_THRUST", "MPC_MAX_POS_ERR", "FS_SENS_TOUT", "FS_GCS_TOUT",
                "FS_GCS_ACT", "MIS_SPEED", "MIS_VSPEED"}
    assert expected <= set(names)
    by = {d.name: d for d in defs}
    assert by["CTL_TYPE"].type == INT32 and by["CTL_TYPE"].default == 0  # fbstt
    assert by["MPC_HORIZON"].type == INT32 and by["MPC_HORIZON"].default == config["mpc"]["horizon_steps"]
    assert by["SMC_K1"].default == config["sliding_mode"]["K1"] and by["SMC_K1"].key == "sliding_mode.K1"
    assert [by[f"FZY_VM_{a}"].default for a in ("X", "Y", "Z", "PSI")] == config["fuzzy"]["v_m"]
    assert by["FS_SENS_TOUT"].default == config["failsafe"]["sensor_timeout"] and by["FS_SENS_TOUT"].key == "failsafe.sensor_timeout"
    assert by["FS_GCS_TOUT"].default == 5.0 and by["FS_GCS_ACT"].default == 1 and by["FS_GCS_ACT"].type == INT32
    assert by["MIS_SPEED"].default == 1.0 and by["MIS_VSPEED"].default == 0.5
    assert all(d.description for d in defs)
    # the table maps back onto an identical configuration
    assert apply_parameters(config, defs, {d.name: d.default for d in defs}) == config


def test_definition_checks():
    ParameterDefinition("ABCDEFGHIJKLMNOP", REAL32, 1.0, 0.0, 2.0, "16 chars is the limit")
    for bad in (dict(name="ABCDEFGHIJKLMNOPQ"), dict(name=""), dict(name="HAS SPACE"), dict(name="ÄÖ"),
                dict(type=mavlink.MAV_PARAM_TYPE_UINT8), dict(default=3.0), dict(min=float("nan")),
                dict(type=INT32, default=0.5)):
        fields = dict(name="OK", type=REAL32, default=1.0, min=0.0, max=2.0, description="x")
        fields.update(bad)
        with pytest.raises(ValueError):
            ParameterDefinition(**fields)


# -- reading -------------------------------------------------------------------
def test_list_is_streamed_paced_with_index_and_count(config):
    server, link, _, _ = make(config, burst=4)
    n = len(server)
    assert server.handle(wire(mavlink.MAVLink_param_request_list_message(0, 0)))  # broadcast target
    assert link.take() == [] and server.pending() == n  # queued, sent by tick()
    assert server.tick() == 4 and len(link.out) == 4
    got = link.take()
    while server.pending():
        server.tick()
        got += link.take()
    assert server.tick() == 0
    assert [m.param_index for m in got] == list(range(n))
    assert all(m.param_count == n for m in got)
    assert [m.param_id for m in got] == [d.name for d in server.definitions]
    for m, d in zip(got, server.definitions):
        assert m.param_type == d.type
        assert decode(m.param_value, d.type) == f32(server[d.name])  # byte-wise: an INT32 2 travels as its bits
        if d.type == INT32:
            assert m.param_value == struct.unpack("<f", struct.pack("<i", server[d.name]))[0]
    # a new request restarts the stream from index 0
    server.handle(wire(mavlink.MAVLink_param_request_list_message(1, 1)))
    server.tick(3)
    server.handle(wire(mavlink.MAVLink_param_request_list_message(1, 1)))
    server.tick(1)
    assert [m.param_index for m in link.take()] == [0, 1, 2, 0]


def test_read_by_name_and_by_index(config):
    server, link, rejected, _ = make(config)
    index = [d.name for d in server.definitions].index("SMC_LAMBDA")
    server.handle(read_name("SMC_LAMBDA"))
    server.handle(read_index(index))
    a, b = link.take()
    for m in (a, b):
        assert (m.param_id, m.param_index, m.param_count) == ("SMC_LAMBDA", index, len(server))
        assert m.param_value == f32(config["sliding_mode"]["lambda"])
    # index -1 means by name; any index >= 0 ignores the name
    server.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"SMC_LAMBDA", 0)))
    assert link.take()[0].param_index == 0
    # unknown: no PARAM_VALUE (the spec has no "no such parameter"), the reject hook for a STATUSTEXT
    server.handle(read_name("NO_SUCH_PARAM"))
    server.handle(read_index(len(server)))
    assert link.take() == []
    assert [n for n, _ in rejected] == ["NO_SUCH_PARAM", f"#{len(server)}"]


def test_sixteen_character_name_round_trips():
    link, rejected = Link(), []
    server = ParameterServer([ParameterDefinition("ABCDEFGHIJKLMNOP", REAL32, 1.0, 0.0, 2.0, "x")], link,
                             reject=lambda n, r: rejected.append(r))
    server.handle(read_name("ABCDEFGHIJKLMNOP"))
    server.handle(param_set("ABCDEFGHIJKLMNOP", 1.5))
    a, b = link.take()
    assert a.param_id == b.param_id == "ABCDEFGHIJKLMNOP"  # no NUL terminator at 16 chars
    assert (a.param_value, b.param_value) == (1.0, 1.5) and not rejected


def test_other_targets_are_ignored(config):
    server, link, rejected, _ = make(config)
    for target in ((2, 1), (1, 2), (7, 0)):
        assert not server.handle(read_name("SMC_K1", target))
        assert not server.handle(param_set("SMC_K1", 10.0, target=target))
        assert not server.handle(wire(mavlink.MAVLink_param_request_list_message(*target)))
    assert link.take() == [] and server.pending() == 0 and server["SMC_K1"] == 50.0 and not rejected
    assert server.handle(read_name("SMC_K1", (0, 0))) and server.handle(read_name("SMC_K1", (1, 0)))
    assert not server.handle(wire(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))


# -- writing -------------------------------------------------------------------
def test_set_good_value_answers_new_value_and_updates_config(config):
    server, link, rejected, changes = make(config)
    server.handle(param_set("SMC_K1", 42.5))
    (m,) = link.take()
    assert (m.param_id, m.param_value, m.param_type) == ("SMC_K1", 42.5, REAL32)
    assert m.param_index == [d.name for d in server.definitions].index("SMC_K1")
    assert server["SMC_K1"] == 42.5 and changes == [("SMC_K1", 42.5)] and not rejected
    assert server.config()["sliding_mode"]["K1"] == 42.5
    # float32 on the wire comes back as the decimal the user typed
    server.handle(param_set("FZY_VM_Z", 0.07))
    assert server["FZY_VM_Z"] == 0.07 and server.config()["fuzzy"]["v_m"][2] == 0.07
    assert link.take()[0].param_value == f32(0.07)
    # setting the same value again: answered, no on_set
    server.handle(param_set("SMC_K1", 42.5))
    assert len(link.take()) == 1 and len(changes) == 2
    assert validate_autopilot_config(server.config()) is None


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 1001.0, -0.5])
def test_set_bad_value_answers_old_value(config, value):
    server, link, rejected, changes = make(config)
    before = server.values()
    server.handle(param_set("SMC_K1", value))
    (m,) = link.take()
    assert (m.param_id, m.param_value) == ("SMC_K1", 50.0)
    assert server.values() == before and not changes
    assert rejected and rejected[0][0] == "SMC_K1"


def test_set_unknown_name_answers_nothing(config):
    server, link, rejected, changes = make(config)
    before = server.values()
    server.handle(param_set("NOT_A_PARAM", 1.0))
    assert link.take() == [] and server.values() == before and not changes
    assert rejected == [("NOT_A_PARAM", "unknown parameter 'NOT_A_PARAM'")]


def test_int32_bytewise_encoding(config):
    server, link, rejected, changes = make(config)
    bits = struct.unpack("<f", struct.pack("<i", 2))[0]  # the int32 2, byte-wise
    server.handle(param_set("CTL_TYPE", bits, INT32))
    (m,) = link.take()
    assert (m.param_value, m.param_type) == (bits, INT32)
    assert server["CTL_TYPE"] == 2 and isinstance(server["CTL_TYPE"], int)
    assert server.config()["control"]["controller"] == "mpc"
    # pymavlink's param_set_send defaults to REAL32: accepted for an integral value
    server.handle(param_set("CTL_TYPE", 1.0, REAL32))
    one = struct.unpack("<f", struct.pack("<i", 1))[0]
    assert link.take()[0].param_value == one and server.config()["control"]["controller"] == "bstt"
    # refused: not integral (as a float), C-cast 2.0 (the int32 1073741824), out of the enum, another type
    past = len(CONTROLLER_CHOICES)  # one past the last controller
    for value, ptype in ((1.5, REAL32), (2.0, INT32), (struct.unpack("<f", struct.pack("<i", past))[0], INT32),
                         (struct.unpack("<f", struct.pack("<i", -1))[0], INT32), (0.0, mavlink.MAV_PARAM_TYPE_UINT8)):
        server.handle(param_set("CTL_TYPE", value, ptype))
        assert link.take()[0].param_value == one
    assert server["CTL_TYPE"] == 1 and len(rejected) == 5
    assert "1.07374e+09 is outside" in rejected[1][1]
    # a REAL32 parameter refuses an INT32 typed set
    server.handle(param_set("SMC_K2", 3.0, INT32))
    assert link.take()[0].param_value == 50.0 and server["SMC_K2"] == 50.0
    assert changes == [("CTL_TYPE", 2), ("CTL_TYPE", 1)]


def test_whole_config_validator(config):
    server, link, rejected, _ = make(config)
    server.handle(param_set("FZY_DEAD_ZONE", 0.5))  # within its range, and < saturation 0.99: ok
    server.handle(param_set("FZY_SATURATION", 0.5))  # within its range, but must be > dead_zone
    a, b = link.take()
    assert a.param_value == 0.5 and b.param_value == f32(0.99)
    assert server["FZY_SATURATION"] == 0.99 and "fuzzy.saturation" in rejected[0][1]


def test_on_set_may_refuse(config):
    link, rejected = Link(), []

    def on_set(name, value):
        raise ValueError("not while armed")

    server = ParameterServer.for_autopilot(config, link, on_set, reject=lambda n, r: rejected.append(r))
    server.handle(param_set("KIN_K", 3.0))
    assert link.take()[0].param_value == 2.5 and server["KIN_K"] == 2.5
    assert rejected == ["KIN_K: not while armed"]


def test_local_set_broadcasts(config):
    server, link, _, changes = make(config)
    assert server.set("MIS_SPEED", 0.8) is None and server["MIS_SPEED"] == 0.8
    assert link.take()[0].param_value == f32(0.8) and changes == [("MIS_SPEED", 0.8)]
    assert server.set("MIS_SPEED", 99.0) is not None and link.take() == [] and server["MIS_SPEED"] == 0.8


_NAMES = [d.name for d in autopilot_parameters(Section.load("autopilot.toml").to_dict())]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.one_of(st.sampled_from(_NAMES), st.text(st.characters(min_codepoint=33, max_codepoint=126),
                                                        min_size=1, max_size=16)),
       value=st.one_of(st.floats(width=32), st.integers(-5, 2000).map(float),
                       st.sampled_from([0.0, -0.0, 1e-45, 3.4e38])),
       ptype=st.sampled_from([REAL32, INT32, mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_REAL64]))
def test_param_set_property(config, name, value, ptype):
    server, link, rejected, changes = make(config)
    before = server.values()
    server.handle(param_set(name, value, ptype))
    out = link.take()
    if name not in server:
        assert out == [] and server.values() == before and rejected
        return
    (m,) = out
    d = server.definition(name)
    assert m.param_id == name and m.param_type == d.type and m.param_count == len(server)
    assert decode(m.param_value, d.type) == f32(server[name])  # always the value now stored
    after = server.values()
    if rejected:
        assert after == before and not changes
    else:  # accepted: in range, finite, integral for INT32, and the whole config validates
        assert math.isfinite(after[name]) and d.min <= after[name] <= d.max
        sent = decode(f32(value), INT32) if ptype == INT32 else f32(value)  # byte-wise for an INT32 set
        assert f32(after[name]) == sent
        assert {k: v for k, v in after.items() if k != name} == {k: v for k, v in before.items() if k != name}
        assert ptype == d.type or (d.type == INT32 and ptype == REAL32)
        assert validate_autopilot_config(server.config()) is None
