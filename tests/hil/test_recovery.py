"""Issue 5, the freewheel defect: the simulator link cut, or the autopilot
stalled, for ~1.2 s 20 s into the paper's helix -- real programs, real UDP on
loopback.

The simulator gives up on the autopilot after [hil] autopilot_timeout
(0.5 s) and freewheels at zero thrust; the autopilot, silent sensors after
FS_SENS_TOUT (0.5 s), goes to zero thrust too (CRITICAL).  20 s in, the
vehicle is still closing the paper's 10 m start offset at full correction
speed; before the fix the resumed FBSTT saturated, lost the heading and kept
an RMS error of ~5 m for the rest of the helix.  Now the autopilot re-engages
on a fresh estimate, with a fresh controller and the reference paused for
the time lost (autopilot/engagement.py): here, since flying the resumption
ahead says it would saturate, after stopping the vehicle and turning it to
the path.  The helix then tracks as if nothing had happened.

The blackout is the relay's (tests/support/lossy_relay.py, every datagram both ways
dropped); the stall is SIGSTOP / SIGCONT of the autopilot, after which it
reads the simulator's queued freewheel steps one dt apart -- told from
lockstep steps only by the mark on the wire (docs/hil_protocol.md).
"""
from __future__ import annotations

import os
import re
import signal
import time

import numpy as np
import pytest

from uuv_core.mavlink.modes import Mode
from gcs_tools.vehicle_link import helix_mission_items
from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import RelayedSession, helix_rms

pytestmark = pytest.mark.hil

#: mission time (s) of the outage, and its wall length (s): the defect's case
OUTAGE_AT, OUTAGE = 19.8, 1.3
#: wall seconds a helix with one outage may take (it takes ~5-30 s here)
FLIGHT_TIMEOUT = 240.0


def _start_helix(session: RelayedSession) -> float:
    assert session.link.upload_mission(helix_mission_items(session.origin)) == mavlink.MAV_MISSION_ACCEPTED
    session.arm_when_ready()
    start = time.monotonic()
    assert session.link.set_mode(Mode.MISSION) == mavlink.MAV_RESULT_ACCEPTED
    return start


def _fly_through(session: RelayedSession, outage) -> dict:
    """Start the helix, cause ``outage()`` at mission time OUTAGE_AT, fly to
    the end; the figures of the flight."""
    start = _start_helix(session)
    hit = session.wait_mission_time(OUTAGE_AT, 60.0)
    began = time.monotonic()
    outage()
    ended = began + OUTAGE  # (a blackout is ordered and runs by itself; a stall returns at its end)
    assert session.wait_statustext("mission complete", FLIGHT_TIMEOUT, since=start) is not None, \
        f"mission did not complete; texts {session.statustexts()[-10:]}; sim log:\n{session.sim_log()[-1500:]}"
    wall = time.monotonic() - start
    record = session.flight_record("noise")
    after = record.t >= hit
    texts = session.statustexts(since=began)
    # out of the loop: sensor silence seen, or (a stalled autopilot) the simulator's freewheel steps read
    lost = min((t for t in (session.wait_statustext(text, 0.1, since=began)
                            for text in ("sensor stream lost", "simulator freewheeled")) if t is not None),
               default=None)
    back = session.wait_statustext("control back after", 0.1, since=began)
    session.sim.terminate()  # for its final counters
    session.sim.wait(10)
    log = session.sim_log()
    silent = re.search(r"autopilot silent for ([0-9.]+) s", log)
    counters = {name: int(value) for name, value in re.findall(r"(\w+) (\d+)", log.split("stopped at", 1)[-1])}
    return dict(log=log, counters=counters, hit=hit, began=began, ended=ended, wall=wall, record=record, texts=texts,
                rms=helix_rms(record), peak_demand=float(np.max(np.abs(record.T_demand[after]))),
                peak_applied=float(np.max(np.abs(record.T_applied[after]))),
                lost=None if lost is None else lost - began, back=None if back is None else back - ended,
                sim_silent=None if silent is None else float(silent.group(1)))


def _check(figures: dict, what: str, react_within: float) -> None:
    """``react_within``: wall seconds from the outage's start within which the
    autopilot must have said it is out of the loop (zero thrust)."""
    f = figures
    record = f["record"]
    ms = lambda key: "never" if f[key] is None else f"{f[key] * 1e3:.0f} ms"  # noqa: E731
    print(f"\n{what} of {OUTAGE} s at mission time {f['hit']:.2f} s: the simulator freewheeled after "
          f"{f['sim_silent']} s of silence; the autopilot out of the loop (zero thrust) "
          f"{ms('lost')} after the outage began; control back {ms('back')} after it ended; helix done in "
          f"{f['wall']:.1f} s wall; RMS(last 50 s) {f['rms']:.4f} m, peak |T_bar| after: demanded "
          f"{f['peak_demand']:.3f}, applied {f['peak_applied']:.3f}; texts {f['texts']}")
    assert f["sim_silent"] is not None and f["sim_silent"] <= 0.6  # [hil] autopilot_timeout 0.5 s
    assert f["lost"] is not None and f["lost"] < react_within
    assert f["back"] is not None and f["back"] < 5.0
    assert any("mission resumed" in t for t in f["texts"]), f["texts"]
    assert record.t[-1] > 99.9 and np.all(np.diff(record.t) >= 0)  # the whole helix, the clock only paused
    assert np.all(np.isfinite(record.T_applied)) and np.max(np.abs(record.T_applied)) <= 1.0
    assert f["peak_demand"] < 0.95  # never saturated after the outage
    assert f["rms"] < 0.2


def test_blackout_of_the_simulator_link_then_fbstt_tracks(tmp_path):
    session = RelayedSession(tmp_path, noise=True)
    relay = session.relay_sim(isolated=True, seed=5)  # its own process: a lockstep link must not wait on ours
    with session:
        figures = _fly_through(session, lambda: relay.blackout(OUTAGE))
        blacked = {name: s.blacked_out for name, s in relay.stats.items()}
    _check(figures, "simulator link blackout", react_within=1.0)  # FS_SENS_TOUT 0.5 s + the ground link
    assert blacked["to_client"] > 0 and blacked["to_server"] > 0, blacked
    assert "lockstep resumed" in figures["log"]
    # freewheeled in real time (each step marked) for the rest of the outage
    assert figures["counters"]["freewheel_steps"] >= 0.5 * (OUTAGE - 0.5) / 0.02, figures["counters"]


def test_stalled_autopilot_reads_the_queued_freewheel_steps_then_fbstt_tracks(tmp_path):
    session = RelayedSession(tmp_path, noise=True)

    def stall() -> None:
        os.kill(session.autopilot.pid, signal.SIGSTOP)
        try:
            time.sleep(OUTAGE)
        finally:
            os.kill(session.autopilot.pid, signal.SIGCONT)

    with session:
        figures = _fly_through(session, stall)
    # the simulator freewheeled while the autopilot slept and queued its steps
    # in the autopilot's socket; the autopilot answered them (late: stale) ...
    counters = figures["counters"]
    assert counters["freewheel_steps"] > 10 and counters["stale"] > 5, counters
    # ... with zero thrust, and came back into the loop once lockstep was back
    _check(figures, "autopilot stalled (SIGSTOP)", react_within=OUTAGE + 1.0)  # it cannot while stopped
