#!/usr/bin/env python3
"""Controller running time, side by side in one run (the paper's Fig. 8).

For each round, each controller (BSTT, FBSTT, MPC, fbstt_robust) flies the paper's 100 s helix in
process (sensors, EKF, controller, physics: the study's pipeline) and every
controller step is timed; rounds interleave the controllers so that drift in
the shared machine's speed hits all three alike.  Prints

1. per-step controller time (median, p99), the ratios to BSTT, and
   fbstt_robust's against the MPC's;
2. the wall time of each whole 100 s run and its real-time factor;
3. a micro-benchmark of one FBSTT / BSTT step on fixed inputs (best of
   repeats) with its parts: guidance sample, kinematic law (with and
   without the fuzzy rule), sliding-mode law, allocation.

Usage: python -m bench.bench_controllers [--rounds 3] [--duration 100]
"""
from __future__ import annotations

import argparse
import sys
import time
import timeit

import numpy as np

from autopilot.configuration import CONTROLLERS, AutopilotConfig
from sim_vehicle.configuration import SimConfig
from studies.closed_loop import HelixMission, fly_in_process
from studies.results import results_argument, run_with_results
from uuv_core.config import Section


def closed_loop(rounds: int, duration: float, scenario: str):
    autopilot, sim = AutopilotConfig.load(), SimConfig.load()
    mission = HelixMission.from_config(Section.load("study.toml").section("mission"), duration)
    trajectory = mission.waypoint_trajectory()
    steps = {c: [] for c in CONTROLLERS}
    walls = {c: [] for c in CONTROLLERS}
    for r in range(rounds):
        for name in CONTROLLERS:
            start = time.perf_counter()
            record = fly_in_process(name, scenario, autopilot, sim, trajectory, mission.helix, duration)
            walls[name].append(time.perf_counter() - start)
            steps[name].append(record.step_time_s)
            print(f"  round {r + 1}/{rounds} {name}: {walls[name][-1]:.2f} s", file=sys.stderr)
    return {c: np.concatenate(v) for c, v in steps.items()}, walls


def micro(number: int = 2000, repeat: int = 7):
    autopilot = AutopilotConfig.load()
    mission = HelixMission.from_config(Section.load("study.toml").section("mission"), 100.0)
    trajectory = mission.waypoint_trajectory()
    p = np.array([0.3, -8.0, 0.4, 0.05])
    v = np.array([0.8, 0.3, 0.4, 0.08])
    rows = {}
    ref = trajectory.sample(5.0)

    def best(stmt):
        return min(timeit.repeat(stmt, number=number, repeat=repeat)) / number * 1e6

    for name in ("bstt", "fbstt"):
        ctl = autopilot.build_controller(name)
        ctl.update(0.0, p, v, trajectory)
        v_c, v_c_dot, e = ctl.kinematic.command(p, v, ref)
        terms = ctl.dynamic.force(v, v_c, v_c_dot)
        rows[name] = {
            "whole step": best(lambda: ctl.update(5.0, p, v, trajectory)),
            "guidance sample": best(lambda: trajectory.sample(5.0)),
            "kinematic law (eq. 14)": best(lambda: ctl.kinematic.command(p, v, ref)),
            "error shaping (eq. 11-13)": best(lambda: ctl.kinematic.shaping.shape(e)),
            "sliding mode (eq. 17-24)": best(lambda: ctl.dynamic.force(v, v_c, v_c_dot)),
            "integrators + anti-windup": best(lambda: ctl.dynamic.advance(terms, False)),
            "allocation (eq. 8)": best(lambda: ctl.allocator.allocate(terms.tau)),
        }
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--scenario", default="constrained", choices=("constrained", "noise"))
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("controllers", "Controller step time, side by side (bench_controllers)", _run, args)


def _run(args) -> int:

    print(f"Closed loop: {args.rounds} rounds x {len(CONTROLLERS)} controllers, {args.duration:.0f} s helix, "
          f"scenario {args.scenario}", file=sys.stderr)
    steps, walls = closed_loop(args.rounds, args.duration, args.scenario)
    base = np.median(steps["bstt"])
    print("\n## Controller step time (closed loop, same run)\n")
    print("| controller | median (us) | p99 (us) | median / BSTT | 100 s run, median wall (s) | real-time factor |")
    print("|---|---|---|---|---|---|")
    for name in CONTROLLERS:
        t = steps[name] * 1e6
        wall = float(np.median(walls[name]))
        print(f"| {name.upper()} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} | "
              f"{np.median(steps[name]) / base:.2f} | {wall:.2f} | {args.duration / wall:.0f}x |")
    if "fbstt_robust" in steps and "mpc" in steps:
        ratio = np.median(steps["fbstt_robust"]) / np.median(steps["mpc"])
        print(f"\nfbstt_robust / MPC step (medians, same run): {ratio:.3f}")
    rows = micro()
    print("\n## One step on fixed inputs (best of 7 x 2000), us\n")
    print("| part | BSTT | FBSTT |")
    print("|---|---|---|")
    for part in rows["fbstt"]:
        print(f"| {part} | {rows['bstt'][part]:.2f} | {rows['fbstt'][part]:.2f} |")
    print(f"\nFBSTT / BSTT whole step: {rows['fbstt']['whole step'] / rows['bstt']['whole step']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
