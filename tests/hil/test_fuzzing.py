"""Fuzzing every UDP port of uuv-sim and uuv-autopilot, and the last line
before the thrusters.

- :class:`HostileDatagrams` (seeded) builds random bytes and mutations of
  valid MAVLink 2 (and 1) packets of the messages each port accepts:
  bit flips, truncations, extensions, lying length bytes, wrong CRCs, random
  message ids, several packets in one datagram, and valid frames (correct
  CRC) carrying NaN, inf and huge values -- the dangerous ones.
- :func:`test_fuzz_every_port_while_flying` sends >= 100,000 of them to the
  three UDP ports the two programs open (found from the programs themselves
  and checked against /proc) while the helix mission flies in lockstep, then
  checks that both programs are alive, still in lockstep, still serve the
  ground station, changed nothing they should have refused, and never put a
  non-finite or |T| > 1 value on the thrusters.
- A stray HEARTBEAT to the simulator (an exact copy of the autopilot's,
  from another port) does not cut the live autopilot off: a lost step's
  resend still reaches it.
- The last line: ``AutopilotCore.step`` with controllers forced to demand
  NaN, inf and 1e9, and a property test of ``saturate`` and
  ``SimLink.actuator_message``.

Found by this fuzzing, and fixed: the autopilot took HIL_SENSOR from any
sender on its simulator socket (a fuzzed one with a future time_usec was a
control step, then "simulator restarted": estimator reset, mission dropped);
it now takes only the simulator's address.  And any valid HEARTBEAT to the
simulator moved its peer, so a lost step was resent to the stranger only
(0.5-1 s without sensors); the last peer that answered now keeps getting the
steps until the newcomer answers.

What the fuzzer sends with a *correct* CRC and addressed to the vehicle is
chosen so that a correct autopilot must refuse it or may serve it without a
change of state (non-finite or huge values, unknown modes, out-of-range
indices, read-only requests); valid-looking commands (disarm, mode changes,
mission clears) go only to other system/component ids, which must be
ignored.  A valid command addressed to the vehicle is an operator's command,
not an attack, and obeying it is correct.
"""
from __future__ import annotations

import math
import os
import random
import re
import socket
import struct
import subprocess
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from autopilot.pilot import Sticks
from autopilot.core import AutopilotCore
from autopilot.configuration import AutopilotConfig
from uuv_core.mavlink.modes import Mode
from autopilot.reference import Reference
from autopilot.sim_link import SimLink
from uuv_core.mavlink.ctrl import CTRL_LAYOUT
from autopilot.trajectory_controller import ControlOutput
from gcs_tools.param_client import param_value
from gcs_tools.vehicle_link import GCS_COMPONENT_ID, GCS_SYSTEM_ID, helix_mission_items
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import MissionItem
from uuv_core.thrusters import saturate

from tests.support.hil_harness import HilSession, _env, free_udp_port, program

pytestmark = pytest.mark.hil

NAN, INF = float("nan"), float("inf")
F32_MAX = 3.4028234663852886e38
#: float values a correct receiver must refuse where a number is meant
HOSTILE = (NAN, INF, -INF, 1e38, -1e38, F32_MAX, -F32_MAX, 1e30)
NON_FINITE = (NAN, INF, -INF)
#: anything a float field may carry
ANY_FLOAT = HOSTILE + (0.0, -0.0, 1.0, -1.0, 0.5, 1e-45, 1e-38, 12.5, -1013.25, 1e9, 65535.0)
MAX_UDP = 65507
DT_US = 20_000

# -- message templates ------------------------------------------------------------
_INT_RANGES = {"uint8_t": (0, 255), "uint16_t": (0, 65535), "uint32_t": (0, 2**32 - 1),
               "uint64_t": (0, 2**64 - 1), "int8_t": (-128, 127), "int16_t": (-32768, 32767),
               "int32_t": (-2**31, 2**31 - 1), "int64_t": (-2**63, 2**63 - 1)}


def _any_int(rng: random.Random, kind: str) -> int:
    low, high = _INT_RANGES[kind]
    pick = rng.random()
    if pick < 0.15:
        return low
    if pick < 0.3:
        return high
    if pick < 0.4:
        return max(low, min(high, rng.choice((0, 1, -1, 2))))
    return rng.randint(low, high)


def build(cls, rng: random.Random, floats=ANY_FLOAT, **given):
    """An instance of MAVLink message class ``cls``: every field random for its
    type (floats from ``floats``), except those ``given`` (values or callables)."""
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        length = lengths[name]
        if name in given:
            value = given[name]
            args.append(value() if callable(value) else value)
        elif kind == "char":
            args.append(bytes(rng.randrange(256) for _ in range(rng.randint(0, length or 1))))
        elif kind in ("float", "double"):
            args.append([rng.choice(floats) for _ in range(length)] if length else rng.choice(floats))
        else:
            args.append([_any_int(rng, kind) for _ in range(length)] if length else _any_int(rng, kind))
    return cls(*args)


