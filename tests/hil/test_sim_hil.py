"""The simulator's end of the HIL link (docs/hil_protocol.md), end to end.

Each test starts the real program (``python -m sim_vehicle --port P ...``) and
plays the autopilot with a pymavlink client written here.
"""
from __future__ import annotations

import math
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim_vehicle.configuration import HilSettings, SimConfig
from sim_vehicle.hil import HilSimulator, Mode
from sim_vehicle.hil_commands import pwm_to_thrust
from uuv_core.mavlink.hil import FREEWHEEL as FREEWHEEL_BIT
from uuv_core.config import ConfigError, Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.underwater import mag_to_heading, pressure_hpa_to_depth

ROOT = Path(__file__).resolve().parents[2]
DT_US = 20_000
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
FORWARD = [1.0, 1.0, 1.0, 1.0, 0.0]  # the four vectored thrusters together: pure surge
ORIGIN = Origin.load("site.toml")


def free_port() -> int:
    """A UDP port nobody uses now (pymavlink's udpin cannot bind port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class SimProcess:
    """``python -m sim_vehicle`` on a free port, its console collected."""

    def __init__(self, *args: str):
        self.port = free_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicle", "--port", str(self.port), *args],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[tuple[float, str]] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.wait_line("waiting for an autopilot on", timeout=20.0)

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append((time.monotonic(), line.rstrip("\n")))

    def find(self, text: str) -> tuple[float, str] | None:
        with self._lock:
            for entry in self.lines:
                if text in entry[1]:
                    return entry
        return None

    def wait_line(self, text: str, timeout: float) -> tuple[float, str]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            found = self.find(text)
            if found:
                return found
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        raise AssertionError(f"no console line with {text!r} within {timeout} s; got:\n{self.output()}")

    def output(self) -> str:
        with self._lock:
            return "\n".join(line for _, line in self.lines)

    def stop(self, timeout: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self._reader.join(2.0)
        return code


class Autopilot:
    """The test's autopilot: a UDP socket with pymavlink encoding and parsing."""

    def __init__(self, port: int, system: int = 1, component: int = 1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.target = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(self, srcSystem=system, srcComponent=component)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.queue: list = []

    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.target)

    def close(self) -> None:
        self.sock.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)

    def reply(self, time_usec: int, controls=(0.0,) * 5, armed: bool = True) -> None:
        full = [float(c) for c in controls] + [0.0] * (16 - len(controls))
        self.mav.hil_actuator_controls_send(time_usec, full, ARMED if armed else 0, 1)

    def recv(self, timeout: float):
        """The next message (with ``.wall``, its arrival time), or None."""
        end = time.monotonic() + timeout
        while not self.queue:
            left = end - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                return None
            now = time.monotonic()
            for msg in self.parser.parse_buffer(bytearray(data)) or []:
                assert msg.get_type() != "BAD_DATA", "the simulator sent something unparsable"
                msg.wall = now
                self.queue.append(msg)
        return self.queue.pop(0)

    def batch(self, timeout: float = 3.0, after: int = -1) -> list:
        """The messages of one step's datagram (its sensors, HIL_SENSOR the
        last of them, then the step before's truth) for a time_usec >
        ``after`` (earlier steps' datagrams, e.g. resends, are skipped)."""
        end = time.monotonic() + timeout
        out: list = []
        while True:
            msg = self.recv(end - time.monotonic())
            assert msg is not None, f"no step batch within {timeout} s (after {after})"
            out.append(msg)
            if msg.get_type() == "HIL_SENSOR":
                out += self.queue  # the rest of its datagram (recv queues one datagram at a time)
                self.queue.clear()
                if msg.time_usec > after:
                    return out
                out = []

    def drain(self, duration: float) -> list:
        out, end = [], time.monotonic() + duration
        while (msg := self.recv(end - time.monotonic())) is not None:
            out.append(msg)
        return out


