"""Logs lose nothing (issue #5, "Reliability and security"), with the real
programs: ``uuv-sim`` + ``uuv-autopilot`` fly the helix while three
``uuv-gcs log`` processes record it, and mid-flight one gets SIGKILL, one
SIGINT and one SIGTERM.

The autopilot sends every message to each ground-station port: the loggers'
and this test's own pymavlink listener, the independent record of what was
sent (the same messages with the same MAVLink sequence numbers, since each
link numbers every message it sends).  After SIGKILL the recovering reader
must give back a gapless run of that record -- no message missing, none out
of order -- from the logger's first message to one received less than a
second before the kill.  After SIGINT or SIGTERM the file must be complete:
summary and statistics, readable by the plain mcap reader without recovery,
and holding every message sent until the signal (but for the last
``SIGNAL_SLACK_S``, which may still be in the socket's buffer)."""
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader

from uuv_core.mavlink.modes import Mode
from gcs_tools.mcap_log import read_log
from gcs_tools.vehicle_link import helix_mission_items

from tests.support.hil_harness import HilSession, _env, free_udp_port, program

pytestmark = pytest.mark.hil

VEHICLE = (1, 1)
MID_FLIGHT = 1.5  # wall s after the mission started
HELIX_S = 200.0  # s of helix: > 3 wall s at 60x real time, so the signals come mid-flight however fast the loop
SIGNAL_SPACING = 0.2  # wall s between the three loggers' signals
#: a message the listener got this long before SIGINT/SIGTERM must be in the closed file
SIGNAL_SLACK_S = 0.1


class Tap:
    """(receive time ns, (type, seq, vehicle time)) of every message from the
    vehicle, as the listener got them."""

    def __init__(self, session: HilSession):
        self._lock = threading.Lock()
        self.seen: list[tuple[int, tuple]] = []
        self._next = session.link.on_message
        session.link.on_message = self

    def __call__(self, msg) -> None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == VEHICLE:
            with self._lock:
                self.seen.append((time.time_ns(), (msg.get_type(), msg.get_seq(), _vehicle_time_us(msg))))
        self._next(msg)

    def snapshot(self) -> list[tuple[int, tuple]]:
        with self._lock:
            return list(self.seen)


def _vehicle_time_us(msg) -> int | None:
    """The message's own time, as the logger records it (``_vehicle_time_us``)."""
    for name, scale in (("time_usec", 1), ("time_boot_ms", 1000), ("usec", 1)):
        if name in msg.get_fieldnames():
            return int(getattr(msg, name)) * scale
    return None


