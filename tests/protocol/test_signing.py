"""MAVLink 2 signing (issue #5, "Security"): keys, refusals, replays, the
timestamp across restarts, and the key kept out of every log.

The unit tests drive uuv_core.signing with real sockets and pymavlink's
signing; the integration tests start uuv-sim and uuv-autopilot signed, as a
user does, and attack them from loopback with unsigned, wrongly signed and
replayed packets."""
from __future__ import annotations

import os
import re
import signal
import socket
import stat
import subprocess
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tools.mcap_log import McapLogger, read_log
from uuv_core.config import ConfigError
from uuv_core.mavlink.link import DatagramReader, mavlink, mavutil
from uuv_core.mavlink.param_encoding import decode
from uuv_core.signing import (BAD_SIGNATURE, FUTURE, REPLAYED, SIM_LINK, TICKS_PER_SECOND, UNSIGNED, Signing,
                              TimestampStore, generate_key, key_fingerprint, key_from_passphrase, load_key,
                              wall_timestamp, write_key)

from tests.support.hil_harness import HilSession, MavproxyConsole, _env, free_udp_port, mavproxy_path, program

GCS = (255, mavlink.MAV_COMP_ID_MISSIONPLANNER)


# -- helpers -----------------------------------------------------------------
def _signer(key: bytes, tmp_path: Path, name: str, system=GCS[0], component=GCS[1], link_id=None):
    """A pymavlink encoder signing with ``key`` (its own timestamp file)."""
    signing = Signing(key, TimestampStore(tmp_path / f"{name}.timestamp", 10 * TICKS_PER_SECOND))
    for _ in range(link_id or 0):
        signing.link("unused")
    mav = mavlink.MAVLink(None, system, component)
    link = signing.link(name)
    link.install(mav)
    return mav, link


def _frame_timestamp(buf: bytes) -> int:
    return int.from_bytes(bytes(buf[-12:-6]), "little")


class _Receiver:
    """A bound socket read with the project's DatagramReader, signing on."""

    def __init__(self, key: bytes, tmp_path: Path, allow=("RADIO_STATUS",)):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.signing = Signing(key, TimestampStore(tmp_path / "rx.timestamp", 10 * TICKS_PER_SECOND),
                               allow_unsigned=allow)
        self.link = self.signing.link("rx")
        self.reader = DatagramReader(self.sock, self.link)
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, buf: bytes) -> list[str]:
        """What the reader makes of one datagram: message types, BAD_DATA included."""
        self.out.sendto(bytes(buf), self.sock.getsockname())
        deadline = time.monotonic() + 1.0
        got = []
        while time.monotonic() < deadline:
            msg = self.reader.recv_msg()
            if msg is not None:
                got.append(msg.get_type())
                while (msg := self.reader.recv_msg()) is not None:
                    got.append(msg.get_type())
                return got
            time.sleep(0.001)
        return got

    def close(self):
        self.sock.close()
        self.out.close()


def _param_set(value: float, name: bytes = b"MPC_HORIZON"):
    return mavlink.MAVLink_param_set_message(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32)


# -- the key file ------------------------------------------------------------
def test_key_file_round_trip_and_refusals_that_never_show_the_key(tmp_path):
    key = generate_key()
    path = write_key(tmp_path / "falcon.key", key)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key(path) == key
    with pytest.raises(FileExistsError):
        write_key(path, generate_key())  # a key is never overwritten

    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="others may read it") as exc:
        load_key(path)
    assert key.hex() not in str(exc.value)
    os.chmod(path, 0o600)

    cases = {"short": "ab" * 31, "not hex": "zz" * 32, "zeros": "00" * 32}
    for name, text in cases.items():
        bad = tmp_path / name
        bad.write_text(text)
        os.chmod(bad, 0o600)
        with pytest.raises(ConfigError) as exc:
            load_key(bad)
        assert text not in str(exc.value) and str(bad) in str(exc.value)
    with pytest.raises(ConfigError, match="no such file"):
        load_key(tmp_path / "missing.key")
    # the fingerprint tells keys apart and is not the key or its plain hash
    assert key_fingerprint(key) != key_fingerprint(generate_key())
    assert key_fingerprint(key) not in key.hex()