@pytest.fixture
def start_sim():
    started: list[SimProcess] = []
    clients: list[Autopilot] = []

    def start(*args: str) -> tuple[SimProcess, Autopilot]:
        sim = SimProcess(*args)
        started.append(sim)
        client = Autopilot(sim.port)
        clients.append(client)
        return sim, client

    yield start
    for client in clients:
        client.close()
    for sim in started:
        sim.stop()


def stamp(msg) -> int:
    return msg.usec if msg.get_type() == "VISION_POSITION_ESTIMATE" else msg.time_usec


def truth_of(batch: list):
    return next(m for m in batch if m.get_type() == "HIL_STATE_QUATERNION")


def sensor_of(batch: list):
    return next(m for m in batch if m.get_type() == "HIL_SENSOR")


def truth_psi(hsq) -> float:
    w, _, _, z = hsq.attitude_quaternion
    return 2.0 * math.atan2(z, w)


def truth_depth(hsq) -> float:
    return ORIGIN.altitude - hsq.alt / 1000.0


def angle_diff(a: float, b: float) -> float:
    return (a - b + math.pi) % (2 * math.pi) - math.pi


def fly(client: Autopilot, batch: list, steps: int, controls=FORWARD, armed=True) -> list:
    """Answer ``steps`` steps in lockstep; each next step must be exactly dt later."""
    for _ in range(steps):
        usec = sensor_of(batch).time_usec
        client.reply(usec, controls, armed)
        batch = client.batch(after=usec)
        assert sensor_of(batch).time_usec == usec + DT_US
    return batch


def summary_counter(sim: SimProcess, name: str) -> int:
    line = sim.find("stopped at t =")
    assert line, sim.output()
    return int(line[1].split(f"{name} ")[1].split(",")[0])


# -- lockstep ---------------------------------------------------------------
def test_lockstep_order_timing_and_thrust(start_sim):
    sim, client = start_sim()
    time.sleep(0.3)
    assert client.drain(0.1) == []  # nothing before contact
    client.heartbeat()
    batch = client.batch()
    assert sensor_of(batch).time_usec == 0  # it did not step while waiting

    # the contract's order: VPE (10 Hz), ODOMETRY (10 Hz), HIL_SENSOR, then
    # the step before's truth (step 0 has no step before)
    full = ["VISION_POSITION_ESTIMATE", "ODOMETRY", "HIL_SENSOR", "HIL_STATE_QUATERNION"]
    for k in range(12):
        usec = sensor_of(batch).time_usec
        assert usec == k * DT_US
        kinds = [m.get_type() for m in batch]
        assert kinds == (full if k % 5 == 0 else full[2:])[:len(full) - (k == 0)]
        if k:
            assert truth_of(batch).time_usec == usec - DT_US
        assert all(stamp(m) == usec for m in batch if m.get_type() != "HIL_STATE_QUATERNION")
        assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 25 for m in batch)
        if k == 3:  # no reply: time does not advance (only resends of this step)
            held = client.drain(0.2)
            assert held and all(stamp(m) == usec - (m.get_type() == "HIL_STATE_QUATERNION") * DT_US for m in held)
        client.reply(usec, FORWARD, armed=False)
        batch = client.batch(after=usec)

    # disarmed replies (full controls): the vehicle does not move
    batch = fly(client, batch, 40, FORWARD, armed=False)
    hsq = truth_of(batch)
    assert (hsq.vx, hsq.vy, hsq.vz) == (0, 0, 0)
    lat0 = hsq.lat
    # full forward thrust, armed: surge builds up (psi = 0: north)
    batch = fly(client, batch, 100, FORWARD, armed=True)
    hsq = truth_of(batch)
    assert hsq.vx > 50 and abs(hsq.vy) <= 1  # cm/s
    assert hsq.lat > lat0
    assert sensor_of(batch).xacc > 0.0 or hsq.vx > 100


