"""Every decoder of outside input, with hypothesis (issue #5, "Reliability
and security"): commands, parameters and missions from a ground station, each
answered with the MAVLink result that says why, the vehicle's state unchanged
by whatever is refused.

The autopilot here is the program's own ``autopilot.app.Autopilot``, in
process, on real loopback sockets: this test is the ground station, packs
each message with pymavlink, sends it as a datagram to the autopilot's
ground-station socket, lets ``Autopilot.poll`` take it (the program's path:
per-datagram reader, dispatch, handler, exception guard) and reads what comes
back on its own socket.

What MAVLink says the answers are (common.xml, MAV_RESULT):

* UNSUPPORTED: the command is unknown;
* DENIED: a supported command with invalid parameters -- non-finite, not a
  whole number where the parameter is an integer (a mode number, a message
  id), out of range, or a value this vehicle does not support (an unknown
  mode, a message it does not stream, part of a mission);
* TEMPORARILY_REJECTED: valid, but not now, and waiting fixes it (arming
  before the sensors flow and the estimator has converged);
* FAILED: valid, but something else must be done first (a mission must be
  uploaded before the mission mode, the vehicle armed before surfacing);
* no answer at all for a command addressed to another system or component.

Parameters (mavlink.io parameter protocol): PARAM_VALUE with the new value,
or with the old one and a STATUSTEXT saying why when refused; nothing but the
STATUSTEXT for an unknown name or index.  Missions (mission protocol): one
MISSION_ACK whose MAV_MISSION_RESULT names the first bad item's problem.
"""
from __future__ import annotations

import io
import math
import socket
import struct
import time
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from autopilot.app import Autopilot
from autopilot.mission_items import NAVIGATION, SKIPPED
from autopilot.navigator import MissionState
from uuv_core.mavlink.protocol import ID_STREAMS
from autopilot.configuration import AutopilotConfig
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.mission import MissionItem
from uuv_core.mavlink.modes import ARDUSUB_MODES, Mode
from uuv_core.mavlink.param_encoding import decode, encode
from autopilot.parameters import INT32, REAL32, validate_autopilot_config
from uuv_core.mavlink.mission import MAX_SPEED as REPOSITION_MAX_SPEED
from gcs_tools.vehicle_link import helix_mission_items
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M

US = (1, 1)
GCS = (255, 190)
A, T, D, U, F = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED,
                 M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_FAILED)
RESULT_NAMES = {A: "ACCEPTED", T: "TEMPORARILY_REJECTED", D: "DENIED", U: "UNSUPPORTED", F: "FAILED"}
HANDLED = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
           M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
           M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_REQUEST_PROTOCOL_VERSION)
