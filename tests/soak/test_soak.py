"""Long runs (issue #5): an hour of simulated time in lockstep, helix missions
back to back; no memory growth beyond 10 % after warm-up, no drift in the
loop's speed.  Not in the default run: `pytest -m soak`."""
import os
import time

import numpy as np
import pytest

from uuv_core.mavlink.modes import Mode
from gcs_tools.vehicle_link import helix_mission_items

from uuv_core.signing import generate_key, write_key

from tests.support.hil_harness import HilSession

pytestmark = [pytest.mark.soak, pytest.mark.hil]

SIMULATED_SECONDS = float(os.environ.get("SOAK_SECONDS", "3600"))
#: SOAK_SIGNED=1: every link MAVLink 2 signed (the signing state must not grow either)
SIGNED = os.environ.get("SOAK_SIGNED", "") not in ("", "0")
MISSION_SECONDS = 100.0
WARMUP_MISSIONS = 3


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def test_an_hour_of_missions_back_to_back(tmp_path):
    missions = int(np.ceil(SIMULATED_SECONDS / MISSION_SECONDS))
    key = write_key(tmp_path / "soak.key", generate_key()) if SIGNED else None
    session = HilSession(tmp_path, noise=True, record=False, signing_key=key).start()
    walls, rss = [], []
    try:
        items = helix_mission_items(session.origin)
        assert session.link.upload_mission(items) == 0
        session.arm_when_ready()
        for k in range(missions):
            start = time.monotonic()
            assert session.link.set_mode(Mode.MISSION) == 0
            assert session.wait_statustext("mission complete", 120.0, since=start) is not None, f"mission {k}"
            walls.append(time.monotonic() - start)
            rss.append((rss_kib(session.sim.pid), rss_kib(session.autopilot.pid)))
            assert session.link.set_mode(Mode.HOLD) == 0
    finally:
        session.stop()
    rss = np.array(rss, dtype=float)
    base = rss[WARMUP_MISSIONS - 1]
    growth = rss[-1] / base - 1.0
    speed = 100.0 / np.array(walls)
    first, last = speed[WARMUP_MISSIONS:WARMUP_MISSIONS + 5].mean(), speed[-5:].mean()
    print(f"soak{' (signed)' if SIGNED else ''}: {missions} missions ({missions * MISSION_SECONDS:.0f} s simulated) in {sum(walls):.0f} s; "
          f"RSS sim {base[0]:.0f} -> {rss[-1, 0]:.0f} KiB ({100 * growth[0]:+.1f} %), "
          f"autopilot {base[1]:.0f} -> {rss[-1, 1]:.0f} KiB ({100 * growth[1]:+.1f} %); "
          f"speed {first:.1f}x -> {last:.1f}x real time")
    assert np.all(growth <= 0.10)
    assert last >= 0.7 * first  # no drift (the machine is shared: a generous band)