@dataclass
class Logger:
    """One ``uuv-gcs log`` process and what became of it."""

    signum: int
    path: Path
    port: int
    proc: subprocess.Popen | None = None
    signal_ns: int = 0
    returncode: int | None = None
    output: str = ""


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One helix flight recorded by three ``uuv-gcs log`` processes (each on
    its own port, as three ground stations), which get SIGKILL, SIGINT and
    SIGTERM mid-flight, a moment apart."""
    out = tmp_path_factory.mktemp("logsig")
    loggers = {signal.Signals(s).name: Logger(s, out / f"{signal.Signals(s).name}.mcap", free_udp_port())
               for s in (signal.SIGKILL, signal.SIGINT, signal.SIGTERM)}
    extra = [a for lg in loggers.values() for a in ("--gcs", f"127.0.0.1:{lg.port}")]
    session = HilSession(out, record=False, autopilot_args=extra).start()
    tap = Tap(session)
    try:
        for lg in loggers.values():
            lg.proc = subprocess.Popen(program("uuv-gcs", "gcs_tools") + ["--connect", f"udpin:127.0.0.1:{lg.port}",
                                                                          "log", str(lg.path)],
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(lg.path.exists() and read_log(lg.path).message_count > 0
                                                      for lg in loggers.values()):
            time.sleep(0.1)  # every logger is up and writing chunks
        link = session.link
        assert link.upload_mission(helix_mission_items(session.origin, duration=HELIX_S)) == 0
        session.arm_when_ready()
        start = time.monotonic()
        assert link.set_mode(Mode.MISSION) == 0
        assert session.wait_statustext("mission started", 10, since=start) is not None
        time.sleep(MID_FLIGHT)
        # the signals while the vehicle's stream flows (a loaded machine can stall the flight or this
        # process's listener for a moment): more than 100 messages in the last MID_FLIGHT seconds
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            now = time.time_ns()
            if sum(1 for r in tap.snapshot()[-2000:] if r[0] >= now - MID_FLIGHT * 1e9) > 100:
                break
            time.sleep(0.05)
        for lg in loggers.values():
            lg.signal_ns = time.time_ns()
            lg.proc.send_signal(lg.signum)
            time.sleep(SIGNAL_SPACING)
        mid_flight = not any("mission complete" in t for t in session.statustexts(start))
        for lg in loggers.values():
            lg.output, _ = lg.proc.communicate(timeout=30)
            lg.returncode = lg.proc.returncode
    finally:
        for lg in loggers.values():
            if lg.proc is not None and lg.proc.poll() is None:
                lg.proc.kill()
                lg.proc.communicate()
        session.stop()
    assert mid_flight, "the mission ended before the signals: not mid-flight"
    return loggers, tap


def _align(log_keys: list, tap_keys: list) -> int:
    """Where the log's first messages stand in the listener's record."""
    probe = log_keys[:50]
    starts = [i for i in range(len(tap_keys) - len(probe) + 1)
              if tap_keys[i] == probe[0] and tap_keys[i:i + len(probe)] == probe]
    assert len(starts) == 1, f"the log's first {len(probe)} messages are found {len(starts)} times in the record"
    return starts[0]


def _compare(path, tap: Tap, signal_ns: int):
    """The logged vehicle messages against the listener's record: the log must
    be a gapless run of the record from its first message.  Returns (the log,
    its vehicle messages, the record from the log's first message up to the
    signal)."""
    log = read_log(path)
    logged = [m for m in log.mavlink() if (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE]
    keys = [(m.get_type(), m.get_seq(), m.vehicle_time_us) for m in logged]
    # the log alone: sequence numbers contiguous from the first to the last message
    gaps = [i for i in range(1, len(keys)) if keys[i][1] != (keys[i - 1][1] + 1) % 256]
    assert gaps == [], f"sequence gaps in the log at {gaps[:5]}"
    record = tap.snapshot()
    start = _align(keys, [key for _, key in record])
    assert [key for _, key in record[start:start + len(keys)]] == keys, \
        "the log is not a gapless run of what was sent"
    sent = [r for r in record[start:] if r[0] <= signal_ns]
    return log, logged, sent


def test_sigkill_mid_flight_loses_at_most_the_last_second(flight):
    loggers, tap = flight
    lg = loggers["SIGKILL"]
    kill_ns = lg.signal_ns
    assert lg.returncode == -signal.SIGKILL, lg.output
    log, logged, sent = _compare(lg.path, tap, kill_ns)
    assert not log.complete and log.stop_reason  # recovered, not opened through a summary
    lost = sent[len(logged):]
    lag = (kill_ns - logged[-1].log_time_ns) * 1e-9
    oldest_lost = (kill_ns - lost[0][0]) * 1e-9 if lost else 0.0
    in_flight = sum(1 for r in sent if r[0] >= kill_ns - MID_FLIGHT * 1e9)
    print(f"\nSIGKILL mid-flight: {len(logged)} vehicle messages recovered ({log.message_count} records with "
          f"the derived ones); the newest received {lag:.3f} s before the kill; {len(lost)} sent before the "
          f"kill not recovered" + (f", the oldest {oldest_lost:.3f} s before it" if lost else "") +
          f" (~{in_flight / MID_FLIGHT:.0f} msg/s in flight); recovery stopped {log.stop_reason}")
    assert len(logged) > 500 and in_flight > 100  # (lockstep speed, so the rate, depends on the machine's load)
    assert lag < 1.0
    assert oldest_lost < 1.0  # everything sent up to 1 s before the kill is in the file


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_mid_flight_leaves_a_complete_file(flight, name):
    loggers, tap = flight
    lg = loggers[name]
    assert lg.returncode == 0 and "wrote" in lg.output, lg.output
    # the plain mcap reader, through the summary: statistics, indexes, every message readable
    with open(lg.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None and summary.chunk_indexes
        stats = summary.statistics
        count = sum(1 for _ in reader.iter_messages())
    assert count == stats.message_count > 1000
    assert sum(stats.channel_message_counts.values()) == stats.message_count
    log, logged, sent = _compare(lg.path, tap, lg.signal_ns)
    assert log.complete and log.stop_reason is None and log.message_count == stats.message_count
    not_logged = sent[len(logged):]  # sent before the signal, not in the file
    missing = [r for r in not_logged if r[0] <= lg.signal_ns - SIGNAL_SLACK_S * 1e9]
    newest = (logged[-1].log_time_ns - lg.signal_ns) * 1e-9
    print(f"\n{name} mid-flight: complete file, {stats.message_count} records ({len(logged)} vehicle messages, "
          f"{len(stats.channel_message_counts)} channels); the newest received {abs(newest):.3f} s "
          f"{'after' if newest >= 0 else 'before'} the signal; {len(not_logged)} sent before the signal not in it"
          + (f", the oldest {(lg.signal_ns - not_logged[0][0]) * 1e-9:.3f} s before it" if not_logged else ""))
    assert missing == [], f"{len(missing)} messages sent well before the signal are not in the closed file"