ONE_SHOT = {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION", M.MAVLINK_MSG_ID_PROTOCOL_VERSION: "PROTOCOL_VERSION",
            M.MAVLINK_MSG_ID_COMPONENT_METADATA: "COMPONENT_METADATA",
            M.MAVLINK_MSG_ID_COMPONENT_INFORMATION: "COMPONENT_INFORMATION",
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: "GPS_GLOBAL_ORIGIN", M.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT"}
MAX_MSG_ID = 16777215  # common.xml: SET_MESSAGE_INTERVAL / REQUEST_MESSAGE param1 maxValue


def f32(x: float) -> float:
    return float(np.float32(x))


class Bench:
    """``Autopilot`` in process; this end of the loopback plays the ground station."""

    def __init__(self):
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.bind(("127.0.0.1", 0))
        self.gcs.setblocking(False)
        self.sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # takes what goes to the simulator
        self.sim.bind(("127.0.0.1", 0))
        self.log = io.StringIO()
        self.ap = Autopilot(AutopilotConfig.load(), Origin.load(), self.sim.getsockname(), [self.gcs.getsockname()],
                            out=self.log)
        self.link = self.ap.gcs_links[0]
        self.address = self.link.conn.port.getsockname()
        self.encoders: dict[tuple[int, int], M.MAVLink] = {}
        self.datagrams = 0

    def pack(self, msg, src=GCS) -> bytes:
        encoder = self.encoders.get(src)
        if encoder is None:
            encoder = self.encoders[src] = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        return msg.pack(encoder)

    def send(self, msg, src=GCS) -> list:
        return self.send_bytes(self.pack(msg, src))

    def send_bytes(self, data: bytes) -> list:
        """One datagram to the autopilot, its poll, and every message it answered with."""
        self.drain()
        self.gcs.sendto(data, self.address)
        self.datagrams += 1
        self.ap.poll(self.link)
        return self.drain()

    def drain(self) -> list:
        out = []
        while True:
            try:
                data = self.gcs.recv(65536)
            except BlockingIOError:
                return out
            out += [m for m in M.MAVLink(None).parse_buffer(bytearray(data)) or [] if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        for link in [self.ap.sim_link, *self.ap.gcs_links]:
            link.conn.close()
        self.gcs.close()
        self.sim.close()


@pytest.fixture(scope="module")
def bench():
    b = Bench()
    # a mission the commands can start: 10 s of the helix, as a ground station uploads it
    items = [MissionItem.from_message(m) for m in helix_mission_items(b.ap.core.origin, duration=10.0)]
    assert b.ap.core.upload_mission(items)[0] == M.MAV_MISSION_ACCEPTED
    b.mission = b.ap.core.navigator.mission
    b.ap.core.navigator.mission = MissionState()
    yield b
    b.close()


def snapshot(ap: Autopilot) -> dict:
    """The vehicle state a refused input must leave as it was (objects by identity)."""
    return {"armed": ap.core.state.armed, "mode": ap.core.state.mode, "mission": id(ap.core.navigator.mission), "mission_items": ap.core.navigator.missions.items,
            "params": ap.core.params.values(), "config": id(ap.core.config), "intervals": dict(ap.core.telemetry.streams.interval),
            "controller": id(ap.core.flight.controller), "trajectory": id(ap.core.navigator.trajectory)}


def texts(replies) -> list[str]:
    return [m.text for m in replies if m.get_type() == "STATUSTEXT"]


# ------------------------------------------------------------------------------------------------
# commands
# ------------------------------------------------------------------------------------------------
SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 2.0, 3.0, 4.0, 5.0, 21196.0, 1e30, -1e30,
           1e-45, 2.0 ** 24, 2.0 ** 31, 65536.0, float(MAX_MSG_ID + 1)]
param = st.one_of(st.sampled_from(SPECIAL), st.integers(-3, 300).map(float), st.floats(width=32))
msg_id = st.one_of(st.sampled_from(sorted(ID_STREAMS) + sorted(ONE_SHOT)), st.integers(0, 20000).map(float), param)
mode_pair = st.one_of(st.sampled_from([(m.value[0], m.value[1]) for m in Mode]),  # PX4 main, sub
                      st.sampled_from([(n, 0) for n in ARDUSUB_MODES]),  # ArduSub, as MAVProxy sends
                      st.sampled_from([(m.custom_mode, 0) for m in Mode]),  # a whole custom_mode in param2
                      st.tuples(param, param))


@st.composite
def command_params(draw, command):
    """Seven parameters, plausible for ``command`` more often than not."""
    p = [draw(param) for _ in range(7)]
    if command == M.MAV_CMD_COMPONENT_ARM_DISARM and draw(st.booleans()):
        p[0], p[1] = draw(st.sampled_from([0.0, 1.0])), draw(st.sampled_from([0.0, 21196.0, p[1]]))
    elif command == M.MAV_CMD_DO_SET_MODE and draw(st.booleans()):
        p[0] = draw(st.sampled_from([float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 0.0, 129.0, p[0]]))
        p[1], p[2] = (float(x) for x in draw(mode_pair))
    elif command == M.MAV_CMD_MISSION_START and draw(st.booleans()):
        p[0], p[1] = draw(st.sampled_from([0.0, 1.0, p[0]])), draw(st.sampled_from([0.0, -1.0, 5.0, 1e4, p[1]]))
    elif command in (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE) and draw(st.booleans()):
        p[0] = draw(msg_id)
        p[1] = draw(st.sampled_from([-1.0, 0.0, 1e5, 2e6, -2.0, p[1]]))
    return p


#: True three times in four
MOSTLY = st.sampled_from([True, True, True, False])


def _target(draw) -> tuple[int, int]:
    """(target_system, target_component): ours (0 = broadcast, or 1) mostly, any other id at times."""
    return tuple(draw(st.sampled_from([0, 1])) if draw(MOSTLY) else draw(st.integers(0, 255)) for _ in range(2))


@st.composite
def commands(draw):
    command = draw(st.sampled_from(HANDLED)) if draw(MOSTLY) else draw(st.integers(0, 65535))
    p = draw(command_params(command))
    target = _target(draw)
    if draw(st.booleans()):
        msg = M.MAVLink_command_long_message(target[0], target[1], command, draw(st.integers(0, 255)), *p)
    else:  # x, y are int32 in COMMAND_INT
        x, y = (draw(st.one_of(st.integers(-2 ** 31, 2 ** 31 - 1), st.sampled_from([0, 1, 2 ** 31 - 1])))
                for _ in range(2))
        msg = M.MAVLink_command_int_message(target[0], target[1], draw(st.integers(0, 255)), command, 0, 0,
                                            *p[:4], x, y, p[6])
    return msg


#: payload bytes kept of a frame: all (None) three times in four, else 0-35 (COMMAND_INT's length)
TRUNCATION = st.one_of(st.none(), st.none(), st.none(), st.integers(0, 35))


def truncate(frame: bytes, keep: int) -> bytes:
    """A MAVLink 2 frame with only ``keep`` payload bytes, CRC recomputed: the
    receiver zero-fills the rest (the "missing fields" of MAVLink 2)."""
    header, payload = bytearray(frame[:10]), frame[10:-2]
    header[1] = min(keep, len(payload))
    body = bytes(header) + payload[:header[1]]
    crc = M.x25crc(body[1:])
    crc.accumulate(struct.pack("B", M.mavlink_map[int.from_bytes(header[7:10], "little")].crc_extra))
    return body + struct.pack("<H", crc.crc)


def _whole(x: float, lo: float, hi: float) -> bool:
    return math.isfinite(x) and x == math.floor(x) and lo <= x <= hi


def expected_mode(main: int, sub: int) -> Mode | None:
    """The mode DO_SET_MODE's param2/param3 name (uuv_core/mavlink/modes.py,
    commands.do_set_mode_custom): PX4's main/sub first, ArduSub's number with
    sub 0 otherwise, or a whole custom_mode in param2."""
    if main >= 1 << 16:
        return Mode.from_px4((main >> 16) & 0xFF, (main >> 24) & 0xFF)
    if Mode.from_px4(main, sub) is not None:
        return Mode.from_px4(main, sub)
    if sub == 0 and main in ARDUSUB_MODES:
        return ARDUSUB_MODES[main]
    return None


def _nan(x: float) -> bool:
    return isinstance(x, float) and math.isnan(x)


GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                 M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def expect(command: int, p: list, pre: dict, has_mission: bool, n_items: int, frame: int | None = None
           ) -> tuple[int, dict]:
    """(MAV_RESULT, the state fields that change) that common.xml asks for,
    from the command, the parameters it defines and the state before; the
    parameters it leaves undefined may hold anything.  ``frame``: a
    COMMAND_INT's (x, y then int32 degE7, INT32_MAX for none)."""
    if command == M.MAV_CMD_COMPONENT_ARM_DISARM:  # param1 0/1; param2 21196 forces, else nothing
        if not _whole(p[0], 0, 1):
            return D, {}
        if p[0] == 0.0:
            return A, {"armed": False}
        return (A, {}) if pre["armed"] else (T, {})  # no sensor data in process: arming waits
    if command == M.MAV_CMD_DO_SET_MODE:  # param1 flags, param2 custom mode, param3 sub mode (NaN: 0)
        sub = 0.0 if _nan(p[2]) else p[2]
        if not (_whole(p[0], 0, 255) and _whole(p[1], 0, 2 ** 32 - 1) and _whole(sub, 0, 255)):
            return D, {}
        mode = expected_mode(int(p[1]), int(sub)) if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
        if mode is None:
            return D, {}
        if mode is Mode.MISSION and not has_mission:
            return F, {}
        if mode is Mode.OFFBOARD and pre["mode"] is not Mode.OFFBOARD:
            return T, {}  # no setpoint stream: waiting (for one) fixes it
        return A, {"mode": mode}
    if command == M.MAV_CMD_MISSION_START:  # param1 first item, param2 last item (NaN: defaults)
        if not has_mission:
            return F, {}
        first, last = (0.0 if _nan(p[0]) else p[0]), (-1.0 if _nan(p[1]) else p[1])
        if not (math.isfinite(first) and math.isfinite(last)) or first != 0.0 or \
                (last not in (0.0, -1.0) and last < n_items - 1):
            return D, {}
        return A, {"mode": Mode.MISSION}
    if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:  # no parameters
        return (A, {"mode": Mode.SURFACE}) if pre["armed"] else (F, {})
    if command == M.MAV_CMD_DO_REPOSITION:  # param4 yaw, param5-7 position (NaN: keep)
        if not pre["armed"]:
            return F, {}
        q = list(p)
        if frame is not None:  # COMMAND_INT
            if frame not in GLOBAL_FRAMES:
                return D, {}
            q[4], q[5] = (math.nan if v == 2 ** 31 - 1 else v * 1e-7 for v in (p[4], p[5]))
        if any(not _nan(v) and not math.isfinite(v) for v in q[3:7]):
            return D, {}
        if math.isfinite(p[0]) and p[0] > REPOSITION_MAX_SPEED:  # param1 > 0: the speed, m/s
            return D, {}
        if (not _nan(q[4]) and not -90 <= q[4] <= 90) or (not _nan(q[5]) and not -180 <= q[5] <= 180):
            return D, {}
        # a path the navigator cannot build (autopilot/guidance.py: more than 1e7 m from the origin)
        origin = Origin.load()
        target = [0.0, 0.0, 0.0]
        if not (_nan(q[4]) or _nan(q[5])):
            target[0], target[1], _ = origin.to_local(q[4], q[5], origin.altitude)
        if not _nan(q[6]):
            relative = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            target[2] = max(0.0, -q[6] if relative else origin.altitude - q[6])
        if max(abs(c) for c in target) > 1e7:
            return D, {}
        return A, {"mode": Mode.HOLD}
    if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:  # param1 id, param2 interval; param3-7 not used
        if not (_whole(p[0], 0, MAX_MSG_ID) and math.isfinite(p[1])) or int(p[0]) not in ID_STREAMS:
            return D, {}
        if p[1] < 0 and p[1] != -1.0:
            return D, {}
        return A, {"intervals": int(p[0])}
    if command == M.MAV_CMD_REQUEST_MESSAGE:  # param1 id
        if not _whole(p[0], 0, MAX_MSG_ID) or (int(p[0]) not in ID_STREAMS and int(p[0]) not in ONE_SHOT):
            return D, {}
        return A, {}
    if command in (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
        return A, {}
    return U, {}


def _prepare(bench: Bench, armed: bool, mode: Mode, has_mission: bool) -> None:
    ap = bench.ap
    ap.core.navigator.mission = bench.mission if has_mission else MissionState()
    ap.core.state.armed, ap.core.state.mode = armed, mode
    ap.core.flight.controller = ap.core.navigator.trajectory = None
    ap.core.telemetry.streams.interval = dict(ap.core.telemetry.streams.default_interval)
    ap.core.commands._last = None  # each example on its own (the retransmission is checked below)
    ap.core.output()  # what the changes above made the core say


def _params(msg) -> list[float]:
    p = [msg.param1, msg.param2, msg.param3, msg.param4]
    return p + ([msg.param5, msg.param6, msg.param7] if msg.get_type() == "COMMAND_LONG" else [msg.x, msg.y, msg.z])


def test_commands_are_answered_with_the_result_that_says_why(bench):
    """COMMAND_LONG and COMMAND_INT with any command id, target, confirmation
    and parameters (NaN, +-inf, fractions, out of range, missing = zero-filled
    by a truncated MAVLink 2 payload), from any state (armed or not, any mode,
    a mission or none)."""
    ap = bench.ap
    seen = Counter()

    def long(command, *p, target=US):
        return M.MAVLink_command_long_message(*target, command, 0, *(list(p) + [0.0] * (7 - len(p))))

    def case(msg, armed=False, mode=Mode.HOLD, has_mission=False, resend=True):
        return example(msg=msg, armed=armed, mode=mode, has_mission=has_mission, src=GCS, keep=None, resend=resend)

    @settings(max_examples=1500, deadline=None, suppress_health_check=list(HealthCheck))
    # one of each answer at least, whatever the draw
    @case(long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))  # TEMPORARILY_REJECTED: no sensor data
    @case(long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, math.nan))  # FAILED: not armed
    @case(long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, math.nan), armed=True)  # ACCEPTED, NaN in unused parameters
    @case(long(M.MAV_CMD_MISSION_START, 0.0, 0.0, math.nan), has_mission=True)  # ACCEPTED
    @case(long(M.MAV_CMD_DO_SET_MODE, 1.0, -0.5, 0.0), armed=True, mode=Mode.MISSION)  # DENIED: not a mode number
    @case(long(31999))  # UNSUPPORTED
    @case(long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, target=(1, 42)), armed=True)  # another component's
    @given(msg=commands(), armed=st.booleans(), mode=st.sampled_from(list(Mode)), has_mission=st.booleans(),
           src=st.tuples(st.integers(1, 255), st.integers(0, 255)), keep=TRUNCATION, resend=st.booleans())
    def check(msg, armed, mode, has_mission, src, keep, resend):
        has_mission = has_mission or mode is Mode.MISSION
        _prepare(bench, armed, mode, has_mission)
        frame = bench.pack(msg, src)
        if keep is not None:
            frame = truncate(frame, keep)
        sent = M.MAVLink(None).decode(bytearray(frame))  # what the autopilot reads (zero-filled if truncated)
        pre = snapshot(ap)
        replies = bench.send_bytes(frame)
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        ours = sent.target_system in (0, US[0]) and sent.target_component in (0, US[1])
        if not ours:
            seen["other target: no answer"] += 1
            assert replies == [] and snapshot(ap) == pre
            return
        frame_int = sent.frame if sent.get_type() == "COMMAND_INT" else None
        result, changes = expect(sent.command, _params(sent), pre, has_mission, len(bench.mission.items), frame_int)
        seen[f"{sent.get_type()} {RESULT_NAMES[result]}"] += 1
        assert len(acks) == 1, (sent, replies, bench.log.getvalue()[-500:])
        (ack,) = acks
        assert (ack.command, ack.target_system, ack.target_component) == (sent.command, *src)
        assert ack.result == result, (sent, RESULT_NAMES.get(ack.result), texts(replies))
        post = snapshot(ap)
        if result != A:
            assert post == pre, sent
            if sent.command in HANDLED:  # a supported command's refusal says why
                assert texts(replies), sent
            return
        expected = dict(pre, **changes)
        if "intervals" in changes:
            expected["intervals"] = dict(pre["intervals"], **{ID_STREAMS[changes["intervals"]]: _interval(ap, sent)})
        changing = {"controller", "trajectory"} if "mode" in changes else set()  # a new mode, a new reference
        assert {k: v for k, v in post.items() if k not in changing} == \
            {k: v for k, v in expected.items() if k not in changing}, sent
        if sent.command == M.MAV_CMD_REQUEST_MESSAGE and int(sent.param1) in ONE_SHOT:
            assert ONE_SHOT[int(sent.param1)] in [m.get_type() for m in replies]
        if sent.command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            assert "AUTOPILOT_VERSION" in [m.get_type() for m in replies]
        if resend and sent.get_type() == "COMMAND_LONG":
            # its ACK was lost: the same command again, confirmation > 0, is answered again, not executed again
            again = M.MAVLink_command_long_message(sent.target_system, sent.target_component, sent.command,
                                                   min(sent.confirmation + 1, 255), *_params(sent))
            replies = bench.send(again, src)
            assert [(m.get_type(), m.result) for m in replies] == [("COMMAND_ACK", result)], replies
            assert snapshot(ap) == post
            seen["retransmission answered, not executed"] += 1

    check()
    total = sum(v for k, v in seen.items() if not k.startswith("retransmission"))
    print(f"\ncommands: {total} examples, {bench.datagrams} datagrams: " + ", ".join(
        f"{k} {v}" for k, v in sorted(seen.items())))
    assert total >= 1000 and seen["other target: no answer"] > 50
    for name in ("ACCEPTED", "DENIED", "UNSUPPORTED", "FAILED", "TEMPORARILY_REJECTED"):
        assert any(k.endswith(name) for k in seen), name