def off_step(rng: random.Random, bits: int = 64) -> int:
    """A time stamp that is no step's (steps are multiples of 20 ms)."""
    if rng.random() < 0.3:
        return rng.choice((2**bits - 1, 2**(bits - 1) + 1, 1, 19_999))
    return (rng.randrange(2**bits) // DT_US) * DT_US + rng.randint(1, DT_US - 1) if bits > 16 else 1


def _other_target(rng: random.Random, with_component: bool = True) -> dict:
    """Target ids that are not the vehicle's (system 1, component 1; 0 = broadcast)."""
    if not with_component or rng.random() < 0.6:
        system, component = rng.randint(2, 255), rng.randint(0, 255)
    else:
        system, component = rng.choice((0, 1)), rng.randint(2, 255)
    return {"target_system": system, "target_component": component} if with_component else {"target_system": system}


def _our_target(rng: random.Random) -> dict:
    return {"target_system": rng.choice((0, 1)), "target_component": rng.choice((0, 1))}


class Template:
    """A valid message and what may be done to it without making it a valid
    command a correct vehicle would obey: ``zero_safe`` -- it stays harmless
    when trailing or extension fields become zero (MAVLink 2 truncation with a
    recomputed CRC, or a MAVLink 1 frame)."""

    __slots__ = ("msg", "zero_safe")

    def __init__(self, msg, zero_safe: bool = True):
        self.msg, self.zero_safe = msg, zero_safe


def sim_templates(rng: random.Random) -> list:
    """What uuv-sim accepts; times never a step's, so no reply is ever taken."""
    M = mavlink
    hb_type = lambda: rng.choice((M.MAV_TYPE_SUBMARINE, M.MAV_TYPE_GCS, M.MAV_TYPE_GENERIC,  # noqa: E731
                                  M.MAV_TYPE_QUADROTOR, rng.randrange(256)))
    return [
        lambda: Template(build(M.MAVLink_hil_actuator_controls_message, rng, time_usec=off_step(rng),
                               mode=lambda: rng.choice((M.MAV_MODE_FLAG_SAFETY_ARMED, 0, 255, rng.randrange(256))))),
        lambda: Template(build(M.MAVLink_servo_output_raw_message, rng, time_usec=off_step(rng, 32),
                               port=lambda: rng.choice((0, 0, 1, 255)))),
        lambda: Template(build(M.MAVLink_rc_channels_override_message, rng,
                               target_system=lambda: rng.choice((0, 1, 2, 255)))),
        lambda: Template(build(M.MAVLink_heartbeat_message, rng, type=hb_type)),
    ]


def autopilot_sim_templates(rng: random.Random) -> list:
    """What the autopilot takes from its simulator socket, with any content."""
    M = mavlink

    def stamp():
        return rng.choice((rng.randrange(2**64), rng.randrange(2**40), off_step(rng), 0, 2**64 - 1))

    return [
        lambda: Template(build(M.MAVLink_hil_sensor_message, rng, time_usec=stamp)),
        lambda: Template(build(M.MAVLink_vision_position_estimate_message, rng, usec=stamp)),
        lambda: Template(build(M.MAVLink_odometry_message, rng, time_usec=stamp,
                               child_frame_id=lambda: rng.choice((M.MAV_FRAME_BODY_FRD, rng.randrange(256))))),
        lambda: Template(build(M.MAVLink_hil_state_quaternion_message, rng, time_usec=stamp)),
    ]


PARAM_NAMES = (b"SMC_K1", b"SMC_K2", b"SMC_LAMBDA", b"SMC_R", b"KIN_K", b"CTL_TYPE", b"FS_SENS_TOUT",
               b"FS_GCS_TOUT", b"FS_GCS_ACT", b"MIS_SPEED", b"MIS_VSPEED", b"FZY_VM_X", b"MPC_N")
#: commands the autopilot handles, and some it does not
COMMANDS = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_MISSION_START,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mavlink.MAV_CMD_DO_REPOSITION, 0, 65535)
#: addressed to us with non-finite parameters, each of these must be refused
REFUSE_NON_FINITE = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
                     mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                     mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mavlink.MAV_CMD_DO_REPOSITION, 0, 65535)


def _refused_custom_mode(rng: random.Random) -> int:
    """A custom_mode that names no mode of ours, or the current one (MISSION)."""
    while True:
        value = rng.choice((rng.randrange(2**32), rng.randrange(2**16), (4 << 16) | (4 << 24)))
        if Mode.from_custom(value) in (None, Mode.MISSION):
            return value


