"""Start the real programs as a user does and talk to them over loopback.

``HilSession`` launches ``uuv-sim`` and ``uuv-autopilot`` (the installed
console scripts, or ``python -m`` when they are not on PATH) on free ports,
opens a ground-station link (pymavlink, listening like QGroundControl) and
records the telemetry the tests assert on; ``RelayedSession`` puts
tests/support/lossy_relay.py relays between the autopilot and its peers.
"""
from __future__ import annotations

import math
import os
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from uuv_core.mavlink.mission import MISSION_STARTS
from uuv_core.mavlink.modes import Mode
from autopilot.reference import Helix
from uuv_core.mavlink.ctrl import CTRL_LAYOUT
from uuv_core.mavlink.fields import decode_text
from gcs_tools.flight_record import record_from_messages
from gcs_tools.processes import free_udp_port, program  # noqa: F401 -- re-exported for the tests
from gcs_tools.vehicle_link import VehicleLink, helix_mission_items
from uuv_core.geodesy import Origin
from uuv_core.signing import Signing

from tests.support.lossy_relay import LossyRelay

RECORDED = {"HIL_STATE_QUATERNION", "DEBUG_FLOAT_ARRAY", "STATUSTEXT", "HEARTBEAT", "SYS_STATUS",
            "SERVO_OUTPUT_RAW", "COMMAND_ACK", "MISSION_ITEM_REACHED", "MISSION_CURRENT"}