def _interval(ap: Autopilot, sent) -> float | None:
    """The stream interval (s) SET_MESSAGE_INTERVAL asks for: -1 disables, 0 the default."""
    name, interval = ID_STREAMS[int(sent.param1)], sent.param2
    return None if interval == -1 else ap.core.telemetry.streams.default_interval.get(name) if interval == 0 else interval * 1e-6


# ------------------------------------------------------------------------------------------------
# parameters
# ------------------------------------------------------------------------------------------------
def _param_names(ap: Autopilot) -> list[str]:
    return [d.name for d in ap.core.params.definitions]


@st.composite
def param_messages(draw, names):
    target = _target(draw)
    if draw(MOSTLY):
        name = draw(st.sampled_from(names)).encode()  # a parameter's name
    else:
        name = draw(st.one_of(st.sampled_from(names).map(lambda n: n.lower().encode()),  # names are case-sensitive
                              st.binary(max_size=16),  # any bytes: NUL, non-ASCII, empty
                              st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=16)
                              .map(str.encode)))
    kind = draw(st.sampled_from(["set", "set", "set", "read_name", "read_index", "list"]))
    if kind == "set":
        value = draw(st.one_of(st.sampled_from(SPECIAL), st.integers(-3, 1100).map(float), st.floats(width=32)))
        ptype = draw(st.one_of(st.sampled_from([REAL32, INT32]), st.integers(0, 255)))
        if ptype == INT32 and draw(st.booleans()):  # an integer as it travels, byte-wise
            value = encode(draw(st.integers(-3, 1100)), INT32)
        return M.MAVLink_param_set_message(*target, name, value, ptype)
    if kind == "read_name":
        return M.MAVLink_param_request_read_message(*target, name, -1)
    if kind == "read_index":
        index = draw(st.one_of(st.integers(-2, len(names) + 2), st.integers(-32768, 32767)))
        return M.MAVLink_param_request_read_message(*target, name, index)
    return M.MAVLink_param_request_list_message(*target)