def test_a_passphrase_gives_mavproxys_key():
    from MAVProxy.modules.mavproxy_signing import SigningModule

    assert key_from_passphrase("falcon sea trial") == SigningModule.passphrase_to_key(None, "falcon sea trial")


# -- what is accepted and what is refused ---------------------------------------
def test_signed_accepted_unsigned_badly_signed_and_replayed_refused_and_counted(tmp_path):
    key = generate_key()
    rx = _Receiver(key, tmp_path)
    good, _ = _signer(key, tmp_path, "good")
    wrong, _ = _signer(generate_key(), tmp_path, "wrong")
    plain = mavlink.MAVLink(None, *GCS)
    try:
        first = _param_set(1.0).pack(good)
        assert rx.send(first) == ["PARAM_SET"]
        assert rx.send(_param_set(2.0).pack(plain)) == ["BAD_DATA"]
        assert rx.send(_param_set(3.0).pack(wrong)) == ["BAD_DATA"]
        assert rx.send(first) == ["BAD_DATA"]  # the same bytes again
        assert rx.send(_param_set(4.0).pack(good)) == ["PARAM_SET"]  # the stream goes on
        assert rx.link.counts() == {UNSIGNED: 1, BAD_SIGNATURE: 1, REPLAYED: 1, FUTURE: 0}
        assert rx.link.rejected[(UNSIGNED, "PARAM_SET")] == 1

        # RADIO_STATUS (injected by radio modems) may come unsigned, but a
        # badly signed one is still refused
        radio = mavlink.MAVLink_radio_status_message(200, 190, 100, 5, 5, 0, 0)
        assert rx.send(radio.pack(plain)) == ["RADIO_STATUS"]
        assert rx.send(radio.pack(wrong)) == ["BAD_DATA"]
        assert rx.link.counts()[BAD_SIGNATURE] == 2
    finally:
        rx.close()


def test_a_forged_late_timestamp_does_not_lock_out_the_genuine_stream(tmp_path):
    """pymavlink records a stream's timestamp before checking the signature;
    without the guard one forgery would make every later genuine frame old."""
    key = generate_key()
    rx = _Receiver(key, tmp_path)
    good, _ = _signer(key, tmp_path, "good")
    try:
        assert rx.send(_param_set(1.0).pack(good)) == ["PARAM_SET"]
        forged = bytearray(_param_set(9.0).pack(good))
        late = _frame_timestamp(forged) + 3600 * TICKS_PER_SECOND
        forged[-12:-6] = late.to_bytes(6, "little")
        assert rx.send(forged) == ["BAD_DATA"]
        assert rx.send(_param_set(2.0).pack(good)) == ["PARAM_SET"]
        assert rx.link.counts()[BAD_SIGNATURE] == 1
    finally:
        rx.close()


def test_garbage_between_does_not_reset_replay_protection(tmp_path):
    """A bad datagram between a frame and its replay: the streams'
    timestamps are the link's and survive it, or garbage then a replay would pass."""
    key = generate_key()
    rx = _Receiver(key, tmp_path)
    good, _ = _signer(key, tmp_path, "good")
    try:
        frame = _param_set(1.0).pack(good)
        assert rx.send(frame) == ["PARAM_SET"]
        assert rx.send(frame[:20]) == ["BAD_DATA"]  # a truncated frame
        assert rx.send(frame) == ["BAD_DATA"]
        assert rx.link.counts()[REPLAYED] == 1
    finally:
        rx.close()


def _recrc(frame: bytearray, crc_extra: int) -> None:
    """Recompute a MAVLink 2 frame's CRC (so that only the signature can catch a change)."""
    length = frame[1]
    crc = mavutil.mavlink.x25crc(bytes(frame[1:10 + length]))
    crc.accumulate(bytes([crc_extra]))
    frame[10 + length:12 + length] = crc.crc.to_bytes(2, "little")


