"""uuv-sim's options beyond the paper, as real processes: the ocean current in
the truth on the wire (real UDP, pymavlink), relayed by uuv-autopilot to a
ground station, and --set overrides refused with the key named."""
from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs_tools.processes import free_udp_port, program
from gcs_tools.vehicle_link import VehicleLink
from uuv_core.mavlink import mavlink

ROOT = Path(__file__).resolve().parents[2]


# -- the current in the truth, on the wire ---------------------------------------
class _Client:
    """Plays the autopilot: real UDP, pymavlink."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.target = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.queue: list = []

    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.target)

    def batch(self, after: int, timeout: float = 5.0) -> list:
        """The messages of the next step with time_usec > after, HIL_SENSOR last."""
        end, out = time.monotonic() + timeout, []
        while time.monotonic() < end:
            if not self.queue:
                self.sock.settimeout(max(0.01, end - time.monotonic()))
                try:
                    data, _ = self.sock.recvfrom(65536)
                except socket.timeout:
                    continue
                self.queue.extend(self.parser.parse_buffer(bytearray(data)) or [])
                continue
            msg = self.queue.pop(0)
            out.append(msg)
            if msg.get_type() == "HIL_SENSOR":
                out += self.queue  # the rest of its datagram: the step before's truth
                self.queue.clear()
                if msg.time_usec > after:
                    return out
                out = []
        raise AssertionError(f"no step after {after} within {timeout} s")


def test_uuv_sim_with_a_current_reports_it_in_its_truth():
    """``uuv-sim --current 0.2 90``: every batch after the first carries,
    after its sensors, the step before's truth: WIND_COV = (0, 0.2, 0) m/s
    then HIL_STATE_QUATERNION; and the unpowered vehicle drifts east."""
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--port", str(port), "--no-noise", "--quiet",
                             "--current", "0.2", "90", "--set", "true_vehicle.net_buoyancy_scale=0",
                             "--initial-pose", "0", "0", "5", "0"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = _Client(port)
    try:
        batch = None
        for _ in range(40):  # until the starting simulator hears us
            client.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                      mavlink.MAV_STATE_ACTIVE)
            try:
                batch = client.batch(after=-1, timeout=0.5)
                break
            except AssertionError:
                assert proc.poll() is None, "uuv-sim exited"
        assert batch is not None and batch[-1].time_usec == 0
        assert not {"WIND_COV", "HIL_STATE_QUATERNION"} & {m.get_type() for m in batch}  # step 0: none before
        for k in range(250):  # 5 s of zero thrust, armed
            usec = next(m for m in batch if m.get_type() == "HIL_SENSOR").time_usec
            client.mav.hil_actuator_controls_send(usec, [0.0] * 16, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1)
            batch = client.batch(after=usec)
            kinds = [m.get_type() for m in batch]
            assert kinds[-3:] == ["HIL_SENSOR", "WIND_COV", "HIL_STATE_QUATERNION"]
            wind = batch[-2]
            assert wind.time_usec == batch[-1].time_usec == usec  # step k's truth, with step k+1
            assert (wind.wind_x, wind.wind_y, wind.wind_z) == pytest.approx((0.0, 0.2, 0.0), abs=1e-6)
        truth = next(m for m in batch if m.get_type() == "HIL_STATE_QUATERNION")
        sensor = next(m for m in batch if m.get_type() == "HIL_SENSOR")
        assert sensor.time_usec == 250 * 20_000 and truth.time_usec == 249 * 20_000
        assert 5 < truth.vy < 20 and abs(truth.vx) <= 1  # cm/s: drifting east, catching up with 20 cm/s
        # speed through the water = |v_r| = |v - v_c|: what is left of the 20 cm/s
        assert truth.true_airspeed == pytest.approx(20 - truth.vy, abs=1.5)
    finally:
        client.sock.close()
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert "ocean current 0.2 m/s flowing to 90 deg" in out


@pytest.mark.hil
def test_a_ground_station_receives_the_current_relayed_by_the_autopilot():
    """uuv-sim --current 0.2 90 -> uuv-autopilot -> ground station: WIND_COV
    arrives with the truth (HIL_STATE_QUATERNION), so a ground-station log has it."""
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    got: dict[str, list] = {"WIND_COV": [], "HIL_STATE_QUATERNION": []}

    def record(msg):
        if msg.get_type() in got:
            got[msg.get_type()].append(msg)

    sim = subprocess.Popen(program("uuv-sim", "sim_vehicle") + ["--port", str(sim_port), "--no-noise", "--quiet",
                                                               "--current", "0.2", "90"],
                           cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    autopilot = subprocess.Popen(program("uuv-autopilot", "autopilot") + [
        "--sim", f"127.0.0.1:{sim_port}", "--gcs", f"127.0.0.1:{gcs_port}"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    link = VehicleLink(f"udpin:127.0.0.1:{gcs_port}", on_message=record)
    try:
        link.wait_heartbeat(20.0)
        end = time.monotonic() + 20.0
        while len(got["WIND_COV"]) < 20 and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        link.close()
        for proc in (autopilot, sim):
            proc.terminate()
            proc.wait(10)
    winds = got["WIND_COV"]
    assert len(winds) >= 20 and got["HIL_STATE_QUATERNION"]
    assert all((w.wind_x, w.wind_y, w.wind_z) == pytest.approx((0.0, 0.2, 0.0), abs=1e-6) for w in winds)
    truth = got["HIL_STATE_QUATERNION"][-1]
    assert {(w.get_srcSystem(), w.get_srcComponent()) for w in winds} == {(truth.get_srcSystem(),
                                                                          truth.get_srcComponent())}


# -- the programs ---------------------------------------------------------------
def _run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)


def test_uuv_sim_refuses_an_unknown_key_naming_it():
    done = _run("sim_vehicle", "--set", "current.sped=0.2", "--duration", "0.1")
    assert done.returncode == 2
    assert "uuv-sim: sim.toml: current.sped: unknown key" in done.stderr
    done = _run("sim_vehicle", "--current", "5", "90", "--duration", "0.1")
    assert done.returncode == 2
    assert "uuv-sim: sim.toml: current.speed: must be <= speed_max = 2, got 5" in done.stderr


def test_uuv_autopilot_refuses_a_bad_override_naming_it():
    done = _run("autopilot", "--set", "control.controler=mpc", "--duration", "0.1")
    assert done.returncode == 2
    assert "uuv-autopilot: autopilot.toml: control.controler: unknown key" in done.stderr
    done = _run("autopilot", "--set", "model.inertia_scale=-1", "--duration", "0.1")
    assert done.returncode == 2
    assert "autopilot.toml: model.inertia_scale: must be > 0" in done.stderr