def test_parameters_are_answered_with_the_value_kept_and_a_reason(bench):
    """PARAM_SET (any name bytes, any float32, any of the 256 param_type
    values, any target), PARAM_REQUEST_READ (by name, by any index) and
    PARAM_REQUEST_LIST through the program's dispatch: PARAM_VALUE with the
    value now stored (the old one and a STATUSTEXT when refused), nothing but
    a STATUSTEXT for an unknown name or index, nothing at all for another
    target; a refused value changes nothing, an accepted one only itself and
    the configuration rebuilt from it."""
    ap = bench.ap
    names = _param_names(ap)
    defaults = ap.core.params.values()
    seen = Counter()

    @settings(max_examples=600, deadline=None, suppress_health_check=list(HealthCheck))
    @example(msg=M.MAVLink_param_set_message(1, 1, b"SMC_K1", math.nan, REAL32), src=GCS)
    @example(msg=M.MAVLink_param_set_message(1, 1, b"CTL_TYPE", 2.0, M.MAV_PARAM_TYPE_UINT8), src=GCS)
    @example(msg=M.MAVLink_param_set_message(1, 1, b"SMC_K1\x00SMC_K2", 60.0, REAL32), src=GCS)  # the name ends at NUL
    @example(msg=M.MAVLink_param_set_message(1, 1, b"SMC_K1", 60.0, REAL32), src=GCS)
    @example(msg=M.MAVLink_param_set_message(1, 1, "\u00e9K1".encode(), 1.0, REAL32), src=GCS)
    @example(msg=M.MAVLink_param_request_read_message(1, 1, b"", 32767), src=GCS)
    # accepted writes of each kind, whatever the random draw brings (the
    # count asserted below must not hang on the generator's distribution)
    @example(msg=M.MAVLink_param_set_message(1, 1, b"MPC_HORIZON", encode(30, INT32), INT32), src=GCS)  # byte-wise
    @example(msg=M.MAVLink_param_set_message(1, 1, b"MPC_HORIZON", 40.0, REAL32), src=GCS)  # an integer as a float
    @example(msg=M.MAVLink_param_set_message(1, 1, b"MPC_HORIZON", 30.0, INT32), src=GCS)  # C-cast: out of range
    @example(msg=M.MAVLink_param_set_message(1, 1, b"FS_GCS_ACT", encode(2, INT32), INT32), src=GCS)
    @example(msg=M.MAVLink_param_set_message(0, 0, b"KIN_K", 3.0, REAL32), src=GCS)  # broadcast target
    @example(msg=M.MAVLink_param_set_message(1, 1, b"MIS_SPEED", 0.5, REAL32), src=GCS)
    @given(msg=param_messages(names), src=st.tuples(st.integers(1, 255), st.integers(0, 255)))
    def check(msg, src):
        for name, value in ap.core.params.values().items():  # each example from the configured values
            if value != defaults[name]:
                assert ap.core.params.set(name, defaults[name]) is None
        ap.core.params._stream_next = None
        ap.core.outbox.drain()  # what the resets above said
        frame = bench.pack(msg, src)
        sent = M.MAVLink(None).decode(bytearray(frame))
        pre = snapshot(ap)
        replies = bench.send_bytes(frame)
        values = [m for m in replies if m.get_type() == "PARAM_VALUE"]
        if not (sent.target_system in (0, US[0]) and sent.target_component in (0, US[1])):
            seen["other target: no answer"] += 1
            assert replies == [] and snapshot(ap) == pre
            return
        kind = sent.get_type()
        if kind == "PARAM_REQUEST_LIST":
            seen["list: streamed"] += 1
            assert ap.core.params.pending() == len(names) and snapshot(ap) == pre
            return
        name = decode_text(sent.param_id)
        if kind == "PARAM_REQUEST_READ" and sent.param_index >= 0:
            known, index = sent.param_index < len(names), sent.param_index
        else:
            known, index = name in names, names.index(name) if name in names else None
        if not known:  # the spec has no "no such parameter": a STATUSTEXT says it
            seen[f"{kind} unknown"] += 1
            assert values == [] and any("refused" in t or "no parameter" in t for t in texts(replies)), replies
            assert snapshot(ap) == pre
            return
        (value,) = values
        d = ap.core.params.definitions[index]
        assert (value.param_id, value.param_index, value.param_count, value.param_type) == \
            (d.name, index, len(names), d.type)
        post = snapshot(ap)
        assert decode(value.param_value, d.type) == f32(post["params"][d.name])  # always the value now stored
        if kind == "PARAM_REQUEST_READ":
            seen["read"] += 1
            assert post == pre
            return
        ptype = sent.param_type
        wanted = decode(sent.param_value, INT32) if ptype == INT32 else f32(sent.param_value)
        must_refuse = (not math.isfinite(wanted) or not f32(d.min) <= wanted <= f32(d.max)
                       or not (ptype == d.type or (d.type == INT32 and ptype == REAL32))
                       or (d.type == INT32 and wanted != math.floor(wanted)))
        changed = post["params"] != pre["params"]
        if must_refuse or (not changed and texts(replies)):
            seen["set refused"] += 1
            assert any(f"{d.name} refused" in t for t in texts(replies)), (sent, replies)
            assert post == pre, sent
            return
        seen["set accepted"] += 1
        assert f32(post["params"][d.name]) == wanted
        assert {k: v for k, v in post["params"].items() if k != d.name} == \
            {k: v for k, v in pre["params"].items() if k != d.name}
        assert validate_autopilot_config(ap.core.params.config(), ap.core.config.section.path) is None
        assert (post["config"] != pre["config"]) == changed  # the configuration rebuilt from the new value
        assert {k: post[k] for k in ("armed", "mode", "mission", "mission_items")} == \
            {k: pre[k] for k in ("armed", "mode", "mission", "mission_items")}

    check()
    print(f"\nparameters: {sum(seen.values())} examples: " + ", ".join(f"{k} {v}" for k, v in sorted(seen.items())))
    assert seen["set refused"] > 50 and seen["set accepted"] > 5 and seen["other target: no answer"] > 20


