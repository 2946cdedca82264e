"""`uuv-gcs demo` end to end (issue #4, items 1-2): three processes over
loopback fly the helix, the MCAP log is complete and valid, and the report
computed from it matches the flight."""
import json
import signal
import subprocess
import time

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from autopilot.configuration import AutopilotConfig
from studies.closed_loop import HelixMission, fly_in_process
from gcs_tools.flight_record import record_from_messages
from gcs_tools.mcap_log import read_log
from gcs_tools.run_record import summarize
from sim_vehicle.configuration import SimConfig
from uuv_core.config import Section
from uuv_core.geodesy import Origin

from tests.support.hil_harness import _env, program

pytestmark = pytest.mark.hil


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    start = time.monotonic()
    # noise-free, so that the flight is deterministic and comparable with the
    # in-process study (tests/hil/test_hil.py covers the noisy flight)
    done = subprocess.run(program("uuv-gcs", "gcs_tools") + ["demo", "--out", str(out), "--no-noise"],
                          capture_output=True,
                          text=True, timeout=600, env=_env())
    assert done.returncode == 0, done.stdout + done.stderr
    return out, done, time.monotonic() - start


def test_demo_writes_the_log_and_the_report(demo):
    out, done, wall = demo
    for name in ("demo.mcap", "summary.json", "tables.md", "fig_tracking.png"):
        assert (out / name).exists(), name
    assert "final error" in done.stdout and "peak demanded" in done.stdout
    assert "stopped at" in (out / "sim.log").read_text()  # the demo stopped what it started
    assert "stopped" in (out / "autopilot.log").read_text()
    print(f"demo: {wall:.1f} s wall")


def test_report_states_the_flights_figures(demo):
    out, _, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "fbstt" and summary["steps"] > 4900
    assert summary["peak_abs_thrust_demand"] <= 1.0 and summary["saturated_fraction"] == 0.0
    assert summary["rms_error_last_50s"] < 0.15
    # the same figures, recomputed independently from the raw log ...
    log = read_log(out / "demo.mcap")
    record = record_from_messages(list(log.mavlink()), Origin.load(), "fbstt", "constrained")
    again = summarize(record)
    for key in ("peak_abs_thrust_demand", "rms_error_last_50s", "saturated_fraction"):
        assert again[key] == pytest.approx(summary[key], rel=1e-9)
    # ... and they match the in-process study of the same scenario
    study = Section.load("study.toml")
    mission = HelixMission.from_config(study.section("mission"), 100.0)
    ref = summarize(fly_in_process("fbstt", "constrained", AutopilotConfig.load(), SimConfig.load(),
                                   mission.waypoint_trajectory(), mission.helix, 100.0))
    print(f"demo peak {summary['peak_abs_thrust_demand']:.4f} / in-process {ref['peak_abs_thrust_demand']:.4f}; "
          f"RMS {summary['rms_error_last_50s']:.4f} / {ref['rms_error_last_50s']:.4f}")
    assert summary["peak_abs_thrust_demand"] == pytest.approx(ref["peak_abs_thrust_demand"], abs=0.01)
    assert summary["rms_error_last_50s"] == pytest.approx(ref["rms_error_last_50s"], abs=0.005)
    for axis in ("x", "y", "z"):
        assert summary["final_error"][axis] == pytest.approx(ref["final_error"][axis], abs=0.02)
    tables = (out / "tables.md").read_text()
    assert f"{summary['max_thrust_demand']['T1']:.4f}" in tables and "Link statistics" in tables


def test_log_is_complete_and_every_message_decodes_by_its_schema(demo):
    out, _, _ = demo
    with open(out / "demo.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 10000
        schemas = summary.schemas
        channels = summary.channels
        assert channels and all(ch.schema_id in schemas for ch in channels.values())
        topics = {ch.topic for ch in channels.values()}
        assert {"/mavlink/1/1/HEARTBEAT", "/mavlink/1/1/DEBUG_FLOAT_ARRAY", "/mavlink/1/1/HIL_STATE_QUATERNION",
                "/log"} <= topics
        assert any("pose" in t for t in topics)
        assert {"/scene/vehicle", "/scene/truth", "/scene/paths"} <= topics  # the 3-D scene (protobuf)
        assert all(s.encoding == "protobuf" for s in schemas.values())
        count = 0  # protobuf's own decoder (mcap-protobuf-support) reads every message by its channel's schema
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert decoded.DESCRIPTOR.full_name == schema.name and channel.message_encoding == "protobuf"
            count += 1
        assert count == summary.statistics.message_count


def test_no_telemetry_sequence_gap_at_full_lockstep_speed(demo):
    out, _, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    autopilot = summary["link"]["1/1"]
    assert autopilot["received"] > 10000
    assert autopilot["lost"] == 0, autopilot


def test_demo_stops_everything_on_ctrl_c(tmp_path):
    proc = subprocess.Popen(program("uuv-gcs", "gcs_tools") + ["demo", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
    # Ctrl-C once the flight is under way: the demo has said how the mission starts (its first line) and
    # its log has grown past 100 kB (the whole flight's is ~2.4 MB).  Not after a wall-clock wait: at full
    # lockstep speed the 100 s flight can take less than 3 s of wall time, and a Ctrl-C after its end
    # tests nothing.
    first = proc.stdout.readline()
    assert "mission start" in first, first
    log_file = tmp_path / "demo.mcap"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log_file.exists() and log_file.stat().st_size > 100_000):
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=30)
    output = first + output
    assert proc.returncode == 130, output
    assert "wrote" not in output, output  # stopped, not finished
    assert "stopped at" in (tmp_path / "sim.log").read_text()
    log = read_log(tmp_path / "demo.mcap")
    assert log.complete  # closed cleanly, with its summary