@settings(max_examples=300, deadline=None)
@given(position=st.integers(min_value=0), flip=st.integers(min_value=1, max_value=255),
       value=st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_no_tampered_frame_with_a_valid_crc_is_ever_accepted(tmp_path_factory, position, flip, value):
    """Any byte after the start marker and the length changed (header flags,
    sequence, ids, message id, payload, link id, timestamp or signature), the
    CRC recomputed so that only signing can catch it: nothing is accepted,
    not even as another or an unknown message."""
    tmp_path = tmp_path_factory.mktemp("tamper")
    key = generate_key()
    rx = _Receiver(key, tmp_path)
    good, _ = _signer(key, tmp_path, "good")
    try:
        msg = _param_set(value)
        frame = bytearray(msg.pack(good))
        length = frame[1]
        editable = [i for i in range(2, len(frame)) if not 10 + length <= i < 12 + length]
        i = editable[position % len(editable)]
        frame[i] ^= flip
        kind = mavlink.mavlink_map.get(int.from_bytes(bytes(frame[7:10]), "little"))
        _recrc(frame, kind.crc_extra if kind else msg.crc_extra)
        assert set(rx.send(frame)) <= {"BAD_DATA"}
    finally:
        rx.close()


def test_unknown_message_ids_are_not_let_through_unchecked(tmp_path):
    """pymavlink returns a frame of an unknown id before checking anything."""
    key = generate_key()
    rx = _Receiver(key, tmp_path)
    good, _ = _signer(key, tmp_path, "good")
    try:
        for mav in (mavlink.MAVLink(None, *GCS), good):
            frame = bytearray(_param_set(1.0).pack(mav))
            frame[7:10] = (0xABCDE).to_bytes(3, "little")
            assert rx.send(frame) == ["BAD_DATA"]
        assert rx.link.rejected[(UNSIGNED, "UNKNOWN_703710")] == 2
    finally:
        rx.close()


def test_a_frame_seen_on_one_link_is_a_replay_on_another(tmp_path):
    """One stream table per program: a signed write captured from one
    ground-station link and sent to another is refused there."""
    key = generate_key()
    signing = Signing(key, TimestampStore(tmp_path / "rx.ts", 10 * TICKS_PER_SECOND))
    a, b = signing.link("a"), signing.link("b")
    parsers = []
    for link in (a, b):
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        link.install(parser)
        parsers.append(parser)
    good, _ = _signer(key, tmp_path, "good")
    frame = _param_set(1.0).pack(good)
    assert [m.get_type() for m in parsers[0].parse_buffer(bytearray(frame))] == ["PARAM_SET"]
    assert [m.get_type() for m in parsers[1].parse_buffer(bytearray(frame))] == ["BAD_DATA"]
    assert b.counts()[REPLAYED] == 1


def test_the_simulator_link_signs_with_a_key_of_its_own(tmp_path):
    """Telemetry signed for a ground station (the key itself) is refused on
    the simulator link (a key derived from it), and the reverse."""
    key = generate_key()
    sim_rx = Signing(key, TimestampStore(tmp_path / "sim.ts", 10 * TICKS_PER_SECOND)).link("autopilot", SIM_LINK)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    sim_rx.install(parser)
    gcs_telemetry, _ = _signer(key, tmp_path, "ap-gcs", system=1, component=1)
    servo = mavlink.MAVLink_servo_output_raw_message(0, 0, *([1900] * 8))
    assert [m.get_type() for m in parser.parse_buffer(bytearray(servo.pack(gcs_telemetry)))] == ["BAD_DATA"]
    assert sim_rx.counts()[BAD_SIGNATURE] == 1
    ap = Signing(key, TimestampStore(tmp_path / "ap.ts", 10 * TICKS_PER_SECOND))
    ap_sim = mavlink.MAVLink(None, 1, 1)
    ap.link("sim", SIM_LINK).install(ap_sim)
    assert [m.get_type() for m in parser.parse_buffer(bytearray(servo.pack(ap_sim)))] == ["SERVO_OUTPUT_RAW"]


def test_frames_from_before_a_restart_and_from_the_far_future_are_refused(tmp_path):
    key = generate_key()
    store = tmp_path / "rx.ts"
    good, _ = _signer(key, tmp_path, "good")
    captured = _param_set(1.0).pack(good)  # captured before the receiver's restart
    store.write_text(f"{_frame_timestamp(captured) + 5}\n")  # what the receiver's last run stored
    rx_signing = Signing(key, TimestampStore(store, 10 * TICKS_PER_SECOND))
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    link = rx_signing.link("rx")
    link.install(parser)
    assert [m.get_type() for m in parser.parse_buffer(bytearray(captured))] == ["BAD_DATA"]
    assert link.counts()[REPLAYED] == 1
    good.signing.timestamp = max(good.signing.timestamp, rx_signing.first_timestamp)  # the peer caught up
    assert [m.get_type() for m in parser.parse_buffer(bytearray(_param_set(2.0).pack(good)))] == ["PARAM_SET"]
    before = link.state.timestamp
    good.signing.timestamp = wall_timestamp() + 2 * 24 * 3600 * TICKS_PER_SECOND  # a wrong clock, two days on
    assert [m.get_type() for m in parser.parse_buffer(bytearray(_param_set(3.0).pack(good)))] == ["BAD_DATA"]
    assert link.counts()[FUTURE] == 1 and link.state.timestamp == before  # not adopted


# -- the timestamp -------------------------------------------------------------
def test_timestamp_store_starts_past_every_timestamp_used_even_without_a_clean_exit(tmp_path):
    path = tmp_path / "ts"
    reserve = 10 * TICKS_PER_SECOND
    store = TimestampStore(path, reserve)
    first = store.start()
    assert first >= wall_timestamp() - TICKS_PER_SECOND
    used = first
    for _ in range(1000):  # 100 s of timestamps, in 0.1 s steps
        used += TICKS_PER_SECOND // 10
        store.advance(used)
        assert store.reserved > used  # always ahead of what is used
    # one write per half reservation (5 s), not one per step
    assert 100 / 5 - 2 <= store.writes <= 100 / 5 + 2
    # "killed" here: no close, nothing else written; the next start is past it
    assert TimestampStore(path, reserve).start() > used
    # a clean exit stores the last one used, not the reservation
    store.finish(used)
    assert path.read_text().split() == [str(used + 1), str(used)]

    path.write_text("12 monkeys\n")
    with pytest.raises(ConfigError, match="not a 48-bit timestamp") as exc:
        TimestampStore(path, 10).start()
    assert "monkeys" not in str(exc.value)  # the contents are never shown (it may be a key)


def test_the_key_file_is_not_taken_for_the_timestamp_file(tmp_path, key_file):
    with pytest.raises(ConfigError, match="that is the key file"):
        Signing.from_key_file(key_file, "gcs", timestamp_file=key_file)


def test_outgoing_timestamps_follow_the_clock(tmp_path):
    key = generate_key()
    signing = Signing(key, TimestampStore(tmp_path / "ts", 10 * TICKS_PER_SECOND))
    mav = mavlink.MAVLink(None, 1, 1)
    link = signing.link("x")
    link.install(mav)
    a = _frame_timestamp(_param_set(1.0).pack(mav))
    time.sleep(0.05)
    signing.tick()
    b = _frame_timestamp(_param_set(1.0).pack(mav))
    assert b - a >= 0.04 * TICKS_PER_SECOND  # the clock moved it on, not just +1
    assert signing.store.reserved > b


# -- the log never holds the key ------------------------------------------------
def test_a_logged_setup_signing_keeps_the_message_but_not_the_key(tmp_path):
    key = generate_key()
    path = tmp_path / "log.mcap"
    logger = McapLogger(path)
    mav = mavlink.MAVLink(None, 255, 190)
    msg = mavlink.MAVLink_setup_signing_message(1, 1, list(key), 123)
    msg = mav.decode(bytearray(msg.pack(mav)))
    assert logger.write(msg)
    logger.close()
    raw = path.read_bytes()
    assert key not in raw and key.hex().encode() not in raw
    logged = list(read_log(path).mavlink("SETUP_SIGNING"))
    assert len(logged) == 1 and logged[0].initial_timestamp == 123
    assert list(logged[0].secret_key) == [0] * 32


# -- the programs, signed ----------------------------------------------------------
@pytest.fixture
def key_file(tmp_path) -> Path:
    return write_key(tmp_path / "falcon.key", generate_key())


def _autopilot_gcs_address(session: HilSession):
    """Where the autopilot's ground-station socket is (the session link's peer)."""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        clients = list(session.link.conn.clients)  # pymavlink's udpin: who has talked to it
        if clients:
            return clients[0]
        time.sleep(0.05)
    raise AssertionError("never heard the autopilot")


def _param(session: HilSession, name: str) -> float:
    return session.link.param_get(name).value


@pytest.mark.hil
def test_signed_vehicle_refuses_unsigned_and_wrongly_signed_commands_params_and_missions(tmp_path, key_file):
    with HilSession(tmp_path, signing_key=key_file) as session:
        link = session.link
        session.arm_when_ready()  # the signed sim link carries sensors; a signed command arms
        assert link.arm(False) == 0
        horizon = _param(session, "MPC_HORIZON")
        mission_before = link.download_mission()
        target = _autopilot_gcs_address(session)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        plain = mavlink.MAVLink(None, *GCS)
        wrong, _ = _signer(generate_key(), tmp_path, "intruder")
        attacks = [
            mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
            _param_set(horizon + 5),
            mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_MISSION),
            mavlink.MAVLink_mission_count_message(1, 1, 1, mavlink.MAV_MISSION_TYPE_MISSION),
        ]
        since = time.monotonic()
        for mav in (plain, wrong):
            for msg in attacks:
                sock.sendto(msg.pack(mav), target)
        sock.close()
        # the totals come in reports at most every 5 s: the first may have been
        # sent between the unsigned and the wrongly signed ones
        counts, deadline = {}, time.monotonic() + 15.0
        while time.monotonic() < deadline:
            for text in session.statustexts(since):
                if "sign refused" in text:
                    counts = dict((k, int(v)) for v, k in re.findall(r"(\d+) (unsig|badsig|replay|future)", text))
            if counts.get("unsig", 0) >= len(attacks) and counts.get("badsig", 0) >= len(attacks):
                break
            time.sleep(0.1)
        assert counts.get("unsig", 0) >= len(attacks) and counts.get("badsig", 0) >= len(attacks), counts
        # nothing happened: disarmed, parameter and mission as they were
        assert _param(session, "MPC_HORIZON") == horizon
        assert link.download_mission() == mission_before
        link.drain()  # the HEARTBEATs queued since the arming above
        hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 3.0)
        assert hb is not None and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert "PARAM_SET" in Path(session.ap_out.name).read_text()  # the log says which kinds