# ------------------------------------------------------------------------------------------------
# missions
# ------------------------------------------------------------------------------------------------
WP, SPEED = M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_CHANGE_SPEED
REL, GLOBAL, LOCAL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_LOCAL_NED
WAYPOINT_FRAMES = (REL, GLOBAL, LOCAL, M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
#: one corruption of a good item -> the MAV_MISSION_RESULT that names it
CORRUPTIONS = {
    "z not finite": M.MAV_MISSION_INVALID_PARAM7,
    "z beyond any depth": M.MAV_MISSION_INVALID_PARAM7,
    "latitude out of range": M.MAV_MISSION_INVALID_PARAM5_X,
    "longitude out of range": M.MAV_MISSION_INVALID_PARAM6_Y,
    "hold time": M.MAV_MISSION_INVALID_PARAM1,
    "unsupported command": M.MAV_MISSION_UNSUPPORTED,
    "unsupported frame": M.MAV_MISSION_UNSUPPORTED_FRAME,
    "speed type": M.MAV_MISSION_INVALID_PARAM1,
    "speed": M.MAV_MISSION_INVALID_PARAM2,
}
odd = st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1.0, 0.0])  # in parameters the vehicle ignores
#: the commands a mission may hold (autopilot/mission_items.py)
FLOWN = NAVIGATION | SKIPPED | {SPEED, M.MAV_CMD_DO_JUMP, M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_CMD_DO_SET_ROI_NONE,
                                M.MAV_CMD_DO_SET_ROI}