# -- decoding -----------------------------------------------------------------
@pytest.mark.parametrize("noise", [False, True])
def test_decoding_matches_truth(start_sim, noise):
    args = ["--initial-pose", "3", "-4", "12.5", "2.0"] + ([] if noise else ["--no-noise"])
    sim, client = start_sim(*args)
    client.heartbeat()
    batch = client.batch()
    bound = 0.1 if noise else 0.0  # the paper's rand[-0.1, 0.1] on x, y, z, psi
    errors = {"depth": [], "heading": [], "x": [], "y": []}
    turn_and_dive = [0.5, -0.5, -0.5, 0.5, 0.8]
    for _ in range(60):
        # step k's truth comes with step k+1's sensors
        after = fly(client, batch, 1, turn_and_dive)
        hsq, hs = truth_of(after), sensor_of(batch)
        assert hsq.time_usec == hs.time_usec
        assert hs.fields_updated == 0x3FF  # accel, gyro, mag, pressure: all at 50 Hz
        errors["depth"].append(pressure_hpa_to_depth(hs.abs_pressure) - truth_depth(hsq))
        errors["heading"].append(angle_diff(mag_to_heading(hs.xmag, hs.ymag), truth_psi(hsq)))
        assert hs.zmag == pytest.approx(0.45)
        if not noise:
            assert hs.zgyro == pytest.approx(hsq.yawspeed, abs=1e-6)
        north, east, _ = ORIGIN.to_local(hsq.lat * 1e-7, hsq.lon * 1e-7, hsq.alt / 1000.0)
        for msg in batch:
            if msg.get_type() == "VISION_POSITION_ESTIMATE":
                errors["x"].append(msg.x - north)
                errors["y"].append(msg.y - east)
                assert all(math.isnan(a) for a in (msg.z, msg.roll, msg.pitch, msg.yaw))
                cov = list(msg.covariance)
                expected = 0.1 ** 2 / 3 if noise else 0.0
                assert cov[0] == pytest.approx(expected) and cov[6] == pytest.approx(expected)
                assert all(math.isnan(c) for i, c in enumerate(cov) if i not in (0, 6))
            if msg.get_type() == "ODOMETRY":
                assert msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED
                assert msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
                assert msg.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
                assert all(math.isnan(a) for a in (msg.x, msg.y, msg.z, *msg.q, msg.rollspeed))
                cov = list(msg.velocity_covariance)
                assert all(math.isnan(c) for i, c in enumerate(cov) if i not in (0, 6, 11))
                # body velocity vs the truth's NED velocity rotated into the body
                psi = truth_psi(hsq)
                u = (hsq.vx * math.cos(psi) + hsq.vy * math.sin(psi)) / 100.0
                w = hsq.vz / 100.0
                tolerance = 0.06 if noise else 0.011  # cm/s quantisation; 5 sigma of the DVL
                assert msg.vx == pytest.approx(u, abs=tolerance)
                assert msg.vz == pytest.approx(w, abs=tolerance)
        batch = after
    hsq = truth_of(batch)
    assert hsq.yawspeed > 0.05 and hsq.vz > 5  # it turned and dived
    # tolerances: alt in mm, lat/lon in 1e-7 deg (~1 cm), float32 fields
    for name, tolerance in (("depth", 2e-3), ("heading", 1e-5), ("x", 0.012), ("y", 0.012)):
        worst = max(abs(e) for e in errors[name])
        assert worst <= bound + tolerance, (name, worst)
        if noise:
            assert worst > 0.02, (name, worst)  # the noise is really there


# -- resend -------------------------------------------------------------------
def test_unanswered_step_is_resent_unchanged(start_sim):
    sim, client = start_sim()
    client.heartbeat()
    batch = fly(client, client.batch(), 5)
    usec = sensor_of(batch).time_usec
    first = sensor_of(batch)
    again = client.batch(timeout=1.0)
    resent = sensor_of(again)
    assert resent.time_usec == usec  # time did not advance
    assert 0.02 < resent.wall - first.wall < 0.3  # resend_timeout = 0.05 s
    assert [bytes(m.get_payload()) for m in again] == [bytes(m.get_payload()) for m in batch[-len(again):]]
    client.reply(usec, FORWARD)
    assert sensor_of(client.batch(after=usec)).time_usec == usec + DT_US