@pytest.mark.hil
def test_a_replayed_signed_parameter_write_is_refused(tmp_path, key_file):
    key = load_key(key_file)
    with HilSession(tmp_path, signing_key=key_file) as session:
        link = session.link
        target = _autopilot_gcs_address(session)
        horizon = _param(session, "MPC_HORIZON")
        # a signed write from another ground station (its own stream), captured
        other, _ = _signer(key, tmp_path, "other-gcs", system=254)
        captured = _param_set(horizon + 3).pack(other)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.sendto(captured, target)
        assert link.wait(lambda m: m.get_type() == "PARAM_VALUE" and decode(m.param_value, m.param_type) == horizon + 3,
                         3.0)
        assert link.param_set("MPC_HORIZON", horizon).value == horizon  # put back by the operator
        since = time.monotonic()
        for _ in range(3):
            sock.sendto(captured, target)  # the attacker replays what was captured
        sock.close()
        assert session.wait_statustext(" 3 replay", 12.0, since=since) is not None  # (not 13; reports every 5 s)
        assert _param(session, "MPC_HORIZON") == horizon


@pytest.mark.hil
def test_the_signed_simulator_refuses_an_unsigned_autopilot(tmp_path, key_file):
    """Only the simulator has the key: the autopilot's unsigned HEARTBEATs and
    actuator commands are refused, so the simulator never takes it for its
    autopilot, never steps, and the vehicle cannot be armed or driven."""
    with HilSession(tmp_path, sim_args=["--signing-key", str(key_file)]) as session:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and "signing refused" not in session.sim_log():
            time.sleep(0.1)
        log = session.sim_log()
        assert "signing refused: " in log and "HEARTBEAT" in log, log
        assert "autopilot at" not in log  # no contact, no lockstep
        assert session.link.arm(True) != 0  # no sensors ever reached the autopilot
        assert not session.recorded("DEBUG_FLOAT_ARRAY")