def gcs_templates(rng: random.Random) -> list:
    """What the autopilot takes from ground stations: hostile content addressed
    to it, anything at all addressed elsewhere."""
    M = mavlink
    hostile = lambda: rng.choice(HOSTILE)  # noqa: E731
    name = lambda: rng.choice(PARAM_NAMES + (bytes(rng.randrange(256) for _ in range(16)),))  # noqa: E731
    us = _our_target
    T = Template
    out = [
        # addressed to us, to be refused or served without a change of state
        lambda: T(build(M.MAVLink_param_request_list_message, rng, **us(rng))),
        lambda: T(build(M.MAVLink_param_request_read_message, rng, param_id=name, **us(rng))),
        lambda: T(build(M.MAVLink_param_set_message, rng, param_id=name, param_value=hostile,
                        param_type=lambda: rng.choice((M.MAV_PARAM_TYPE_REAL32,) * 3 + (M.MAV_PARAM_TYPE_INT32,
                                                                                       rng.randrange(256))),
                        **us(rng))),
        lambda: T(build(M.MAVLink_command_long_message, rng, floats=NON_FINITE,
                        command=lambda: rng.choice(REFUSE_NON_FINITE), **us(rng))),
        lambda: T(build(M.MAVLink_command_int_message, rng, floats=NON_FINITE,
                        command=lambda: rng.choice(REFUSE_NON_FINITE), **us(rng))),
        lambda: T(build(M.MAVLink_set_mode_message, rng, target_system=lambda: rng.choice((0, 1)),
                        custom_mode=lambda: _refused_custom_mode(rng))),
        lambda: T(build(M.MAVLink_manual_control_message, rng, target=lambda: rng.choice((0, 1)))),
        lambda: T(build(M.MAVLink_timesync_message, rng)),
        lambda: T(build(M.MAVLink_heartbeat_message, rng,
                        type=lambda: rng.choice((M.MAV_TYPE_GCS, rng.randrange(256))))),
        lambda: T(build(M.MAVLink_mission_request_list_message, rng, **us(rng))),
        lambda: T(build(M.MAVLink_mission_request_int_message, rng, **us(rng))),
        lambda: T(build(M.MAVLink_mission_request_message, rng, **us(rng))),
        lambda: T(build(M.MAVLink_mission_ack_message, rng, **us(rng))),
        # items: without the fuzzer's own upload they are refused; in one, a
        # non-finite z or parameter makes check_item refuse it
        lambda: T(build(M.MAVLink_mission_item_int_message, rng, floats=NON_FINITE,
                        command=lambda: rng.choice((M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_CHANGE_SPEED,
                                                    rng.randrange(65536))), **us(rng))),
        lambda: T(build(M.MAVLink_mission_item_message, rng, floats=NON_FINITE, **us(rng))),
        # these would clear or jump the mission if zeroed: never truncated
        lambda: T(build(M.MAVLink_mission_count_message, rng,
                        count=lambda: rng.choice((rng.randint(10001, 65535), rng.randint(1, 5))), **us(rng)),
                  zero_safe=False),
        lambda: T(build(M.MAVLink_mission_clear_all_message, rng,
                        mission_type=lambda: rng.choice((1, 2, rng.randint(3, 254))), **us(rng)), zero_safe=False),
        lambda: T(build(M.MAVLink_mission_set_current_message, rng, seq=lambda: rng.randint(60000, 65535),
                        **us(rng)), zero_safe=False),
    ]

    # anything, addressed elsewhere: must be ignored (zeroing the target would
    # address it to everyone)
    def elsewhere(cls):
        extra = {"command": lambda: rng.choice(COMMANDS)} if "command" in cls.fieldnames else {}
        extra.update({"param_id": name} if "param_id" in cls.fieldnames else {})
        return lambda: T(build(cls, rng, **extra, **_other_target(rng)), zero_safe=False)

    for cls in (M.MAVLink_param_set_message, M.MAVLink_command_long_message, M.MAVLink_command_int_message,
                M.MAVLink_mission_count_message, M.MAVLink_mission_clear_all_message,
                M.MAVLink_mission_set_current_message, M.MAVLink_mission_item_int_message,
                M.MAVLink_param_request_list_message):
        out.append(elsewhere(cls))
    out.append(lambda: T(build(M.MAVLink_set_mode_message, rng, **_other_target(rng, with_component=False)),
                         zero_safe=False))
    return out


TEMPLATES = {"sim": sim_templates, "autopilot_sim": autopilot_sim_templates, "autopilot_gcs": gcs_templates}
#: message ids each port acts on (a swapped id with a recomputed CRC uses any other)
HANDLED = {
    "sim": {0, 36, 70, 93},
    "autopilot_sim": {102, 107, 115, 331},
    "autopilot_gcs": set(range(20, 24)) | set(range(39, 52)) | {0, 11, 69, 73, 75, 76, 111},
}
#: sources the fuzzer claims to be (never the ground station of the test)
SYSTEMS = (0, 1, 2, 42, 200, 254, 255)
COMPONENTS = (0, 1, 25, 100, 190, 191, 250)


def _crc(frame: bytes, msg_id: int) -> bytes | None:
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        return None
    crc = mavlink.x25crc(frame[1:])
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return struct.pack("<H", crc.crc)


