"""SIGKILL at random moments during parameter writes and mission uploads
(issue 24's goal: no acknowledged change lost).

The autopilot is the real program (``autopilot.__main__.main``, its real UDP
sockets, files, fsync and rename), started by a multiprocessing
*forkserver* that imported it once: a start costs a fork and the core's
construction, not the interpreter's imports, so hundreds of kills fit a
test.  The ground station is pymavlink on a UDP port the autopilot sends to
(``--gcs``); it does one operation at a time (a PARAM_SET answered by its
PARAM_VALUE, or a whole mission upload answered by its MISSION_ACK), keeps
what was acknowledged, and kills the autopilot either right after an
acknowledgement or at a random moment within an operation.  At the next
start it reads every parameter it touched and downloads the mission: each
must be the last acknowledged value, or the one whose acknowledgement the
kill may have cut off.
"""
from __future__ import annotations

import multiprocessing
import os
import random
import struct
import time
from dataclasses import dataclass, field

from pymavlink import mavutil

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M

#: parameters changed by the stream (floats whose small changes the config accepts)
POOL = ("SMC_K1", "SMC_K2", "KIN_K", "MIS_SPEED", "SMC_LAMBDA")


def run_autopilot(argv) -> None:  # the forkserver's child
    from autopilot.__main__ import main

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # its start-up lines, hundreds of times
    os._exit(main(argv))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


@dataclass
class Tally:
    kills: int = 0
    after_ack: int = 0
    mid_operation: int = 0
    acked_params: int = 0
    acked_missions: int = 0
    cut_off: int = 0  #: changes in flight at a kill that came back (written, ACK not seen)
    lost: list = field(default_factory=list)


