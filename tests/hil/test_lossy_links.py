"""The programs over lossy links (tests/support/lossy_relay.py between them).

Ground-station link, 30 % of the datagrams dropped each way (plus 5 %
duplicated and 5 % reordered): the parameter list downloads completely, a
parameter set is confirmed, commands get their COMMAND_ACK, the helix
mission uploads and downloads identical -- the autopilot as the mission and
parameter server, VehicleLink and the real ``uuv-gcs`` CLI as clients, with
the protocols' timeouts and retries.  The simulator runs in real time there,
as a vehicle on a radio link does (in lockstep the autopilot would stream
telemetry some 30 times faster than real time through the relay).

Simulator link, 10 % dropped each way: lockstep resends a step whose sensor
or actuator datagram was lost (after the simulator's 50 ms resend timeout),
never deadlocks, and FBSTT tracks the paper's helix with its noise (truth
RMS over the last 50 s below 0.2 m).  The ground-station link is direct
there: the loss is on the simulator link only.

Both halves spend their time waiting on timeouts (a 102-item mission takes
~28 s each way at 30 % loss; ~1200 lost simulator datagrams cost 50 ms
each), so the flight runs in a thread while the ground-station tests run
(:class:`BackgroundFlight`): about 100 s for the file instead of 190 s.
"""
from __future__ import annotations

import math
import re
import subprocess
import threading
import time
import tomllib
from pathlib import Path

import pytest

from autopilot.configuration import AutopilotConfig
from uuv_core.mavlink.mission import MissionItem
from uuv_core.mavlink.modes import Mode
from autopilot.parameters import autopilot_parameters
from gcs_tools.flight_record import record_from_messages
from gcs_tools.mission_files import read_mission_file
from gcs_tools.vehicle_link import helix_mission_items
from uuv_core.config import CONFIG_DIR
from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import RelayedSession, _env, free_udp_port, helix_rms, program
from tests.support.lossy_relay import LossyRelay

pytestmark = pytest.mark.hil

GCS_LOSS = dict(drop=0.3, duplicate=0.05, reorder=0.05)
SIM_LOSS = dict(drop=0.1)


def same_items(a, b) -> bool:
    return len(a) == len(b) and all(MissionItem.from_message(x).same_as(MissionItem.from_message(y))
                                    for x, y in zip(a, b))


def sim_counters(log: str) -> dict[str, int]:
    """The simulator's final counters ("uuv-sim: stopped at ...: steps N, replies N, resends N, ...")."""
    line = [s for s in log.splitlines() if s.startswith("uuv-sim: stopped")][-1]
    return {name: int(value) for value, name in
            ((m.group(2), m.group(1)) for m in re.finditer(r"(\w+) (\d+)", line.split(":", 2)[2]))}


# -- the relay itself ---------------------------------------------------------------
def test_relay_impairs_each_way_and_is_deterministic():
    import socket

    def run(isolated: bool) -> tuple[list, dict]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as server, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
            server.bind(("127.0.0.1", 0))
            client.bind(("127.0.0.1", 0))
            server.settimeout(0.3)
            client.settimeout(0.3)
            with LossyRelay(0, server.getsockname(), drop=0.3, duplicate=0.1, reorder=0.1, seed=42,
                            isolated=isolated) as relay:
                for i in range(300):
                    client.sendto(str(i).encode(), ("127.0.0.1", relay.port))
                    time.sleep(0.0005)
                got = []
                try:
                    while True:
                        data, peer = server.recvfrom(100)
                        got.append(int(data))
                except socket.timeout:
                    pass
                back = 0
                for _ in range(100):  # and the other way, to the client it learned
                    server.sendto(b"x", peer)
                try:
                    while True:
                        client.recvfrom(100)
                        back += 1
                except socket.timeout:
                    pass
            stats = relay.stats
            return got, {"up": stats["to_server"], "down": stats["to_client"], "back": back}

    got, s = run(isolated=False)
    up, down = s["up"], s["down"]
    assert up.received == 300 and 60 <= up.dropped <= 120 and up.duplicated > 10 and up.reordered > 10
    assert up.sent == len(got) == up.received - up.dropped + up.duplicated
    assert len(set(got)) == up.received - up.dropped  # a duplicate is a second copy, not a new datagram
    assert any(b < a for a, b in zip(got, got[1:]))  # reordered
    assert down.received == 100 and s["back"] == down.sent == 100 - down.dropped + down.duplicated
    again, s2 = run(isolated=True)  # the same seed in a child process: the same fates
    assert (s2["up"].dropped, s2["up"].duplicated, s2["down"].dropped) == (up.dropped, up.duplicated, down.dropped)
    assert sorted(set(again)) == sorted(set(got))