@pytest.mark.hil
def test_signing_timestamp_survives_a_sigkill_and_the_key_appears_in_no_log(tmp_path, key_file):
    key = load_key(key_file)
    stamps = []  # (wall, timestamp) of every signed frame from the autopilot

    def spy(msg):
        buf = msg.get_msgbuf()
        if msg.get_srcComponent() == 1 and msg.get_signed():
            stamps.append((time.monotonic(), _frame_timestamp(buf)))

    mcap = tmp_path / "signed.mcap"
    gcs2 = free_udp_port()
    with HilSession(tmp_path, signing_key=key_file, autopilot_args=["--gcs", f"127.0.0.1:{gcs2}"]) as session:
        logger = subprocess.Popen(program("uuv-gcs", "gcs_tools") + ["--connect", f"udpin:127.0.0.1:{gcs2}",
                                                                     "--signing-key", str(key_file), "log", str(mcap)],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=_env())
        try:
            assert b"logging to" in logger.stdout.readline()  # (printed once its link is open)
            previous = session.link.on_message
            session.link.on_message = lambda m: (spy(m), previous(m))
            session.arm_when_ready()
            time.sleep(1.0)
            session.autopilot.kill()
            session.autopilot.wait(5)
            # what the killed program sent is all received before the cut
            # (its last telemetry datagrams can still be on the way)
            time.sleep(0.3)
            killed = time.monotonic()
            before = max(s for _, s in stamps)
            store = tmp_path / "falcon.key.autopilot.timestamp"
            assert int(store.read_text().split()[0]) > before  # the reservation was ahead of what was used
            # a clock set back an hour would not save a program without the store:
            # forward-date the store and check the restarted program starts from it
            ahead = wall_timestamp() + 3600 * TICKS_PER_SECOND
            store.write_text(f"{ahead}\n")
            session.link.drain()
            session.start_autopilot()
            assert session.link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 10.0)
            after = [s for t, s in stamps if t > killed]
            assert after and min(after) >= ahead > before
            # and the restarted autopilot is served by the (still running) sim and GCS
            restarted = time.monotonic()
            assert session.link.param_get("MPC_HORIZON") is not None
            deadline = restarted + 10
            while time.monotonic() < deadline and not session.recorded("DEBUG_FLOAT_ARRAY", since=restarted):
                time.sleep(0.05)
            assert session.recorded("DEBUG_FLOAT_ARRAY", since=restarted), "the simulator refused the restarted autopilot"
            logger.send_signal(signal.SIGINT)
            log_out = b"logging to\n" + logger.communicate(timeout=10)[0]
        finally:
            if logger.poll() is None:  # a failed assertion must not leave it running
                logger.kill()
                logger.wait(5)
    secrets = [key, key.hex().encode(), key.hex().upper().encode()]
    files = [mcap, *tmp_path.glob("*.log"), *tmp_path.glob("*.timestamp")]
    for path in files:
        raw = path.read_bytes()
        assert not any(s in raw for s in secrets), f"key found in {path.name}"
    assert not any(s in log_out for s in secrets)
    assert read_log(mcap).message_count > 100, (log_out, read_log(mcap).channels)  # the signed telemetry was logged