class KillHarness:
    def __init__(self, state_dir, seed: int = 24, system_id: int = 1):
        self.state_dir = str(state_dir)
        self.rng = random.Random(seed)
        self.origin = Origin.load()
        self.gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.gcs.port.getsockname()[1]
        self.context = multiprocessing.get_context("forkserver")
        self.context.set_forkserver_preload(["autopilot.__main__", "tests.support.kill_harness"])
        self.proc = None
        self.acked: dict[str, float] = {}
        self.mission: list[tuple] = []  #: the acknowledged mission as (x, y, z)
        self.pending: tuple | None = None  #: ("param", name, value) or ("mission", items) in flight
        self.tally = Tally()
        self.defaults: dict[str, float] = {}

    # -- the autopilot -----------------------------------------------------------------
    def start(self) -> None:
        argv = ["--state-dir", self.state_dir, "--sim", "127.0.0.1:9", "--gcs", f"127.0.0.1:{self.port}",
                "--duration", "600"]
        self.proc = self.context.Process(target=run_autopilot, args=(argv,), daemon=True)
        self.proc.start()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            msg = self.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == 1:
                return
        raise AssertionError("the autopilot sent no HEARTBEAT within 30 s")

    def kill(self) -> None:
        self.proc.kill()  # SIGKILL
        self.proc.join(10)
        self.tally.kills += 1
        self._drain()

    def close(self) -> None:
        if self.proc is not None and self.proc.is_alive():
            self.proc.kill()
            self.proc.join(10)
        self.gcs.close()

    def _drain(self) -> None:
        while self.gcs.recv_match(blocking=False) is not None:
            pass

    # -- the ground station ------------------------------------------------------------
    def _wait(self, accept, timeout: float = 3.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.gcs.recv_match(blocking=True, timeout=0.05)
            if msg is not None and accept(msg):
                return msg
        return None

    def read_param(self, name: str) -> float:
        for _ in range(5):
            self.gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
            msg = self._wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 1.0)
            if msg is not None:
                return msg.param_value
        raise AssertionError(f"no PARAM_VALUE for {name}")

    def set_param(self, name: str, value: float, kill_after: float | None) -> float | None:
        """The acknowledged value, or None if killed first."""
        self.pending = ("param", name, f32(value))
        self.gcs.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        if kill_after is not None:
            msg = self._wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, kill_after)
            if msg is None:
                return None
        else:
            msg = self._wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)
            assert msg is not None, f"PARAM_SET {name} not answered"
        self.pending = None
        self.acked[name] = msg.param_value
        self.tally.acked_params += 1
        return msg.param_value

    def mission_items(self) -> list[tuple]:
        lat, lon = round(self.origin.latitude * 1e7), round(self.origin.longitude * 1e7)
        return [(lat + self.rng.randrange(-500, 500), lon + self.rng.randrange(-500, 500),
                 -float(self.rng.randrange(1, 20)) / 2) for _ in range(self.rng.randrange(1, 5))]

    def upload(self, items: list[tuple], kill_after: float | None) -> bool:
        """True once acknowledged; False if killed first (at ``kill_after`` s into it)."""
        self.pending = ("mission", items)
        end = None if kill_after is None else time.monotonic() + kill_after
        self.gcs.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
        while True:
            left = 3.0 if end is None else end - time.monotonic()
            if left <= 0:
                return False
            msg = self._wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                             min(left, 3.0))
            if msg is None:
                if end is not None and time.monotonic() >= end:
                    return False
                raise AssertionError("mission upload stalled")
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == M.MAV_MISSION_ACCEPTED, f"mission refused: {msg.type}"
                self.pending = None
                self.mission = list(items)
                self.tally.acked_missions += 1
                return True
            x, y, z = items[msg.seq]
            self.gcs.mav.mission_item_int_send(1, 1, msg.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                               M.MAV_CMD_NAV_WAYPOINT, int(msg.seq == 0), 1, 0.0, 0.0, 0.0,
                                               float("nan"), x, y, z, M.MAV_MISSION_TYPE_MISSION)

    def download(self) -> list[tuple]:
        for _ in range(5):
            self.gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
            count = self._wait(lambda m: m.get_type() == "MISSION_COUNT", 1.0)
            if count is None:
                continue
            items = []
            for seq in range(count.count):
                self.gcs.mav.mission_request_int_send(1, 1, seq, M.MAV_MISSION_TYPE_MISSION)
                msg = self._wait(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq, 1.0)
                if msg is None:
                    break
                items.append((msg.x, msg.y, msg.z))
            else:
                self.gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
                return items
        raise AssertionError("mission download failed")

    # -- the check ---------------------------------------------------------------------
    def check(self) -> None:
        """After a start: every acknowledged change there (or the one in flight at the kill)."""
        pending, self.pending = self.pending, None
        for name in POOL:
            got = self.read_param(name)
            want = self.acked.get(name, self.defaults.get(name))
            if pending is not None and pending[0] == "param" and pending[1] == name and got == pending[2]:
                if got != want:
                    self.tally.cut_off += 1
                self.acked[name] = got
            elif want is not None and got != want:
                self.tally.lost.append(f"kill {self.tally.kills}: {name} = {got}, acknowledged {want}")
        mission = self.download()
        if pending is not None and pending[0] == "mission" and mission == pending[1]:
            if mission != self.mission:
                self.tally.cut_off += 1
            self.mission = mission
        elif mission != self.mission:
            self.tally.lost.append(f"kill {self.tally.kills}: mission {mission}, acknowledged {self.mission}")

    def round(self) -> None:
        """Start, check, a few changes, a kill at a random moment."""
        self.start()
        if not self.defaults:
            self.defaults = {name: self.read_param(name) for name in POOL}
        self.check()
        operations = self.rng.randrange(1, 5)
        mid = self.rng.random() < 0.6  # else right after the last acknowledgement
        for i in range(operations):
            last = i == operations - 1
            kill_after = self.rng.uniform(0.0, 0.004 if self.rng.random() < 0.5 else 0.03) if mid and last else None
            if self.rng.random() < 0.7:
                name = self.rng.choice(POOL)
                value = self.defaults[name] * (1.0 + self.rng.randrange(-300, 300) / 1000.0)
                self.set_param(name, value, kill_after)
            else:
                self.upload(self.mission_items(), kill_after)
        if mid:
            self.tally.mid_operation += 1
        else:
            self.tally.after_ack += 1
        self.kill()


__all__ = ["KillHarness", "POOL", "Tally", "run_autopilot"]