@st.composite
def mission_items(draw, origin: Origin):
    """(items as sent, the first corruption or None): waypoints near the
    origin in every supported frame and speed changes, good or with one
    corruption each."""
    n = draw(st.integers(0, 25))
    items, first_bad = [], None
    for seq in range(n):
        if seq and draw(st.integers(0, 4)) == 0:  # a speed change
            frame = draw(st.sampled_from([M.MAV_FRAME_MISSION, *WAYPOINT_FRAMES]))
            f = dict(frame=frame, command=SPEED, param1=float(draw(st.integers(0, 3))),
                     param2=draw(st.sampled_from([0.3, 1.0, 2.5, -1.0, -2.0])), param3=draw(odd), param4=draw(odd),
                     x=0, y=0, z=0.0)
            bad_kinds = ["speed type", "speed", "unsupported frame"]
        else:
            frame = draw(st.sampled_from(WAYPOINT_FRAMES))
            north, east = draw(st.floats(-2000, 2000)), draw(st.floats(-2000, 2000))
            depth = draw(st.floats(0, 300))
            if frame == LOCAL:
                x, y, z = round(north * 1e4), round(east * 1e4), depth
            else:
                x, y, alt = origin.to_global_int(north, east, depth)
                z = alt - origin.altitude if frame in (REL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT) else alt
            f = dict(frame=frame, command=WP, param1=draw(st.sampled_from([0.0, math.nan])),
                     param2=draw(st.sampled_from([math.nan, 0.0, 2.0, 1e30])),  # acceptance radius
                     param3=draw(odd), param4=draw(odd), x=x, y=y, z=float(np.float32(z)))
            bad_kinds = ["z not finite", "z beyond any depth", "hold time", "unsupported command", "unsupported frame"]
            if frame != LOCAL:
                bad_kinds += ["latitude out of range", "longitude out of range"]
        bad = draw(st.sampled_from(bad_kinds)) if draw(st.integers(0, 9)) == 0 else None
        if bad == "z not finite":
            f["z"] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        elif bad == "z beyond any depth":
            f["z"] = draw(st.sampled_from([2e5, -3e38]))
        elif bad == "latitude out of range":
            f["x"] = draw(st.sampled_from([900_000_001, -2 ** 31, 2 ** 31 - 1]))
        elif bad == "longitude out of range":
            f["y"] = draw(st.sampled_from([1_800_000_001, -2 ** 31]))
        elif bad == "hold time":
            f["param1"] = draw(st.sampled_from([-1.0, math.inf, -5.0, -math.inf]))
        elif bad == "unsupported command":
            f["command"] = draw(st.integers(0, 65535).filter(lambda c: c not in FLOWN))
        elif bad == "unsupported frame":
            f["frame"] = draw(st.integers(0, 255).filter(
                lambda fr: fr not in WAYPOINT_FRAMES + (M.MAV_FRAME_MISSION,)))
        elif bad == "speed type":
            f["param1"] = draw(st.sampled_from([4.0, -1.0, 1.5, math.nan]))
        elif bad == "speed":
            f["param2"] = draw(st.sampled_from([0.0, -3.0, math.nan, math.inf, 1e4]))
        if bad is not None and first_bad is None:
            first_bad = bad
        items.append(MissionItem(seq, f["frame"], f["command"], int(seq == 0), 1, f["param1"], f["param2"],
                                 f["param3"], f["param4"], int(f["x"]), int(f["y"]), f["z"]))
    # a waypoint repeated, or one above the water: valid items, an impossible mission
    if first_bad is None and len(items) > 2 and draw(st.integers(0, 5)) == 0:
        k = draw(st.integers(1, len(items) - 1))
        items[k] = MissionItem(**dict(vars(items[k - 1]), seq=k, current=0))
    return items, first_bad