def test_relay_stops_by_itself():
    relay = LossyRelay(0, ("127.0.0.1", free_udp_port()), lifetime=0.2)
    time.sleep(0.5)
    assert not relay.running
    relay.close()
    with pytest.raises(ValueError):
        LossyRelay(0, ("192.0.2.1", 14550))  # loopback only


# -- the ground-station link at 30 % loss each way ---------------------------------
@pytest.fixture(scope="module")
def lossy_gcs(tmp_path_factory, lossy_sim_flight):
    """Simulator (real time) + autopilot; the test's VehicleLink and a uuv-gcs
    port each behind their own relay.  (Asks for the lossy simulator flight
    only to start it first: it flies meanwhile.)"""
    session = RelayedSession(tmp_path_factory.mktemp("lossy-gcs"), sim_args=["--realtime"])
    relay = session.relay_gcs(**GCS_LOSS, seed=1)
    cli_port = free_udp_port()
    cli_relay = session.relay_gcs(cli_port, **GCS_LOSS, seed=2)
    session.start()
    yield session, relay, cli_port, cli_relay
    session.stop()
    print(f"ground-station relay: {relay.summary()}\nuuv-gcs relay: {cli_relay.summary()}")


def test_parameter_list_downloads_completely(lossy_gcs):
    session, relay, _, _ = lossy_gcs
    expected = {d.name: d.default for d in autopilot_parameters(AutopilotConfig.load().section.to_dict())}
    start = time.monotonic()
    params = session.link.param_list()
    print(f"parameter list ({len(params)}) through 30 % loss each way: {time.monotonic() - start:.1f} s")
    assert set(params) == set(expected)
    assert {p.index for p in params.values()} == set(range(len(expected)))
    for name, value in expected.items():
        assert params[name].value == pytest.approx(value, rel=1e-6), name
    assert relay.stats["to_server"].dropped > 0 and relay.stats["to_client"].dropped > 0


def test_parameter_set_is_confirmed(lossy_gcs):
    link = lossy_gcs[0].link
    old = link.param_get("MIS_SPEED").value
    assert link.param_set("MIS_SPEED", 0.7).value == pytest.approx(0.7, rel=1e-6)
    assert link.param_get("MIS_SPEED").value == pytest.approx(0.7, rel=1e-6)
    assert link.param_set("MIS_SPEED", old).value == pytest.approx(old, rel=1e-6)


def test_commands_are_acknowledged(lossy_gcs):
    session = lossy_gcs[0]
    link = session.link
    start = time.monotonic()
    session.arm_when_ready()
    assert link.arm(False) == mavlink.MAV_RESULT_ACCEPTED
    link.drain_type("HEARTBEAT")
    link.wait_heartbeat(10.0)
    assert not link.wait_heartbeat(10.0).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # a fresh one
    version = None
    for _ in range(10):  # the ACK or the message itself may be lost: ask again
        assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
        version = link.wait_type("AUTOPILOT_VERSION", 1.0)
        if version is not None:
            break
    assert version is not None and version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    print(f"arm, disarm, REQUEST_MESSAGE through 30 % loss each way: {time.monotonic() - start:.1f} s")


def test_helix_uploads_and_downloads_identical(lossy_gcs):
    session = lossy_gcs[0]
    items = helix_mission_items(session.origin)
    start = time.monotonic()
    assert session.link.upload_mission(items) == mavlink.MAV_MISSION_ACCEPTED
    uploaded = time.monotonic()
    back = session.link.download_mission()
    print(f"helix ({len(items)} items) through 30 % loss each way: upload {uploaded - start:.1f} s, "
          f"download {time.monotonic() - uploaded:.1f} s")
    assert same_items(back, items)


def test_gcs_cli_uploads_a_mission_file(lossy_gcs, tmp_path):
    session, _, cli_port, cli_relay = lossy_gcs
    cli = program("uuv-gcs", "gcs_tools")
    # a short helix (20 s: 22 items), so that the file differs from the mission on board
    subprocess.run(cli + ["mission", "helix", "--duration", "20", "--save", str(tmp_path / "short")],
                   check=True, capture_output=True, env=_env())
    plan = tmp_path / "short.plan"
    start = time.monotonic()
    done = subprocess.run(cli + ["--connect", f"udpin:127.0.0.1:{cli_port}", "mission", "upload", str(plan)],
                          capture_output=True, text=True, timeout=120, env=_env())
    print(f"uuv-gcs mission upload through 30 % loss each way: {time.monotonic() - start:.1f} s; "
          f"relay: {cli_relay.summary()}")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "MAV_MISSION_ACCEPTED" in done.stdout
    assert same_items(session.link.download_mission(), read_mission_file(plan))