# -- a new peer, PWM replies ----------------------------------------------------
def test_follows_a_restarted_autopilot_that_answers_with_servo_output(start_sim):
    sim, first = start_sim("--quiet")
    first.heartbeat()
    batch = fly(first, first.batch(), 5)
    usec = sensor_of(batch).time_usec
    first.close()  # the autopilot dies; a new one starts on another port
    second = Autopilot(sim.port)
    try:
        second.heartbeat()
        batch = second.batch(timeout=1.0)
        assert sensor_of(batch).time_usec == usec  # the pending step, now sent to the new peer
        sim.wait_line("autopilot now at", timeout=1.0)
        for _ in range(60):  # SERVO_OUTPUT_RAW with the step's low 32 bits is a lockstep reply
            usec = sensor_of(batch).time_usec
            second.mav.servo_output_raw_send(usec & 0xFFFFFFFF, 0, 1900, 1900, 1900, 1900, 1500, 0, 0, 0)
            batch = second.batch(after=usec)
            assert sensor_of(batch).time_usec == usec + DT_US
        assert truth_of(batch).vx > 30
    finally:
        second.close()


# -- dead autopilot -----------------------------------------------------------
def test_dead_autopilot_freewheels_then_lockstep_resumes(start_sim):
    sim, client = start_sim("--quiet")
    client.heartbeat()
    batch = fly(client, client.batch(), 100)  # 2 s of full forward thrust
    vx_start = truth_of(batch).vx
    assert vx_start > 50
    silent_since = time.monotonic()
    wall, line = sim.wait_line("autopilot silent for", timeout=1.5)
    assert wall - silent_since < 1.5
    assert "holding zero thrust, freewheeling in real time" in line

    assert not sensor_of(batch).fields_updated & FREEWHEEL_BIT  # a lockstep step
    drained = client.drain(1.0)
    stream = [m for m in drained if m.get_type() == "HIL_STATE_QUATERNION"]
    stream = [m for m in stream if m.wall > wall + 0.05]
    assert len(stream) > 10
    # every step reached without us says so on the wire (HIL_SENSOR_UPDATED_RESET)
    freewheeled = [m for m in drained if m.get_type() == "HIL_SENSOR" and m.time_usec > sensor_of(batch).time_usec]
    assert len(freewheeled) > 10 and all(m.fields_updated & FREEWHEEL_BIT for m in freewheeled)
    assert all(m.fields_updated & 0x3FF == 0x3FF for m in freewheeled)  # the sensors' own bits as ever
    rate = (stream[-1].time_usec - stream[0].time_usec) * 1e-6 / (stream[-1].wall - stream[0].wall)
    assert 0.5 < rate < 1.6, rate  # about real time
    assert stream[-1].vx < stream[0].vx < vx_start  # zero thrust: surge decays

    # the autopilot is back: answer whatever arrives until the simulator says so
    end = time.monotonic() + 2.0
    while not sim.find("lockstep resumed") and time.monotonic() < end:
        msg = client.recv(0.05)
        if msg is not None and msg.get_type() == "HIL_SENSOR":
            client.reply(msg.time_usec, (0.0,) * 5)
    assert sim.find("lockstep resumed"), sim.output()
    # lockstep again: without replies the time stands still (resends only)
    client.drain(0.1)
    held = [m for m in client.drain(0.3) if m.get_type() == "HIL_SENSOR"]
    assert held and len({m.time_usec for m in held}) == 1, [m.time_usec for m in held]
    # (the step waited on may be the last freewheel step or the one our reply
    # for it drove, as the replies raced it); the steps our replies drive are
    # not marked
    batch = fly(client, client.batch(), 10)
    assert not sensor_of(batch).fields_updated & FREEWHEEL_BIT
    assert sim.stop() == 0
    assert summary_counter(sim, "freewheel_steps") >= len(freewheeled)