def test_a_timestamp_that_cannot_be_stored_is_reported_and_the_link_goes_on(tmp_path):
    key = generate_key()
    store_path = tmp_path / "ts"
    signing = Signing(key, TimestampStore(store_path, 10))
    mav = mavlink.MAVLink(None, 1, 1)
    signing.link("x").install(mav)
    store_path.unlink()
    store_path.mkdir()  # now the rename onto it fails (even for root)
    signing.tick()
    warning = signing.store_warning()
    assert warning is not None and "cannot store it" in warning and key.hex() not in warning
    assert signing.store_warning() is None  # said once
    assert _param_set(1.0).pack(mav)  # still signing


@pytest.mark.hil
def test_the_demo_flies_signed_end_to_end(tmp_path):
    """`uuv-gcs demo --signed`: one key on all three links; the helix is flown,
    logged and reported as unsigned, nothing is refused, the key is in no
    output."""
    import json

    out = tmp_path / "demo"
    done = subprocess.run(program("uuv-gcs", "gcs_tools") + ["demo", "--signed", "--no-noise", "--out", str(out)],
                          capture_output=True, timeout=600, env=_env())
    assert done.returncode == 0, done.stdout.decode() + done.stderr.decode()
    key = load_key(out / "signing.key")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] > 4900 and summary["rms_error_last_50s"] < 0.15
    assert summary["peak_abs_thrust_demand"] <= 1.0
    sim_log, ap_log = (out / "sim.log").read_text(), (out / "autopilot.log").read_text()
    assert "signing on" in sim_log and "signing on" in ap_log
    assert "signing refused: 0 unsigned, 0 bad signature, 0 replayed, 0 future" in sim_log
    assert "'signing_refused': {'unsigned': 0, 'bad signature': 0, 'replayed': 0, 'future': 0}" in ap_log
    for path in [*out.iterdir(), None]:
        raw = done.stdout + done.stderr if path is None else path.read_bytes()
        if path is not None and path.name == "signing.key":
            continue
        assert key not in raw and key.hex().encode() not in raw, path