class HostileDatagrams:
    """Seeded hostile datagrams for one port (``kind``: a key of TEMPLATES)."""

    MUTATIONS = ("valid", "bit_flip", "truncate", "extend", "length_byte", "crc", "msg_id", "swap_id",
                 "zero_trim", "several")
    WEIGHTS = (28, 12, 10, 7, 8, 8, 6, 5, 6, 10)

    def __init__(self, kind: str, seed: int):
        self.kind = kind
        self.rng = random.Random(f"{kind}-{seed}")
        self.encoder = mavlink.MAVLink(None)
        self.counts: dict[str, int] = {}
        self._other_ids = sorted(set(mavlink.mavlink_map) - HANDLED[kind])
        self._factories = TEMPLATES[kind](self.rng)

    def _count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    # -- valid frames ----------------------------------------------------------
    def frame(self, *, allow_v1: bool = True) -> tuple[bytes, Template]:
        rng = self.rng
        template = rng.choice(self._factories)()
        while True:
            system, component = rng.choice(SYSTEMS), rng.choice(COMPONENTS)
            if (system, component) != (GCS_SYSTEM_ID, GCS_COMPONENT_ID):
                break
        self.encoder.srcSystem, self.encoder.srcComponent = system, component
        self.encoder.seq = rng.randrange(256)
        v1 = allow_v1 and template.zero_safe and template.msg.id < 256 and rng.random() < 0.15
        return bytes(template.msg.pack(self.encoder, force_mavlink1=v1)), template

    # -- datagrams --------------------------------------------------------------
    def random_bytes(self) -> bytes:
        rng = self.rng
        if rng.random() < 0.003:
            self._count("random_big")
            size = rng.choice((rng.randint(300, 16384), rng.randint(16385, MAX_UDP), MAX_UDP))
            data = bytearray(rng.randbytes(size))
        else:
            self._count("random")
            data = bytearray(rng.randbytes(rng.randint(0, 300)))
        if data and rng.random() < 0.4:  # dressed as a frame: a marker, or a plausible header
            data[0] = rng.choice((0xFD, 0xFE))
            if data[0] == 0xFD and len(data) > 12 and rng.random() < 0.5:
                msg_id = rng.choice(sorted(HANDLED[self.kind]))
                data[1], data[2] = min(255, len(data) - 12), 0
                data[7:10] = msg_id.to_bytes(3, "little")
        return bytes(data)

    def mutated(self, how: str | None = None) -> bytes:
        rng = self.rng
        how = how or rng.choices(self.MUTATIONS, self.WEIGHTS)[0]
        if how == "several":
            self._count("several")
            parts = [self.mutated(rng.choices(self.MUTATIONS[:-1], self.WEIGHTS[:-1])[0])
                     for _ in range(rng.randint(2, 6))]
            if rng.random() < 0.3:  # garbage between the frames
                parts.insert(rng.randrange(len(parts) + 1), rng.randbytes(rng.randint(1, 20)))
            return b"".join(parts)[:MAX_UDP]
        packet, template = self.frame(allow_v1=how in ("valid", "bit_flip", "crc"))
        v2 = packet[0] == 0xFD
        head = 10 if v2 else 6
        data = bytearray(packet)
        if how == "bit_flip":
            for _ in range(rng.randint(1, 8)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif how == "truncate":
            data = data[:rng.randrange(len(data))]
        elif how == "extend":
            data += rng.randbytes(rng.randint(1, 40))
        elif how == "length_byte":
            real = data[1]
            lies = (0, 1, real - 1, real + 1, 255, rng.randrange(256))
            data[1] = rng.choice([n for n in lies if 0 <= n < 256 and n != real])
        elif how == "crc":
            data[-2] ^= rng.randint(1, 255)
        elif how == "msg_id" and v2:  # any id, the CRC left as it was (wrong for a known id)
            data[7:10] = rng.randrange(2**24).to_bytes(3, "little")
        elif how == "swap_id" and v2:  # a message this port does not handle, CRC made right
            msg_id = rng.choice(self._other_ids)
            data[7:10] = msg_id.to_bytes(3, "little")
            data[-2:] = _crc(bytes(data[:-2]), msg_id)
        elif how == "zero_trim" and v2 and template.zero_safe and data[1] > 1:
            # a shorter (valid MAVLink 2) payload, CRC right: trailing fields read as zero
            length = rng.randint(1, data[1] - 1)
            data = data[:head + length] + b"\0\0"
            data[1] = length
            data[-2:] = _crc(bytes(data[:-2]), int.from_bytes(data[7:10], "little"))
        else:
            how = "valid"
        self._count(how)
        return bytes(data)

    def make(self, count: int, random_share: float = 0.25) -> list[bytes]:
        return [self.random_bytes() if self.rng.random() < random_share else self.mutated() for _ in range(count)]


def test_the_generator_is_hostile_and_reproducible():
    """Each port's mix holds every mutation, frames with a correct CRC that
    parse (with NaN/inf/huge floats among them) and frames that do not."""
    for kind in TEMPLATES:
        gen = HostileDatagrams(kind, 1)
        datagrams = gen.make(3000)
        assert datagrams == HostileDatagrams(kind, 1).make(3000)
        assert set(gen.counts) >= set(HostileDatagrams.MUTATIONS) | {"random"}, gen.counts
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        good, hostile_floats = 0, 0
        for data in datagrams:
            try:
                messages = parser.parse_buffer(bytearray(data)) or []
            except Exception:  # noqa: BLE001
                messages = []
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    continue
                good += 1
                values = [v for f in msg.get_fieldnames() for v in np.ravel(getattr(msg, f))
                          if isinstance(v, float)]
                hostile_floats += any(not math.isfinite(v) or abs(v) > 1e29 for v in values)
        assert 0.2 * len(datagrams) < good < 0.9 * len(datagrams), (kind, good)
        if kind != "sim":  # the simulator's float messages are one in four
            assert hostile_floats > 0.1 * good, (kind, hostile_floats, good)


# -- the ports -----------------------------------------------------------------------
def _udp_table() -> dict[int, tuple[int, int, int]]:
    """/proc/net/udp: inode -> (local port, rx queue bytes, drops)."""
    table = {}
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            parts = line.split()
            port = int(parts[1].split(":")[1], 16)
            rx_queue = int(parts[4].split(":")[1], 16)
            table[int(parts[9])] = (port, rx_queue, int(parts[12]))
    return table


def _process_udp_ports(pid: int) -> set[int]:
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    return {port for inode, (port, _, _) in _udp_table().items() if inode in inodes}


def _port_stats(ports) -> dict[int, tuple[int, int]]:
    """port -> (rx queue bytes, drops) for the given local ports."""
    out = {}
    for port, rx_queue, drops in _udp_table().values():
        if port in ports:
            out[port] = (rx_queue, drops)
    return out


class Fuzzer(threading.Thread):
    """Sends each port's datagrams, interleaved, from one socket per port;
    keeps each receiver's queue below ``max_queue`` bytes so that the
    programs parse what is sent rather than the kernel dropping it."""

    def __init__(self, targets: dict[str, tuple[int, list[bytes]]], rate: float = 3000.0, burst: int = 16,
                 max_queue: int = 96 * 1024, deadline: float = 90.0):
        super().__init__(name="fuzzer", daemon=True)
        self.targets = targets
        self.rate = rate  # datagrams per second and port, at most
        self.burst, self.max_queue, self.deadline = burst, max_queue, deadline
        self.sent = {kind: 0 for kind in targets}
        self.errors = 0
        self.wall = 0.0
        self.stop_flag = threading.Event()

    def run(self) -> None:
        socks = {kind: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for kind in self.targets}
        for s in socks.values():
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        start = time.monotonic()
        try:
            pending = {kind: iter(data) for kind, (_, data) in self.targets.items()}
            ports = {kind: port for kind, (port, _) in self.targets.items()}
            while pending and not self.stop_flag.is_set() and time.monotonic() - start < self.deadline:
                stats = _port_stats(set(ports.values()))
                due = self.rate * (time.monotonic() - start)
                for kind in list(pending):
                    if stats.get(ports[kind], (0, 0))[0] > self.max_queue:
                        continue  # that receiver is behind: let it catch up
                    for _ in range(max(0, min(self.burst, int(due) - self.sent[kind]))):
                        data = next(pending[kind], None)
                        if data is None:
                            del pending[kind]
                            break
                        try:
                            socks[kind].sendto(data, ("127.0.0.1", ports[kind]))
                        except OSError:  # e.g. ECONNREFUSED from an earlier datagram, or EAGAIN
                            self.errors += 1
                        self.sent[kind] += 1
                time.sleep(0.001)
        finally:
            self.wall = time.monotonic() - start
            for s in socks.values():
                s.close()


def _served(link, timeout: float = 3.0) -> tuple[bool, bool]:
    """(a PARAM_REQUEST_READ answered, a COMMAND_ACK for us received)."""
    ts, tc = link.target_system, link.target_component
    link.drain()
    link.send(mavlink.MAVLink_param_request_read_message(ts, tc, b"SMC_K1", -1))
    value = link.wait(lambda m: m.get_type() == "PARAM_VALUE" and param_value(m).name == "SMC_K1", timeout)
    link.drain()
    link.send(mavlink.MAVLink_command_long_message(ts, tc, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                   mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    ack = link.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE
                    and m.target_system == GCS_SYSTEM_ID and m.target_component == GCS_COMPONENT_ID, timeout)
    return (value is not None and value.param_value == 50.0,
            ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED)


def _tail(log: str, lines: int = 30) -> str:
    """The end of a program's console, without the simulator's peer changes
    (one per stray HEARTBEAT)."""
    return "\n".join([line for line in log.splitlines() if "autopilot now at" not in line][-lines:])


def _counter(text: str, pattern: str) -> int | None:
    found = re.findall(pattern, text)
    return int(found[-1]) if found else None


PER_PORT = 34_000


def test_fuzz_every_port_while_flying(tmp_path):
    t_generate = time.monotonic()
    datagrams = {kind: HostileDatagrams(kind, seed=2024).make(PER_PORT) for kind in TEMPLATES}
    t_generate = time.monotonic() - t_generate
    total = sum(len(d) for d in datagrams.values())
    assert total >= 100_000

    session = HilSession(tmp_path)
    with session:
        link = session.link
        # -- the ports, from the programs, checked against what they really opened
        found = re.search(r"autopilot at 127\.0\.0\.1:(\d+)", session.sim_log())
        deadline = time.monotonic() + 10
        while found is None and time.monotonic() < deadline:
            time.sleep(0.1)
            found = re.search(r"autopilot at 127\.0\.0\.1:(\d+)", session.sim_log())
        assert found, session.sim_log()
        autopilot_sim_port = int(found.group(1))
        gcs_peers = {addr for addr in list(link.conn.clients) if addr[0] == "127.0.0.1"}
        assert len(gcs_peers) == 1, gcs_peers  # the autopilot's ground-station socket
        autopilot_gcs_port = next(iter(gcs_peers))[1]
        ports = {"sim": session.sim_port, "autopilot_sim": autopilot_sim_port, "autopilot_gcs": autopilot_gcs_port}
        assert _process_udp_ports(session.sim.pid) == {session.sim_port}
        assert _process_udp_ports(session.autopilot.pid) == {autopilot_sim_port, autopilot_gcs_port}

        # -- a long helix (it must still be flying when the fuzzing ends)
        items = helix_mission_items(session.origin, duration=1000.0, spacing_s=2.0, climb_rate=0.05)
        assert link.upload_mission(items) == 0
        session.arm_when_ready()
        assert link.set_mode(Mode.MISSION) == 0
        assert session.wait_statustext("mission started", 10.0) is not None
        params_before = {name: p.value for name, p in link.param_list().items()}
        time.sleep(0.5)

        before = _port_stats(set(ports.values()))
        fuzz_start = time.monotonic()
        fuzzer = Fuzzer({kind: (ports[kind], datagrams[kind]) for kind in TEMPLATES})
        fuzzer.start()
        served_during = []
        while fuzzer.is_alive():  # the ground station keeps working during the attack
            fuzzer.join(1.0)
            if fuzzer.is_alive():
                served_during.append(_served(link))
        fuzz_end = time.monotonic()
        time.sleep(0.5)  # let the receivers drain their queues
        after = _port_stats(set(ports.values()))

        # -- afterwards, in the same run
        assert session.sim.poll() is None and session.autopilot.poll() is None
        served_after = _served(link)
        heartbeat = link.wait_heartbeat(3.0)
        params_after = {name: p.value for name, p in link.param_list().items()}
        downloaded = link.download_mission()
        ctrl = [m for m in session.recorded("DEBUG_FLOAT_ARRAY", fuzz_start - 0.5)]
        servo = session.recorded("SERVO_OUTPUT_RAW", fuzz_start - 0.5)
        texts = session.statustexts(fuzz_start)
        sim_log_flying = session.sim_log()  # (stopping the autopilot first makes the simulator freewheel)
    ap_log = open(session.ap_out.name).read()
    sim_log = open(session.sim_out.name).read()

    # -- report
    wall = fuzzer.wall
    drops = {kind: after[port][1] - before[port][1] for kind, port in ports.items()}
    sim_span = (ctrl[-1].time_usec - ctrl[0].time_usec) * 1e-6 if ctrl else 0.0
    print(f"\ngenerated {total} datagrams in {t_generate:.1f} s; fuzzing took {wall:.1f} s wall, "
          f"{sum(fuzzer.sent.values()) / wall:.0f} datagrams/s in all ({fuzzer.errors} send errors)")
    for kind, port in ports.items():
        print(f"  {kind:14s} port {port}: {fuzzer.sent[kind]} sent, {fuzzer.sent[kind] / wall:.0f}/s, "
              f"kernel drops {drops[kind]}")
    print(f"  sim counters: {re.findall(r'stopped at .*', sim_log)}")
    print(f"  autopilot counters: {re.findall(r'stopped: .*', ap_log)}")
    print(f"  simulation advanced {sim_span:.1f} s over {fuzz_end - fuzz_start + 0.5:.1f} s wall; "
          f"{len(ctrl)} CTRL, {len(servo)} SERVO_OUTPUT_RAW checked")

    # -- everything was sent, and received (not dropped by the kernel)
    assert sum(fuzzer.sent.values()) == total >= 100_000, fuzzer.sent
    for kind in TEMPLATES:
        assert drops[kind] <= 0.02 * fuzzer.sent[kind], (kind, drops)

    # -- still in lockstep, the whole time
    assert "autopilot silent" not in sim_log_flying, _tail(sim_log_flying)
    for bad in ("simulator restarted", "mission complete", "disarmed", "ground station lost"):
        assert not [t for t in texts if bad in t], (bad, texts[-20:])
    assert not [t for t in texts if t.startswith("mode ")], texts[-20:]
    # the sensor-timeout failsafe is wall-clock (0.5 s): on a loaded machine a
    # step may take that long; then it must have recovered
    lost, back = (sum(text in t for t in texts) for text in ("sensor stream lost", "sensor stream back"))
    print(f"  sensor-timeout failsafe events during the fuzzing: {lost}")
    assert lost == back, texts[-20:]
    assert sim_span > 0.5 * (fuzz_end - fuzz_start), sim_span  # (~2-6x real time on 2 shared cores)
    steps = np.diff([m.time_usec for m in ctrl])
    assert steps.size and np.all(steps > 0), "simulation time went backwards"

    # -- the ground station was served during and after the attack
    assert served_during and all(all(s) for s in served_during), served_during
    assert served_after == (True, True)
    assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert Mode.from_custom(heartbeat.custom_mode) is Mode.MISSION
    assert params_after == params_before  # no hostile PARAM_SET got in
    assert len(downloaded) == len(items)  # no hostile upload or clear got in
    assert [(d.x, d.y, d.command) for d in downloaded] == [(i.x, i.y, i.command) for i in items]

    # -- the thrusters never saw a non-finite or out-of-range value
    applied = np.array([m.data[CTRL_LAYOUT["T_applied"]] for m in ctrl])
    assert applied.shape[0] > 300 and np.all(np.isfinite(applied)) and np.all(np.abs(applied) <= 1.0)
    assert np.max(np.abs(applied)) > 0.05  # really flying, not idling
    pwm = np.array([[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw, m.servo5_raw] for m in servo])
    assert pwm.shape[0] > 50 and np.all((pwm >= 1100) & (pwm <= 1900))

    # -- the programs did see the fuzz (counted as bad input), and raised nothing unhandled
    assert "Traceback" not in sim_log and "Traceback" not in ap_log
    sim_bad = _counter(sim_log, r"stopped at .*?bad (\d+)")
    sim_replies = _counter(sim_log, r"stopped at .*?replies (\d+)")
    ap_bad = _counter(ap_log, r"'bad_datagrams': (\d+)")
    ap_ticks = _counter(ap_log, r"'ticks': (\d+)")
    foreign = _counter(ap_log, r"'not_from_sim': (\d+)")
    assert sim_bad is not None and sim_bad > 0.3 * fuzzer.sent["sim"], _tail(sim_log)
    assert ap_bad is not None and ap_bad > 0.3 * (fuzzer.sent["autopilot_sim"] + fuzzer.sent["autopilot_gcs"])
    # the autopilot ran the simulator's steps and no others: the fuzzer's
    # valid HIL_SENSORs (from another address) were not steps
    assert sim_replies <= ap_ticks <= sim_replies + 1, (sim_replies, ap_ticks)
    assert foreign > 0.2 * fuzzer.sent["autopilot_sim"], foreign


class _Peer:
    """A UDP socket speaking MAVLink to the simulator (an autopilot, or a stranger)."""

    def __init__(self, port: int, system: int = 1, component: int = 1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.target = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)
        self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC,
                                                    0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    def reply(self, time_usec: int) -> None:
        self.send(mavlink.MAVLink_hil_actuator_controls_message(time_usec, [0.0] * 16,
                                                                mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1))

    def sensor_times(self, timeout: float) -> list[int]:
        """HIL_SENSOR time_usec of every batch received within ``timeout``."""
        out, end = [], time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                break
            parser = mavlink.MAVLink(None)
            out += [m.time_usec for m in parser.parse_buffer(bytearray(data)) or [] if m.get_type() == "HIL_SENSOR"]
        return out

    def close(self) -> None:
        self.sock.close()


def test_a_stray_heartbeat_does_not_cut_off_a_live_autopilot(tmp_path):
    """The simulator follows a HEARTBEAT from a new address (a restarted
    autopilot), but anyone can send one -- here an exact copy of the
    autopilot's.  Until the newcomer answers, the peer that answered keeps
    getting the steps: when its step is lost, the resend still reaches it."""
    port = free_udp_port()
    log = open(tmp_path / "sim.log", "w")
    proc = subprocess.Popen(program("uuv-sim", "sim_vehicle") + ["--port", str(port), "--no-noise"],
                            stdout=log, stderr=subprocess.STDOUT, env=_env())
    autopilot, stranger = _Peer(port), _Peer(port)
    try:
        times: list[int] = []
        deadline = time.monotonic() + 20
        while not times and time.monotonic() < deadline:
            autopilot.heartbeat()
            times = autopilot.sensor_times(0.2)
        assert times, "the simulator never answered"
        for _ in range(5):  # lockstep
            autopilot.reply(times[-1])
            times = autopilot.sensor_times(0.02) or autopilot.sensor_times(1.0)
        pending = times[-1]
        stranger.heartbeat()  # the step just received is "lost": not answered
        resent = autopilot.sensor_times(0.4)
        assert pending in resent, (pending, resent)  # the resend still reached the live autopilot
        assert pending in stranger.sensor_times(0.05)  # (and the stranger, until one answers)
        autopilot.reply(pending)
        after = autopilot.sensor_times(0.3)
        assert pending + DT_US in after, after
        assert proc.poll() is None
    finally:
        autopilot.close()
        stranger.close()
        proc.terminate()
        proc.wait(5)
        log.close()
    text = (tmp_path / "sim.log").read_text()
    assert "autopilot silent" not in text, text


# -- the last line before HIL_ACTUATOR_CONTROLS ----------------------------------------
HOSTILE_DEMANDS = [
    [NAN] * 5, [INF] * 5, [-INF] * 5, [1e9] * 5, [-1e9] * 5, [1e308, -1e308, NAN, INF, -INF],
    [NAN, 0.5, -0.5, 1e9, -1.0000001], [5e-324, -0.0, 1.0, -1.0, 0.999999], [float(2**70)] * 5,
]


class ForcedController:
    """A controller that demands whatever it is told."""

    name, dt = "forced", 0.02

    def __init__(self, demands):
        self.demands = list(demands)
        self.calls = 0

    def reset(self) -> None:
        pass

    def observe(self, water) -> None:
        pass

    def update(self, t, p, v, trajectory) -> ControlOutput:
        T_bar = np.array(self.demands[self.calls % len(self.demands)], dtype=float)
        self.calls += 1
        ref = Reference(t, np.full(4, NAN), np.full(4, NAN), np.full(4, NAN), np.full(4, NAN))
        return ControlOutput(T_bar, np.full(4, NAN), np.full(4, NAN), ref)


def _assert_safe_actuator(msg, armed: bool) -> None:
    assert msg.get_type() == "HIL_ACTUATOR_CONTROLS"
    wire = msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    parsed = mavlink.MAVLink(None).parse_buffer(bytearray(wire))[0]  # what the simulator reads
    for controls in (list(msg.controls), list(parsed.controls)):
        assert len(controls) == 16
        assert all(math.isfinite(c) and -1.0 <= c <= 1.0 for c in controls[:5]), controls
        assert controls[5:] == [0.0] * 11
        if not armed:
            assert controls[:5] == [0.0] * 5
    assert bool(parsed.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed


class CoreBench:
    """The autopilot's core in process; ``sent``: every message it had for the simulator."""

    def __init__(self):
        self.core = AutopilotCore(AutopilotConfig.load(), Origin.load())
        self.sent = []

    def step(self, time_usec: int, dt: float) -> None:
        self.sent += self.core.step(time_usec, dt, []).sim


@pytest.fixture
def bench():
    return CoreBench()


@pytest.mark.parametrize("mode", [Mode.HOLD, Mode.MISSION, Mode.SURFACE])
def test_forced_controller_output_never_reaches_the_thrusters(bench, monkeypatch, mode):
    core = bench.core
    forced = ForcedController(HOSTILE_DEMANDS)
    monkeypatch.setattr(core.flight, "build_controller", lambda: forced)
    core.state.armed = True
    core.state.last_tick_wall = core.clock()
    if mode is Mode.MISSION:  # a mission that does not end within the steps below
        lat, lon, _ = core.origin.to_global_int(0.0, 0.0, 0.0)
        items = [MissionItem(0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_LOITER_UNLIM, 0, 1, 0, 0, 0,
                             math.nan, lat, lon, -5.0)]
        assert core.upload_mission(items)[0] == mavlink.MAV_MISSION_ACCEPTED
    core.commander.enter_mode(mode)
    for k in range(3 * len(HOSTILE_DEMANDS)):
        bench.step((k + 1) * DT_US, 0.02)
        T = core.state.T_applied
        assert np.all(np.isfinite(T)) and np.all(np.abs(T) <= 1.0)
    assert forced.calls == 3 * len(HOSTILE_DEMANDS)
    assert len(bench.sent) == forced.calls
    for msg in bench.sent:
        _assert_safe_actuator(msg, armed=True)
    # what the demands were: the saturation, not the controller, made them safe
    assert any(not np.all(np.isfinite(d)) or np.max(np.abs(d)) > 1 for d in HOSTILE_DEMANDS)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("armed", [True, False])
def test_raw_demand_is_saturated_by_the_last_line(bench, monkeypatch, armed):
    """The demand computation bypassed: the last line alone (and the manual
    path, which has no finiteness filter of its own)."""
    core = bench.core
    core.state.armed = armed
    demands = iter(HOSTILE_DEMANDS)
    monkeypatch.setattr(core, "_demand", lambda dt: np.array(next(demands), dtype=float))
    for k in range(len(HOSTILE_DEMANDS)):
        bench.step((k + 1) * DT_US, 0.0)
    monkeypatch.undo()
    core.state.armed = armed
    core.commander.enter_mode(Mode.MANUAL)
    for k, value in enumerate((NAN, INF, -INF, 1e9, 1e308)):
        # sticks no MANUAL_CONTROL can carry, past PilotInput.set's checks
        core.pilot._sticks = Sticks(value, -value, -value, 1.0)
        core.pilot.wall = core.clock()
        bench.step((100 + k) * DT_US, 0.02)
    assert len(bench.sent) == len(HOSTILE_DEMANDS) + 5
    for msg in bench.sent:
        _assert_safe_actuator(msg, armed=armed)


float_arrays = arrays(dtype=st.sampled_from([np.float64, np.float32, np.float16]),
                      shape=array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6))


@settings(max_examples=300, deadline=None)
@given(float_arrays)
def test_saturate_is_finite_bounded_and_exact_inside(values):
    out = saturate(values)
    assert out.shape == values.shape
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
    x = values.astype(float)
    finite = np.isfinite(x)
    np.testing.assert_array_equal(out[~finite], 0.0)
    np.testing.assert_array_equal(out[finite], np.clip(x[finite], -1.0, 1.0))


@settings(max_examples=300, deadline=None)
@given(arrays(dtype=st.sampled_from([np.float64, np.float32]), shape=5),
       st.booleans(), st.integers(0, 2**64 - 1), st.booleans(), st.booleans())
def test_actuator_message_is_always_safe(values, armed, time_usec, lockstep, as_list):
    link = SimLink()
    msg = link.actuator_message(time_usec, values.tolist() if as_list else values, armed, lockstep)
    _assert_safe_actuator(msg, armed)
    assert msg.time_usec == time_usec and msg.flags == (1 if lockstep else 0)
    assert link.last_actuator is msg
    if armed:
        expected = saturate(values.astype(float))
        np.testing.assert_allclose(list(msg.controls)[:5], expected, rtol=0, atol=0)