# -- real time ------------------------------------------------------------------
def test_realtime_speed_factor(start_sim):
    sim, client = start_sim("--realtime", "--speed", "2", "--quiet")
    client.heartbeat()
    client.batch()
    sensors = [m for m in client.drain(1.5) if m.get_type() == "HIL_SENSOR"]
    assert len(sensors) > 50
    rate = (sensors[-1].time_usec - sensors[0].time_usec) * 1e-6 / (sensors[-1].wall - sensors[0].wall)
    assert 1.4 < rate < 2.6, rate
    times = [m.time_usec for m in sensors]
    assert all(b - a == DT_US for a, b in zip(times, times[1:]))
    # no command yet: every step is at zero thrust without an autopilot, marked so
    assert all(m.fields_updated & FREEWHEEL_BIT for m in sensors)
    # commands flowing: the steps they drive are not marked
    for _ in range(30):
        client.reply(sensors[-1].time_usec, (0.0,) * 5)
        steps = [m for m in client.drain(0.05) if m.get_type() == "HIL_SENSOR"]
        sensors = steps or sensors
    assert not sensors[-1].fields_updated & FREEWHEEL_BIT


def test_rc_override_pwm_drives_the_vehicle_in_realtime(start_sim):
    sim, client = start_sim("--realtime", "--speed", "2", "--quiet")
    start = time.monotonic()
    last = None
    while time.monotonic() - start < 1.5:
        client.mav.rc_channels_override_send(1, 25, 1900, 1900, 1900, 1900, 1500, 0, 0, 0)
        for msg in client.drain(0.1):
            if msg.get_type() == "HIL_STATE_QUATERNION":
                last = msg
    assert last is not None
    assert last.vx > 50 and abs(last.vy) <= 2, last
    assert last.lat > 446000000


def test_pwm_mapping():
    assert np.allclose(pwm_to_thrust([1100, 1900, 1500, 1300, 1700]), [-1, 1, 0, -0.5, 0.5])
    assert np.allclose(pwm_to_thrust([0, 65535, 2500, 900, 1500]), [0, 0, 1, -1, 0])