def test_signing_settings_are_validated_with_errors_that_name_the_key():
    from uuv_core.config import Section
    from uuv_core.signing import SigningSettings

    good = {"key_file": "", "timestamp_file": "", "links": ["gcs"], "allow_unsigned": ["RADIO_STATUS"],
            "reserve": 10.0, "report_interval": 5.0}
    assert SigningSettings.from_config(Section.from_dict(good, "t.toml"), ("gcs", "sim")).links == ("gcs",)
    bad = [({"links": ["radio"]}, "links"), ({"allow_unsigned": ["NOT_A_MESSAGE"]}, "allow_unsigned"),
           ({"allow_unsigned": "RADIO_STATUS"}, "allow_unsigned"), ({"reserve": float("nan")}, "reserve"),
           ({"report_interval": 0}, "report_interval")]
    for change, key in bad:
        with pytest.raises(ConfigError, match=f"t.toml: {key}"):
            SigningSettings.from_config(Section.from_dict({**good, **change}, "t.toml"), ("gcs", "sim"))


@pytest.mark.parametrize("name,module", [("uuv-autopilot", "autopilot"), ("uuv-sim", "sim_vehicle")])
def test_a_bad_key_file_stops_the_program_with_a_clear_error(tmp_path, name, module):
    loose = tmp_path / "loose.key"
    key = generate_key()
    loose.write_text(key.hex())
    os.chmod(loose, 0o644)
    for path, message in ((tmp_path / "missing.key", "no such file"), (loose, "others may read it")):
        done = subprocess.run(program(name, module) + ["--signing-key", str(path), "--duration", "1"],
                              capture_output=True, text=True, timeout=60, env=_env())
        assert done.returncode == 2 and message in done.stderr, done.stderr
        assert key.hex() not in done.stdout + done.stderr