def upload(bench: Bench, items, legacy: bool = False, ahead: int | None = None, mission_type: int = 0):
    """Drive an upload as a ground station does; (the final MISSION_ACK, every reply)."""
    replies = bench.send(M.MAVLink_mission_count_message(*US, len(items), mission_type))
    every = list(replies)
    for _ in range(2 * len(items) + 5):
        acks = [m for m in replies if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks, every
        (request,) = [m for m in replies if m.get_type() == "MISSION_REQUEST_INT"]
        seq = request.seq
        if ahead is not None and seq == ahead and seq + 1 < len(items):
            ahead = None
            replies = bench.send(items[seq + 1].to_int_message(*US))  # out of order: re-requested
            every += replies
            continue
        item = items[seq]
        msg = item.to_float_message(*US) if legacy else item.to_int_message(*US)
        replies = bench.send(msg)
        every += replies
    raise AssertionError(f"upload did not end: {every[-5:]}")


def test_missions_are_answered_with_the_result_that_says_why(bench):
    """Uploads of 0-25 items (waypoints in every supported frame, speed
    changes, NaN and inf in the parameters the vehicle ignores), some with
    corrupted items (NaN or out-of-range coordinates and altitudes, hold
    times, unsupported commands and frames, bad speeds), some impossible as a
    whole (a repeated waypoint, fewer than two), as MISSION_ITEM_INT or the
    legacy float MISSION_ITEM, with an item sent out of order: one MISSION_ACK
    with the result that names the first problem, the old mission kept on any
    refusal, the new one stored exactly on acceptance."""
    ap = bench.ap
    seen = Counter()
    origin = ap.core.origin
    previous = [MissionItem.from_message(m) for m in helix_mission_items(origin, duration=10.0)]

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @example(case=([], None), legacy=False, ahead=None, armed=True, mode=Mode.HOLD)  # empty: clears
    @example(case=(previous[:1], None), legacy=True, ahead=None, armed=False, mode=Mode.HOLD)  # one waypoint
    @given(case=mission_items(origin), legacy=st.booleans(), ahead=st.none() | st.integers(0, 25),
           armed=st.booleans(), mode=st.sampled_from([Mode.HOLD, Mode.MANUAL, Mode.SURFACE]))
    def check(case, legacy, ahead, armed, mode):
        items, first_bad = case
        # float32 degrees cannot carry every out-of-range degE7 (90.0000001 is 90.0): those go as MISSION_ITEM_INT
        legacy = legacy and first_bad not in ("latitude out of range", "longitude out of range")
        ap.core.state.armed, ap.core.state.mode = armed, mode
        acks, _ = upload(bench, previous)
        assert acks[-1].type == M.MAV_MISSION_ACCEPTED
        old = ap.core.navigator.mission
        pre = snapshot(ap)
        acks, replies = upload(bench, items, legacy=legacy, ahead=ahead)
        assert len(acks) == 1, replies
        (ack,) = acks
        assert "ignored" not in bench.log.getvalue()[-2000:]  # no handler raised
        received = []  # the items as the autopilot decodes them, for a mission it may accept
        if first_bad is not None:
            expected, label = CORRUPTIONS[first_bad], first_bad
        elif not items:
            expected, label = M.MAV_MISSION_ACCEPTED, "empty: cleared"
        else:
            received = [MissionItem.from_message(M.MAVLink(None).decode(bytearray(bench.pack(
                it.to_float_message(*US) if legacy else it.to_int_message(*US))))) for it in items]
            try:
                ap.core.navigator.plan(received)
                expected, label = M.MAV_MISSION_ACCEPTED, "accepted"
            except ValueError:
                expected, label = M.MAV_MISSION_ERROR, "impossible as a whole"
        seen[label] += 1
        assert ack.type == expected, (label, ack.type, items)
        post = snapshot(ap)
        if expected != M.MAV_MISSION_ACCEPTED:
            assert ap.core.navigator.mission is old and post == pre
            assert texts(replies), "a refusal says why"
            return
        assert all(a.same_as(b) for a, b in zip(ap.core.navigator.missions.items, received)) and len(ap.core.navigator.missions.items) == len(items)
        assert not ap.core.navigator.mission.uploaded if not items else len(ap.core.navigator.mission.items) == len(items)
        assert {k: post[k] for k in ("armed", "mode", "params", "config")} == \
            {k: pre[k] for k in ("armed", "mode", "params", "config")}

    check()
    print(f"\nmissions: {sum(seen.values())} uploads, {bench.datagrams} datagrams so far: "
          + ", ".join(f"{k} {v}" for k, v in sorted(seen.items())))
    assert seen["accepted"] > 20 and sum(seen[k] for k in CORRUPTIONS) > 50


def test_ten_thousand_items_and_one_more(bench):
    """10,000 waypoints (the configured maximum) upload, fly-able, through
    the program's dispatch; 10,001 are refused at MISSION_COUNT with NO_SPACE
    and the 10,000 kept."""
    ap = bench.ap
    ap.core.state.armed, ap.core.state.mode = False, Mode.HOLD
    assert ap.core.config.runtime.max_mission_items == 10_000
    items = []
    for seq in range(10_000):  # a lawnmower of 100 lanes, 100 waypoints each, 5 m apart
        lane, k = divmod(seq, 100)
        east = 5.0 * (k if lane % 2 == 0 else 99 - k)
        items.append(MissionItem(seq, LOCAL, WP, int(seq == 0), 1, 0.0, 0.0, 0.0, math.nan,
                                 round(5.0 * lane * 1e4), round(east * 1e4), 5.0))
    start = time.perf_counter()
    acks, _ = upload(bench, items)
    took = time.perf_counter() - start
    assert [a.type for a in acks] == [M.MAV_MISSION_ACCEPTED]
    assert len(ap.core.navigator.missions.items) == 10_000 and len(ap.core.navigator.mission.steps.steps) == 10_000
    kept = ap.core.navigator.mission
    replies = bench.send(M.MAVLink_mission_count_message(*US, 10_001, 0))
    assert [m.type for m in replies if m.get_type() == "MISSION_ACK"] == [M.MAV_MISSION_NO_SPACE]
    assert ap.core.navigator.mission is kept and len(ap.core.navigator.missions.items) == 10_000 and texts(replies)
    print(f"\n10,000 items uploaded in {took:.2f} s ({len(ap.core.navigator.mission.steps.steps)} steps); "
          f"10,001 refused: NO_SPACE")


# ------------------------------------------------------------------------------------------------
# the other ground-station messages: SET_MODE, MANUAL_CONTROL, TIMESYNC
# ------------------------------------------------------------------------------------------------
INT16 = st.one_of(st.integers(-1000, 1000), st.integers(-32768, 32767), st.sampled_from([-32768, 32767, 0, 500]))


@st.composite
def other_messages(draw):
    kind = draw(st.sampled_from(["SET_MODE", "MANUAL_CONTROL", "TIMESYNC"]))
    target = _target(draw)[0]
    if kind == "SET_MODE":
        custom = draw(st.one_of(st.sampled_from([m.custom_mode for m in Mode] + sorted(ARDUSUB_MODES)),
                                st.integers(0, 2 ** 32 - 1)))
        return M.MAVLink_set_mode_message(target, draw(st.sampled_from([1, 0, 129, 255])), custom)
    if kind == "MANUAL_CONTROL":
        return M.MAVLink_manual_control_message(target, *(draw(INT16) for _ in range(4)), draw(st.integers(0, 65535)))
    tc1 = draw(st.sampled_from([0, 1, 2 ** 63 - 1]))  # 0: a request
    return M.MAVLink_timesync_message(tc1, draw(st.integers(-2 ** 63, 2 ** 63 - 1)))


def test_other_messages_change_only_what_they_may(bench):
    """SET_MODE (no answer in the protocol: the HEARTBEAT shows the mode),
    MANUAL_CONTROL (taken when for us, axis by axis: INT16_MAX and an axis
    out of its range neutral, the latter with a WARNING) and TIMESYNC
    (a request, tc1 = 0, answered with its ts1; a reply ignored)."""
    ap = bench.ap
    seen = Counter()

    @settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))
    @given(msg=other_messages(), armed=st.booleans(), mode=st.sampled_from([Mode.HOLD, Mode.MANUAL, Mode.SURFACE]),
           has_mission=st.booleans())
    def check(msg, armed, mode, has_mission):
        _prepare(bench, armed, mode, has_mission)
        ap.core.pilot.__init__()  # no input yet
        sent = M.MAVLink(None).decode(bytearray(bench.pack(msg)))
        pre = snapshot(ap)
        replies = bench.send(msg)
        post = snapshot(ap)
        kind = sent.get_type()
        if kind == "SET_MODE":
            new = Mode.from_custom(sent.custom_mode) if sent.target_system in (0, US[0]) and sent.base_mode & 1 \
                else None
            ours = sent.target_system in (0, US[0])
            result = (D if not (ours and sent.base_mode & 1 and Mode.from_custom(sent.custom_mode)) else
                      F if new is Mode.MISSION and not has_mission else
                      T if new is Mode.OFFBOARD and mode is not Mode.OFFBOARD else A)
            if new is Mode.MISSION and not has_mission or new is Mode.OFFBOARD:
                new = None  # no mission; no setpoint stream
            seen[f"SET_MODE {'taken' if new else 'ignored'}"] += 1
            # answered as PX4 answers it, as MAV_CMD_DO_SET_MODE, to its sender; not ours: not answered
            acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
            assert [(a.command, a.result) for a in acks] == ([(M.MAV_CMD_DO_SET_MODE, result)] if ours else [])
            warnings = [m for m in replies if m.get_type() == "STATUSTEXT" and m.severity == M.MAV_SEVERITY_WARNING]
            assert len(warnings) == (1 if ours and result != A else 0)  # a refusal says why
            if new is None or new is mode:
                assert post == pre
            else:  # the new mode, with its own reference and controller
                assert post["mode"] is new
                assert {k: v for k, v in post.items() if k not in ("mode", "controller", "trajectory")} == \
                    {k: v for k, v in pre.items() if k not in ("mode", "controller", "trajectory")}
        elif kind == "MANUAL_CONTROL":
            # x, y, r in [-1000, 1000], z in [0, 1000] (500 neutral, 1000 up); INT16_MAX unused
            axes = [sent.x, sent.y, sent.z, sent.r]
            ranges = [(-1000, 1000), (-1000, 1000), (0, 1000), (-1000, 1000)]
            valid = [v if lo <= v <= hi else None for v, (lo, hi) in zip(axes, ranges)]
            bad = [v for v, ok in zip(axes, valid) if ok is None and v != 32767]
            taken = sent.target in (0, US[0])
            seen[f"MANUAL_CONTROL {'ignored' if not taken else 'with a bad axis' if bad else 'taken'}"] += 1
            assert post == pre
            assert [m.get_type() for m in replies] == (["STATUSTEXT"] if taken and bad else [])
            assert (ap.core.pilot.wall is not None) == taken
            x, y, z, r = (v if v is not None else n for v, n in zip(valid, (0, 0, 500, 0)))
            expected = [x / 1000, y / 1000, (500 - z) / 500, r / 1000] if taken else [0.0] * 4
            np.testing.assert_allclose(ap.core.pilot.sticks(ap.core.clock(), math.inf).forces(), expected)
        else:
            answers = [m for m in replies if m.get_type() == "TIMESYNC"]
            seen[f"TIMESYNC {'request' if sent.tc1 == 0 else 'reply'}"] += 1
            assert post == pre
            assert [a.ts1 for a in answers] == ([sent.ts1] if sent.tc1 == 0 else [])

    check()
    print(f"\nother messages: {sum(seen.values())} examples: " + ", ".join(f"{k} {v}" for k, v in sorted(seen.items())))