# -- hostile input --------------------------------------------------------------
def _valid_packets(rng: random.Random) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=rng.choice([1, 42, 255]), srcComponent=rng.choice([1, 25, 190]))
    nan, inf = float("nan"), float("inf")
    weird = [nan, inf, -inf, 1e30, -1e30, 0.0, 1.0]
    msgs = [
        mav.heartbeat_encode(rng.randrange(50), rng.randrange(20), 255, 2**32 - 1, 255),
        mav.hil_actuator_controls_encode(rng.randrange(2**64), [rng.choice(weird) for _ in range(16)],
                                         rng.randrange(256), rng.randrange(2**64)),
        mav.rc_channels_override_encode(rng.randrange(256), rng.randrange(256),
                                        *[rng.randrange(65536) for _ in range(8)]),
        mav.servo_output_raw_encode(rng.randrange(2**32), rng.randrange(256),
                                    *[rng.randrange(65536) for _ in range(8)]),
        mav.hil_sensor_encode(0, *[rng.choice(weird) for _ in range(13)], rng.randrange(2**32)),
        mav.command_long_encode(1, 25, rng.randrange(65536), 0, *[rng.choice(weird) for _ in range(7)]),
        mav.statustext_encode(6, bytes(rng.randrange(256) for _ in range(50))),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def _hostile_datagrams(count: int, seed: int = 7) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for i in range(count):
        if i % 2 == 0:  # random bytes, sometimes dressed as a MAVLink frame
            data = bytearray(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
            if data and rng.random() < 0.5:
                data[0] = rng.choice([0xFD, 0xFE])
            out.append(bytes(data))
            continue
        packet = bytearray(rng.choice(_valid_packets(rng)))
        how = rng.randrange(6)
        if how == 0:  # flip bytes
            for _ in range(rng.randint(1, 3)):
                packet[rng.randrange(len(packet))] ^= 1 << rng.randrange(8)
        elif how == 1:  # truncate
            packet = packet[:rng.randrange(len(packet))]
        elif how == 2:  # a lying length byte (swallows what follows in a stream)
            packet[1] = rng.randrange(256)
        elif how == 3:  # junk incompat flags / message id
            packet[2 if rng.random() < 0.5 else 7] = rng.randrange(256)
        elif how == 4:  # trailing junk, or an incomplete second frame
            packet += bytes([0xFD, 255]) + bytes(rng.randrange(256) for _ in range(rng.randrange(20)))
        else:  # a valid frame with hostile content, left as it is
            pass
        out.append(bytes(packet))
    return out


def test_garbage_does_not_crash_and_lockstep_survives(start_sim):
    sim, client = start_sim("--quiet")
    client.heartbeat()
    batch = fly(client, client.batch(), 10)
    datagrams = _hostile_datagrams(2000)
    hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0

    def attack():
        nonlocal sent
        for i, data in enumerate(datagrams):
            hostile.sendto(data, ("127.0.0.1", sim.port))
            sent += 1
            if i % 20 == 19:
                time.sleep(0.005)

    attacker = threading.Thread(target=attack)
    attacker.start()
    # keep answering while under attack (best effort: the attacker may steal replies' turn)
    deadline = time.monotonic() + 10.0
    while attacker.is_alive() and time.monotonic() < deadline:
        msg = client.recv(0.05)
        if msg is not None and msg.get_type() == "HIL_SENSOR":
            client.reply(msg.time_usec, FORWARD)
    attacker.join()
    hostile.close()
    assert sent == 2000
    assert sim.proc.poll() is None, sim.output()

    # afterwards: exact lockstep
    client.heartbeat()
    client.drain(0.2)
    batch = fly(client, client.batch(), 20)
    assert truth_of(batch).vx > 0
    assert sim.stop() == 0
    assert summary_counter(sim, "bad") >= 900, sim.output()


# -- command line and config ----------------------------------------------------
def test_help_and_bad_arguments():
    run = [sys.executable, "-m", "sim_vehicle"]
    shown = subprocess.run(run + ["--help"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert shown.returncode == 0
    for word in ("HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "lockstep", "--realtime", "--no-noise",
                 "--initial-pose", "--duration", "--max-speed"):
        assert word in shown.stdout
    bad = subprocess.run(run + ["--speed", "nan"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--speed" in bad.stderr
    both = subprocess.run(run + ["--realtime", "--max-speed", "2"], cwd=ROOT, capture_output=True, text=True,
                          timeout=30)
    assert both.returncode == 2 and "--max-speed paces lockstep" in both.stderr
    both = subprocess.run(run + ["--speed", "2", "--max-speed", "2"], cwd=ROOT, capture_output=True, text=True,
                          timeout=30)
    assert both.returncode == 2 and "--max-speed paces lockstep" in both.stderr


def test_port_in_use_is_an_error(start_sim):
    sim, _ = start_sim("--quiet")
    second = subprocess.run([sys.executable, "-m", "sim_vehicle", "--port", str(sim.port)], cwd=ROOT,
                            capture_output=True, text=True, timeout=30)
    assert second.returncode == 2 and "cannot bind" in second.stderr


def test_duration_stops_the_simulator(start_sim):
    sim, client = start_sim("--duration", "0.2", "--no-noise")
    client.heartbeat()
    batch = fly(client, client.batch(), 10)
    assert sensor_of(batch).time_usec == 200_000
    assert truth_of(batch).time_usec == 180_000
    # the last step's truth has no next step to travel with: it comes alone
    last = [m for m in client.drain(0.5) if m.get_type() == "HIL_STATE_QUATERNION"]
    assert [m.time_usec for m in last] == [200_000]
    assert sim.proc.wait(5.0) == 0
    assert "stopped at t = 0.20 s" in sim.output()


def test_hil_settings_are_validated():
    config = SimConfig.load()
    assert config.hil == HilSettings("127.0.0.1", 4560, 0.02, 0.05, 0.5, 1, 25, "site.toml", 0.001)
    base = Section.load("sim.toml").to_dict()["hil"]
    for change, message in (({"dt": 0.015}, "multiple of physics.dt"),
                            ({"resend_timeout": 2.0}, "must be < autopilot_timeout"),
                            ({"port": 0}, "hil.port"),
                            ({"component_id": 300}, "hil.component_id")):
        section = Section.from_dict({"hil": {**base, **change}}, "sim.toml").section("hil")
        with pytest.raises(ConfigError, match=message):
            HilSettings.from_config(section, 0.01)


# -- the loop in process, on a fake clock ----------------------------------------
class FakeLink:
    """A link whose wait() advances a fake clock; messages are injected."""

    address = "fake:0"

    def __init__(self):
        self.now = 0.0
        self.peer = None
        self.sent: list = []
        self.inbox: list = []
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=25)
        self._encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = mavlink.MAVLink(None)

    def write(self, buf):
        self.sent.append(self._parser.parse_buffer(bytearray(buf))[0])

    def send(self, msg):
        self.mav.send(msg)

    def send_many(self, messages):
        for msg in messages:
            self.mav.send(msg)

    def receive(self):
        inbox, self.inbox = self.inbox, []
        return inbox, 0

    def wait(self, timeout, poll_first=True):
        self.now += max(0.0, timeout)

    def inject(self, msg):
        parsed = self._parser.parse_buffer(bytearray(msg.pack(self._encoder)))[0]
        parsed._hil_from = ("127.0.0.1", 5000)
        self.inbox.append(parsed)

    def sensor_times(self):
        return [m.time_usec for m in self.sent if m.get_type() == "HIL_SENSOR"]


def test_loop_timing_on_a_fake_clock():
    link = FakeLink()
    sim = HilSimulator(SimConfig.load(), link, clock=lambda: link.now, say=lambda line: None)
    for _ in range(10):
        sim.poll_once()
    assert sim.mode is Mode.WAITING and link.sent == [] and link.now == pytest.approx(2.0)
    link.inject(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, 0, 0, 0, 0, 3))
    sim.poll_once()
    assert sim.mode is Mode.LOCKSTEP and link.sensor_times() == [0]
    contact = link.now
    while sim.mode is Mode.LOCKSTEP:
        sim.poll_once()
    # resent every 50 ms for the autopilot_timeout of silence, then freewheel
    timeout = sim.settings.autopilot_timeout
    assert link.now - contact == pytest.approx(timeout)
    times = link.sensor_times()
    resends = round(timeout / sim.settings.resend_timeout)
    assert resends - 1 <= sim.counters.resends <= resends and set(times[:-1]) == {0}
    assert times[-1] == DT_US  # the silent step is integrated at zero thrust at once
    while sim.t < 1.0 - 1e-9:
        sim.poll_once()
    assert link.now - contact == pytest.approx(timeout + 0.98)  # then one step per dt of wall time
    assert sim.counters.steps == 50 and np.all(sim.vehicle.T_bar_applied == 0.0)
    link.inject(mavlink.MAVLink_hil_actuator_controls_message(sim.time_usec, FORWARD + [0.0] * 11, ARMED, 1))
    sim.poll_once()
    assert sim.mode is Mode.LOCKSTEP and sim.counters.steps == 51
    assert np.allclose(sim.vehicle.T_bar_applied, FORWARD)


class PromptLink(FakeLink):
    """A fake link whose wait returns at once when a message is waiting, as a socket's does."""

    def wait(self, timeout, poll_first=True):
        if not self.inbox:
            super().wait(timeout)


def test_paced_lockstep_on_a_fake_clock():
    """--max-speed 2: each step waits for its simulation time / 2 of wall
    time, a duplicate reply is stale, and a reply later than its due time
    starts the pace again instead of letting the flight burst to catch up."""
    link = PromptLink()
    sim = HilSimulator(SimConfig.load(), link, clock=lambda: link.now, max_speed=2.0, say=lambda line: None)
    link.inject(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, 0, 0, 0, 0, 3))
    sim.poll_once()
    contact = link.now

    def answer(duplicate: bool = False) -> None:
        k = sim.k
        link.inject(mavlink.MAVLink_hil_actuator_controls_message(sim.time_usec, FORWARD + [0.0] * 11, ARMED, 1))
        if duplicate:
            link.inject(mavlink.MAVLink_hil_actuator_controls_message(sim.time_usec, [0.0] * 16, ARMED, 1))
        while sim.k == k:
            sim.poll_once()

    for _ in range(50):
        answer()
    assert sim.mode is Mode.LOCKSTEP and sim.k == 50
    # step k is taken at t_k / 2 of wall time after contact, not before
    assert link.now - contact == pytest.approx(sim.t / 2.0, abs=1e-9)
    assert sim.counters.resends == 0 and sim.counters.freewheels == 0
    assert link.sensor_times() == [k * DT_US for k in range(51)]
    # a second reply for the held step is stale: one step, with the first reply's thrust
    answer(duplicate=True)
    assert sim.k == 51 and sim.counters.stale == 1
    assert np.allclose(sim.vehicle.T_bar_applied, FORWARD)
    # an autopilot late by 0.3 s (the step resent meanwhile, no freewheel yet):
    # its step is taken when the reply comes, and the pace counts from there
    k = sim.k
    stall = link.now
    while link.now - stall < 0.3:
        sim.poll_once()
    assert sim.k == k and sim.counters.resends == 6
    late = link.now
    answer()
    assert link.now == late
    for _ in range(10):
        answer()
    assert link.now - late == pytest.approx(10 * DT_US * 1e-6 / 2.0, abs=1e-9)
    # late by 5 ms, less than a paced step's 10 ms: no catching up either
    link.now += 0.015
    late = link.now
    answer()
    assert link.now == late
    answer()
    assert link.now - late == pytest.approx(DT_US * 1e-6 / 2.0, abs=1e-9)
    assert sim.counters.freewheels == 0


def test_paced_lockstep_flies_the_same_steps(start_sim):
    """The real program with --max-speed 5: the same truth, step for step, as
    unpaced lockstep under the same replies (the pace itself is asserted on
    the fake clock above; wall time is not asserted here)."""
    runs = {}
    for args in ((), ("--max-speed", "5")):
        sim, client = start_sim("--quiet", "--no-noise", *args)
        client.heartbeat()
        batch = client.batch()
        truth = []
        for _ in range(100):
            usec = sensor_of(batch).time_usec
            client.reply(usec, FORWARD)
            batch = client.batch(after=usec)
            hsq = truth_of(batch)
            truth.append((hsq.time_usec, hsq.lat, hsq.lon, hsq.vx, hsq.vy))
        runs[args] = truth
        assert sim.stop() == 0
        if args:
            assert sim.find("lockstep, at most x5 real time"), sim.output()
    free, paced = runs.values()
    assert len(paced) == 100 and paced == free


@pytest.mark.parametrize("realtime,spins", [(False, True), (True, False)])
def test_the_simulator_polls_before_sleeping_only_in_lockstep(monkeypatch, realtime, spins):
    """uuv-sim's socket (a real UdpLink on loopback, spin_wait 2 ms) polls
    before it sleeps while it may await a lockstep reply, and never in real
    time, where the next step is a wall step away; ``select.select`` is
    wrapped to count the polls (timeout 0) against the sleeps."""
    import select as select_module

    from sim_vehicle.hil_link import UdpLink

    counts = {"polls": 0, "sleeps": 0}
    original = select_module.select

    def select(rlist, wlist, xlist, timeout=None):
        counts["polls" if timeout == 0.0 else "sleeps"] += 1
        return original(rlist, wlist, xlist, timeout)

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    link = UdpLink("127.0.0.1", port, 1, 25, spin_wait=0.002)
    try:
        sim = HilSimulator(SimConfig.load(), link, realtime=realtime, say=lambda line: None)
        monkeypatch.setattr(select_module, "select", select)
        for _ in range(5):
            sim.poll_once(max_wait=0.01)  # no autopilot: each waits the whole 10 ms
        assert counts["sleeps"] == 5, counts
        if spins:
            assert counts["polls"] > 2 * counts["sleeps"], counts
        else:
            assert counts["polls"] == 0, counts
    finally:
        link.close()
