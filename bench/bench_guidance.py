"""Large missions: building a 10,000-waypoint trajectory, sampling it, and
uploading 10,000 items through the mission server, timed side by side with
the 100-waypoint helix of the paper so the ratio says how the cost grows.

    python -m bench.bench_guidance
"""
from __future__ import annotations

import argparse
import timeit

import numpy as np

from autopilot.guidance import WaypointTrajectory
from autopilot.mission_protocol import MissionServer
from studies.results import results_argument, run_with_results
from uuv_core.helix import helix_waypoints
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import MissionItem


def build_and_sample(duration: float, samples: int = 2000) -> tuple[float, float]:
    """(build s, best us per sample()) for the helix of ``duration`` s (a waypoint per second)."""
    waypoints, speed = helix_waypoints(duration=duration)
    build = min(timeit.repeat(lambda: WaypointTrajectory(waypoints, speed), number=1, repeat=3))
    traj = WaypointTrajectory(waypoints, speed)
    ts = np.random.default_rng(0).uniform(0.0, traj.duration, samples).tolist()
    best = min(timeit.repeat(lambda: [traj.sample(t) for t in ts], number=1, repeat=5)) / samples
    return build, best * 1e6


def upload(n: int) -> float:
    """Seconds to upload ``n`` waypoint items through a MissionServer (no link: its messages answered in turn)."""
    out = []
    server = MissionServer(out.append, lambda: 0.0, lambda items: (M.MAV_MISSION_ACCEPTED, ""), max_items=65535)
    encoder = M.MAVLink(None, srcSystem=255, srcComponent=190)
    items = [MissionItem(i, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                         10_000 * i, 0, 3.0) for i in range(n)]

    def run():
        out.clear()
        count = M.MAVLink_mission_count_message(1, 1, n, 0)
        count.pack(encoder)
        server.handle(count)
        for item in items:
            msg = item.to_int_message(1, 1)
            msg.pack(encoder)
            server.handle(msg)
        if not (out[-1].get_type() == "MISSION_ACK" and out[-1].type == M.MAV_MISSION_ACCEPTED):
            raise RuntimeError(f"upload not accepted: {out[-1]}")

    return min(timeit.repeat(run, number=1, repeat=3))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("guidance", "Large missions (bench_guidance)", _run, args)


def _run(args) -> int:
    print("| mission | build (s) | sample() (us) | upload (s) |")
    print("|---|---|---|---|")
    rows = {}
    for label, duration, n in (("helix, 100 waypoints", 100.0, 101), ("10,000 waypoints", 9999.0, 10_000)):
        build, sample = build_and_sample(duration)
        rows[label] = (build, sample, upload(n))
        print(f"| {label} | {build:.4f} | {sample:.1f} | {rows[label][2]:.3f} |")
    small, big = rows["helix, 100 waypoints"], rows["10,000 waypoints"]
    print(f"\nratios 10,000 / 100: build {big[0] / small[0]:.0f}x, sample {big[1] / small[1]:.2f}x, "
          f"upload {big[2] / small[2]:.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
