#!/usr/bin/env python3
"""Recovery after a freewheel, swept over when and how long (in process).

The autopilot program's control step (studies.closed_loop.AutopilotLoop)
flies the paper's helix as a waypoint mission with the paper's noise; at
mission time AT the simulator freewheels for LENGTH seconds (zero thrust,
each step marked, as uuv-sim does when the autopilot's replies stop coming),
then lockstep resumes.  For each case: how the autopilot came back (at once,
or after realigning; autopilot/engagement.py), the peak demanded |T_bar|
from the freewheel on, the RMS 3-D error of the truth against the analytic
helix over the last 50 s of the mission, and how much longer the mission
took.  ~3 min for the default 24 cases on this machine.

Usage: python -m bench.bench_recovery [--at 10 20 30 45 70 90] [--length 0.1 0.72 2 4] [--seed 7]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from studies.closed_loop import DT, AutopilotLoop
from studies.results import results_argument, run_with_results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--at", type=float, nargs="+", default=[10, 20, 30, 45, 70, 90],
                        help="mission times of the freewheel (s)")
    parser.add_argument("--length", type=float, nargs="+", default=[0.1, 0.72, 2.0, 4.0],
                        help="freewheel lengths (s of simulation time)")
    parser.add_argument("--seed", type=int, default=7, help="sensor noise seed")
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("recovery", "Recovery after freewheels along the helix (bench_recovery)", _run, args)


def _run(args) -> int:
    print("| at (s) | freewheel (s) | came back | peak demanded \\|T_bar\\| after | RMS last 50 s (m) | mission longer by (s) |")
    print("|---|---|---|---|---|---|")
    worst_peak = worst_rms = 0.0
    start = time.perf_counter()
    for at in args.at:
        for length in args.length:
            loop = AutopilotLoop(noise=True, seed=args.seed)
            _, k0 = loop.freewheel_during_helix(at, max(1, round(length / DT)))
            loop.until_mission_complete(400.0)
            peak, rms = loop.peak_demand(k0), loop.tracking()
            realigned = [t for t in loop.texts if t.startswith("realigned in")]
            how = f"realigned ({realigned[0].split()[2]} s)" if realigned else "at once"
            longer = loop.k * DT - loop.core.navigator.mission.trajectory.duration - 25 * DT
            worst_peak, worst_rms = max(worst_peak, peak), max(worst_rms, rms)
            print(f"| {at:g} | {length:g} | {how} | {peak:.3f} | {rms:.4f} | {longer:.1f} |", flush=True)
    print(f"\nworst: peak {worst_peak:.3f}, RMS {worst_rms:.4f} m; {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