# -- the simulator link at 10 % loss each way --------------------------------------
class BackgroundFlight:
    """The helix over the lossy simulator link, flown in a thread: it takes a
    minute or more of wall time (some 1200 lost datagrams, each costing the
    simulator's 50 ms resend timeout), which it spends mostly waiting, as the
    ground-station tests spend theirs on protocol timeouts -- so the two run
    side by side."""

    #: wall seconds of silence before the simulator (its [hil] autopilot_timeout)
    #: and the autopilot (FS_SENS_TOUT) give up on each other: 0.5 s by
    #: default, raised here because on a loaded two-core machine a process
    #: can miss its turn for that long (0.3-0.5 s measured), which is not a
    #: lost datagram but looks like a dead autopilot.  The autopilot recovers
    #: from such a freewheel (tests/hil/test_recovery.py), but this test is about
    #: lost datagrams, which must never cost one (the assertion on
    #: ``freewheels`` below).  The resend timeout stays the default.
    SILENCE = 2.0

    def __init__(self, workdir):
        workdir = Path(workdir)
        config = workdir / "sim.toml"
        text = (CONFIG_DIR / "sim.toml").read_text()
        config.write_text(re.sub(r"(?m)^autopilot_timeout = .*$", f"autopilot_timeout = {self.SILENCE}", text))
        assert tomllib.loads(config.read_text())["hil"]["autopilot_timeout"] == self.SILENCE
        self.session = RelayedSession(workdir, noise=True, sim_args=["--config", str(config)])
        # in its own process: a lockstep link must not wait for this process's interpreter lock
        self.relay = self.session.relay_sim(**SIM_LOSS, seed=3, isolated=True)
        self.error: BaseException | None = None
        self._abort = threading.Event()
        self._thread = threading.Thread(target=self._fly, name="lossy-sim-flight", daemon=True)

    def start(self) -> "BackgroundFlight":
        self._thread.start()
        return self

    def abort(self) -> None:
        self._abort.set()
        self._thread.join(30.0)

    def _fly(self) -> None:
        s = self.session
        try:
            s.start()
            assert s.link.param_set("FS_SENS_TOUT", self.SILENCE).value == pytest.approx(self.SILENCE)
            assert s.link.upload_mission(helix_mission_items(s.origin)) == mavlink.MAV_MISSION_ACCEPTED
            s.arm_when_ready()
            start = time.monotonic()
            assert s.link.set_mode(Mode.MISSION) == mavlink.MAV_RESULT_ACCEPTED
            while s.wait_statustext("mission complete", 0.5, since=start) is None:
                if self._abort.is_set():
                    raise RuntimeError("flight aborted")
                assert time.monotonic() - start < 400.0, f"mission did not complete; sim log:\n{s.sim_log()[-2000:]}"
            self.wall = time.monotonic() - start
            s.sim.terminate()  # for its final counters
            s.sim.wait(10)
            self.log = s.sim_log()
            self.messages = s.recorded("HIL_STATE_QUATERNION") + s.recorded("DEBUG_FLOAT_ARRAY")
        except BaseException as exc:  # noqa: BLE001 -- handed to the test
            self.error = exc
        finally:
            s.stop()

    def result(self, timeout: float = 450.0):
        self._thread.join(timeout)
        assert not self._thread.is_alive(), "the flight over the lossy simulator link is still running"
        if self.error is not None:
            raise self.error
        record = record_from_messages(self.messages, self.session.origin, "fbstt", "noise")
        return record, self.wall, self.log, self.relay.report()


@pytest.fixture(scope="module")
def lossy_sim_flight(tmp_path_factory):
    flight = BackgroundFlight(tmp_path_factory.mktemp("lossy-sim")).start()
    yield flight
    flight.abort()  # (when only the ground-station tests ran)


def test_lockstep_survives_lost_datagrams_and_fbstt_tracks(lossy_sim_flight):
    record, wall, log, report = lossy_sim_flight.result()
    stats = report["stats"]
    counters = sim_counters(log)
    lost_sensors, lost_actuators = stats["to_client"]["dropped"], stats["to_server"]["dropped"]
    rms = helix_rms(record)
    print(f"helix over 10 % loss each way: {wall:.1f} s wall; lost {lost_sensors} sensor and {lost_actuators} "
          f"actuator/heartbeat datagrams; simulator: {counters}; relay's longest stall "
          f"{report['longest_gap']:.3f} s; RMS(last 50 s) {rms:.4f} m")
    assert lost_sensors > 0 and lost_actuators > 0
    assert counters["resends"] > 0 and "resends" in log  # the console shows them
    assert counters["freewheels"] == 0  # never a lockstep given up for lost datagrams
    assert counters["steps"] >= 5000
    assert len(record.t) >= 0.98 * 5000 and record.t[-1] > 99.9  # every step arrived once
    assert not math.isnan(rms) and rms < 0.2