def test_unused_parameters_may_be_nan_or_zero(bench):
    """common.xml: a command reads only the parameters it defines.  Each
    command handled, with valid used parameters, gets the same answer whether
    the rest hold NaN (MAVSDK) or 0 (QGroundControl)."""
    ap = bench.ap
    nan = math.nan
    # (command, used parameters by index, armed, a mission): each valid
    calls = [
        (M.MAV_CMD_COMPONENT_ARM_DISARM, {0: 0.0}, True, False),
        (M.MAV_CMD_DO_SET_MODE, {0: float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 1: 4.0, 2: 3.0}, True, False),
        (M.MAV_CMD_MISSION_START, {}, False, True),
        (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, {}, True, False),
        (M.MAV_CMD_DO_REPOSITION, {}, True, False),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, {0: float(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE), 1: 1e6}, False, False),
        (M.MAV_CMD_REQUEST_MESSAGE, {0: float(M.MAVLINK_MSG_ID_HOME_POSITION)}, False, False),
        (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, {0: 1.0}, False, False),
        (M.MAV_CMD_REQUEST_PROTOCOL_VERSION, {0: 1.0}, False, False),
    ]
    for command, used, armed, mission in calls:
        results = []
        for filler in (nan, 0.0):
            _prepare(bench, armed, Mode.HOLD, mission)
            p = [used.get(i, filler) for i in range(7)]
            replies = bench.send(M.MAVLink_command_long_message(1, 1, command, 0, *p))
            (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
            results.append(ack.result)
        assert results == [A, A], (command, [RESULT_NAMES[r] for r in results], bench.log.getvalue()[-300:])
    # and arming with MAVSDK's NaN in param2 is an arming request, refused only for what arming needs
    _prepare(bench, False, Mode.HOLD, False)
    replies = bench.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, *[nan] * 6))
    (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
    assert ack.result == T and any("no sensor data" in t for t in texts(replies))


def test_probes_are_refused_without_a_spoken_warning(bench):
    """QGroundControl asks at connect for messages a vehicle may lack
    (AVAILABLE_MODES) and speaks every STATUSTEXT of severity NOTICE or
    worse: a probe's refusal goes out at INFO.  COMPONENT_METADATA and
    COMPONENT_INFORMATION are served (tests/protocol/test_ftp.py)."""
    for msg_id in (435, 12345):  # AVAILABLE_MODES, none
        _prepare(bench, False, Mode.HOLD, False)
        replies = bench.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, float(msg_id),
                                                            *[0.0] * 6))
        (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert ack.result == D
        spoken = [m for m in replies if m.get_type() == "STATUSTEXT" and m.severity <= M.MAV_SEVERITY_NOTICE]
        assert spoken == [] and any(m.get_type() == "STATUSTEXT" for m in replies)
    replies = bench.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                        float(M.MAVLINK_MSG_ID_PROTOCOL_VERSION), *[0.0] * 6))
    (version,) = [m for m in replies if m.get_type() == "PROTOCOL_VERSION"]
    assert version.version == version.max_version == 200


def test_an_exception_while_a_datagram_is_decoded_counts_it_bad(bench):
    """Whatever goes wrong decoding a datagram (here a fault injected after
    its first message) counts the datagram as bad and loses what was decoded
    before it; the poll goes on, and the next datagram is read as usual."""
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
    reader = bench.link.reader
    decode = reader._messages

    def faulty(data, address):
        messages = decode(data, address)
        yield next(messages)
        raise RuntimeError("a fault in decoding")

    reader._messages = faulty
    bad, received = bench.ap.counters["bad_datagrams"], bench.link.received
    bench.send_bytes(bench.pack(hb) + bench.pack(hb))
    assert bench.ap.counters["bad_datagrams"] == bad + 1 and bench.link.bad >= 1
    assert bench.link.received == received + 1  # the message before the fault was handled
    reader._messages = decode
    bench.send(hb)
    assert bench.link.received == received + 2 and bench.ap.counters["bad_datagrams"] == bad + 1