@pytest.mark.hil
@pytest.mark.skipif(mavproxy_path() is None, reason="MAVProxy not installed (pip install '.[test]')")
def test_mavproxy_with_the_passphrase_joins_the_signed_vehicle(tmp_path):
    """The key `uuv-gcs signing keygen --passphrase` writes is MAVProxy's:
    unsigned, MAVProxy's parameter write is refused; after `signing key
    PASSPHRASE` the same write is accepted."""
    passphrase = "falcon-sea-trial"
    key_path = tmp_path / "falcon.key"
    done = subprocess.run(program("uuv-gcs", "gcs_tools") + ["signing", "keygen", str(key_path), "--passphrase"],
                          input=passphrase + "\n", capture_output=True, text=True, timeout=60, env=_env())
    assert done.returncode == 0 and passphrase not in done.stdout
    mp_port = free_udp_port()
    with HilSession(tmp_path, signing_key=key_path, autopilot_args=["--gcs", f"127.0.0.1:{mp_port}"]) as session:
        with MavproxyConsole(tmp_path, mp_port, "param,signing") as mavproxy:
            horizon = session.link.param_get("MPC_HORIZON").value
            time.sleep(4.0)  # MAVProxy connects and starts its modules
            since = time.monotonic()
            mavproxy.say(f"param set MPC_HORIZON {horizon + 1:.0f}", 3.0)
            assert session.link.param_get("MPC_HORIZON").value == horizon
            assert session.wait_statustext("sign refused", 8.0, since=since) is not None
            mavproxy.say(f"signing key {passphrase}", 1.0)
            mavproxy.say(f"param set MPC_HORIZON {horizon + 2:.0f}", 3.0)
            assert session.link.param_get("MPC_HORIZON").value == horizon + 2, mavproxy.log()[-2000:]


def test_keygen_takes_a_passphrase_from_stdin_only_and_refuses_a_short_one(tmp_path):
    base = program("uuv-gcs", "gcs_tools") + ["signing", "keygen"]
    short = subprocess.run(base + [str(tmp_path / "a.key"), "--passphrase"], input="too short\n",
                           capture_output=True, text=True, timeout=60, env=_env())
    assert short.returncode == 2 and "at least 12 characters" in short.stderr
    assert not (tmp_path / "a.key").exists()
    done = subprocess.run(base + [str(tmp_path / "b.key"), "--passphrase"], input="a long enough phrase\n",
                          capture_output=True, text=True, timeout=60, env=_env())
    assert done.returncode == 0 and load_key(tmp_path / "b.key") == key_from_passphrase("a long enough phrase")
    again = subprocess.run(base + [str(tmp_path / "b.key")], capture_output=True, text=True, timeout=60, env=_env())
    assert again.returncode == 1 and "never overwritten" in again.stderr


def test_after_a_sigkill_a_peer_near_the_clock_is_accepted_though_behind_the_reservation(tmp_path):
    """The floor is the newest timestamp stored as used, not the reservation
    (up to 10 s ahead): a genuine new stream starting at the clock passes."""
    key = generate_key()
    store = tmp_path / "rx.ts"
    now = wall_timestamp()
    store.write_text(f"{now + 10 * TICKS_PER_SECOND} {now - TICKS_PER_SECOND}\n")  # killed 1 s after a write
    signing = Signing(key, TimestampStore(store, 10 * TICKS_PER_SECOND))
    assert signing.first_timestamp >= now + 10 * TICKS_PER_SECOND  # never reuses a reserved timestamp
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    signing.link("rx").install(parser)
    peer, _ = _signer(key, tmp_path, "peer")
    assert [m.get_type() for m in parser.parse_buffer(bytearray(_param_set(1.0).pack(peer)))] == ["PARAM_SET"]