class HilSession:
    def __init__(self, workdir: Path, noise: bool = False, sim_args=(), autopilot_args=(), record: bool = True,
                 signing_key: Path | None = None, autopilot_program=None):
        self.workdir = Path(workdir)
        #: the command that starts the autopilot, before its arguments (default: uuv-autopilot)
        self.autopilot_program = list(autopilot_program) if autopilot_program else program("uuv-autopilot",
                                                                                            "autopilot")
        #: a MAVLink 2 signing key file for all three ends (None: unsigned)
        self.signing_key = signing_key
        self.sim_port, self.gcs_port = free_udp_port(), free_udp_port()
        self.noise = noise
        self.record = record
        self.sim_args, self.autopilot_args = list(sim_args), list(autopilot_args)
        if "--state-dir" not in self.autopilot_args:
            # the autopilot's parameters and mission persist in the session's
            # folder (kept when the autopilot is started again), never the user's
            self.autopilot_args += ["--state-dir", str(self.workdir / "autopilot-state")]
        if signing_key is not None:
            self.sim_args += ["--signing-key", str(signing_key)]
            self.autopilot_args += ["--signing-key", str(signing_key)]
        self.messages = defaultdict(list)  # type -> [(wall time, msg)]
        self._lock = threading.Lock()
        self.sim = self.autopilot = self.link = None
        self.origin = Origin.load()

    # -- processes -----------------------------------------------------------
    def start_sim(self) -> None:
        args = program("uuv-sim", "sim_vehicle") + ["--port", str(self.sim_port)] + self.sim_args
        if not self.noise:
            args.append("--no-noise")
        self.sim_out = open(self.workdir / f"sim-{time.monotonic_ns()}.log", "w")
        self.sim = subprocess.Popen(args, stdout=self.sim_out, stderr=subprocess.STDOUT, env=_env())

    def start_autopilot(self) -> None:
        args = self.autopilot_program + ["--sim", f"127.0.0.1:{self.sim_port}",
                                         "--gcs", f"127.0.0.1:{self.gcs_port}"] + self.autopilot_args
        self.ap_out = open(self.workdir / f"autopilot-{time.monotonic_ns()}.log", "w")
        self.autopilot = subprocess.Popen(args, stdout=self.ap_out, stderr=subprocess.STDOUT, env=_env())

    def start(self, sim: bool = True) -> "HilSession":
        if sim:
            self.start_sim()
        self.start_autopilot()
        signing = None if self.signing_key is None else Signing.from_key_file(self.signing_key, "gcs", links=("vehicle",))
        self.link = VehicleLink(f"udpin:127.0.0.1:{self.gcs_port}", on_message=self._record, signing=signing)
        self.link.wait_heartbeat(20.0)
        return self

    def _record(self, msg) -> None:
        kind = msg.get_type()
        if kind in RECORDED and (self.record or kind == "STATUSTEXT"):
            with self._lock:
                self.messages[kind].append((time.monotonic(), msg))

    def stop(self) -> None:
        if self.link is not None:
            self.link.close()
        for proc in (self.autopilot, self.sim):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
        for f in (getattr(self, "sim_out", None), getattr(self, "ap_out", None)):
            if f is not None:
                f.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def sim_log(self) -> str:
        if not self.sim_out.closed:
            self.sim_out.flush()
        return Path(self.sim_out.name).read_text()

    # -- recorded telemetry --------------------------------------------------
    def recorded(self, kind: str, since: float = 0.0) -> list:
        with self._lock:
            return [m for t, m in self.messages[kind] if t >= since]

    def statustexts(self, since: float = 0.0) -> list[str]:
        return [decode_text(m.text) for m in self.recorded("STATUSTEXT", since)]

    def wait_statustext(self, fragment: str, timeout: float, since: float = 0.0) -> float | None:
        """Wall time at which a STATUSTEXT containing ``fragment`` arrived."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for t, m in self.messages["STATUSTEXT"]:
                    if t >= since and fragment in decode_text(m.text):
                        return t
            time.sleep(0.02)
        return None

    def mission_time(self) -> float:
        """The mission time of the latest CTRL array received (NaN before any)."""
        with self._lock:
            ctrl = self.messages["DEBUG_FLOAT_ARRAY"]
            return float(ctrl[-1][1].data[CTRL_LAYOUT["mission_time"].start]) if ctrl else math.nan

    def wait_mission_time(self, t: float, timeout: float) -> float:
        """Wait until the mission has reached mission time ``t``; the mission time seen."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            now = self.mission_time()
            if now >= t:
                return now
            time.sleep(0.002)
        raise AssertionError(f"mission time {t} s not reached within {timeout} s (at {self.mission_time()})")

    def flight_record(self, scenario: str = "hil"):
        """The mission flown so far as a RunRecord (truth and CTRL joined)."""
        return record_from_messages(self.recorded("HIL_STATE_QUATERNION") + self.recorded("DEBUG_FLOAT_ARRAY"),
                                    self.origin, "fbstt", scenario)

    # -- a whole mission -----------------------------------------------------
    def arm_when_ready(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.link.arm(True) == 0:
                return
            time.sleep(0.2)
        raise AssertionError("the autopilot never accepted arming")

    def fly_helix(self, timeout: float = 240.0, start: str = "clock", **helix) -> float:
        """Upload the paper's helix, arm, start it (``start``: MIS_START, by
        default the paper's set-up, on the clock), wait for its end; the wall
        time it took."""
        assert self.link.param_set("MIS_START", MISSION_STARTS.index(start)) is not None
        result = self.link.upload_mission(helix_mission_items(self.origin, **helix))
        assert result == 0, f"mission upload refused: MAV_MISSION_RESULT {result}"
        self.arm_when_ready()
        start = time.monotonic()
        assert self.link.set_mode(Mode.MISSION) == 0
        assert self.wait_statustext("mission complete", timeout, since=start) is not None, \
            f"mission did not complete; sim log:\n{self.sim_log()[-2000:]}"
        return time.monotonic() - start


class RelayedSession(HilSession):
    """A HilSession whose autopilot reaches the simulator and/or its ground
    stations through relays (make them with :meth:`relay_sim` and
    :meth:`relay_gcs` before :meth:`start`)."""

    def __init__(self, workdir, **kwargs):
        super().__init__(workdir, **kwargs)
        self.sim_relay: LossyRelay | None = None
        self.gcs_relays: list[LossyRelay] = []

    def relay_sim(self, **impairments) -> LossyRelay:
        """The autopilot -> relay -> simulator path."""
        self.sim_relay = LossyRelay(0, ("127.0.0.1", self.sim_port), **impairments)
        return self.sim_relay

    def relay_gcs(self, port: int | None = None, **impairments) -> LossyRelay:
        """The autopilot -> relay -> ground station (listening on ``port``,
        default the session's own VehicleLink) path."""
        relay = LossyRelay(0, ("127.0.0.1", port or self.gcs_port), **impairments)
        self.gcs_relays.append(relay)
        return relay

    def start_autopilot(self) -> None:
        sim = self.sim_relay.address if self.sim_relay else f"127.0.0.1:{self.sim_port}"
        gcs = [r.address for r in self.gcs_relays] or [f"127.0.0.1:{self.gcs_port}"]
        args = self.autopilot_program + ["--sim", sim]
        for address in gcs:
            args += ["--gcs", address]
        self.ap_out = open(self.workdir / f"autopilot-{time.monotonic_ns()}.log", "w")
        self.autopilot = subprocess.Popen(args + self.autopilot_args, stdout=self.ap_out,
                                          stderr=subprocess.STDOUT, env=_env())

    def stop(self) -> None:
        super().stop()
        for relay in [self.sim_relay, *self.gcs_relays]:
            if relay is not None:
                relay.close()


def helix_rms(record, last: float = 50.0) -> float:
    """RMS 3-D error of the truth against the paper's analytic helix at the
    mission time of each step, over the mission's last ``last`` seconds."""
    helix = Helix()
    e = np.array([helix.sample(t).p for t in record.t]) - record.p_true
    tail = record.t >= record.t[-1] - last
    return float(np.sqrt(np.mean(np.sum(e[tail, :3] ** 2, axis=1))))


def _env() -> dict:
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def mavproxy_path() -> str | None:
    """MAVProxy's console script (installed by the test extras), or None."""
    import shutil
    import sys

    path = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    return path if Path(path).exists() else None


class MavproxyConsole:
    """MAVProxy from PyPI listening on 127.0.0.1:``port``, driven through its
    console (stdin) as a user types; its output goes to ``workdir/mavproxy.log``.
    A context manager: MAVProxy is stopped on exit, whatever failed."""

    def __init__(self, workdir: Path, port: int, modules: str):
        self.log_path = Path(workdir) / "mavproxy.log"
        self._out = open(self.log_path, "w")
        self.proc = subprocess.Popen([mavproxy_path(), f"--master=udpin:127.0.0.1:{port}",
                                      f"--state-basedir={workdir}", f"--default-modules={modules}"],
                                     stdin=subprocess.PIPE, stdout=self._out, stderr=subprocess.STDOUT, text=True,
                                     cwd=workdir, env=_env())

    def say(self, command: str, settle: float) -> None:
        """Type ``command`` and give MAVProxy ``settle`` s to act on it."""
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        time.sleep(settle)

    def log(self) -> str:
        self._out.flush()
        return self.log_path.read_text()

    def __enter__(self) -> "MavproxyConsole":
        return self

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:  # MAVProxy's threads can ignore SIGTERM
            self.proc.kill()
            self.proc.wait(5)
        self._out.close()
