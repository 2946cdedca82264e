#!/usr/bin/env python3
"""The in-process closed loop against a baseline checkout, side by side in one run.

Each measurement is a fresh interpreter of one checkout (its own ``.venv``
and code) that imports the study's modules and flies the paper's 100 s helix
with FBSTT in the ``noise`` scenario (sensors, EKF, controller, physics,
recording: :func:`studies.closed_loop.fly_in_process`).  Rounds alternate
the two checkouts (ABBA) so that drift in the shared machine's speed hits
both alike; the figures are medians over the rounds.  Prints

1. one run: import time, the first run's wall time, and the same loop taken
   apart by stage (sensors, EKF update, controller, physics, EKF predict,
   recording), per step;
2. a sweep: ``--sweep-runs`` consecutive runs (seeds 0, 1, ...) in one
   process, wall time from interpreter start to exit (imports and any
   warm-up included);
3. the ratios baseline / this checkout.

Usage: python -m bench.bench_inprocess --baseline /path/to/other/checkout
       [--rounds 3] [--sweep-runs 20] [--sweep-rounds 2] [--results docs/results.md]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from statistics import median

from studies.results import results_argument, run_with_results

HERE = Path(__file__).resolve().parents[1]

#: Run in the measured interpreter: only interfaces both checkouts have.
_WORKER = r'''
import json, sys, time
t0 = time.perf_counter()
from autopilot.configuration import AutopilotConfig
from sim_vehicle.configuration import SimConfig
from studies.closed_loop import HelixMission, fly_in_process
from uuv_core.config import Section
from uuv_core.thrusters import saturate
t_import = time.perf_counter() - t0
mode, runs, duration = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
autopilot, sim = AutopilotConfig.load(), SimConfig.load()
mission = HelixMission.from_config(Section.load("study.toml").section("mission"), duration)
trajectory = mission.waypoint_trajectory()
out = {"import_s": t_import}
if mode == "sweep":
    for seed in range(runs):
        fly_in_process("fbstt", "noise", autopilot, sim, mission.waypoint_trajectory(), mission.helix,
                       duration, seed=seed)
else:
    start, cpu = time.perf_counter(), time.process_time()
    fly_in_process("fbstt", "noise", autopilot, sim, trajectory, mission.helix, duration)
    out["run_s"] = time.perf_counter() - start
    out["run_cpu_s"] = time.process_time() - cpu
    # the same loop, stage by stage (fly_in_process's order; recording is
    # what fly_in_process adds around it, so it is left out here)
    clock = time.perf_counter
    vehicle, sensors = sim.build_vehicle(), sim.build_sensors(noise=True)
    model = autopilot.model()
    controller, ekf = autopilot.build_controller("fbstt", model), autopilot.build_estimator(model)
    stages = dict.fromkeys(("sensors", "EKF update", "controller", "physics", "EKF predict"), 0.0)
    dt = autopilot.dt
    steps = int(round(duration / dt))
    for k in range(steps):
        t = k * dt
        a = clock(); fresh = sensors.sample(t, vehicle.p, vehicle.v, vehicle.v_dot)
        b = clock(); ekf.handle_all(fresh)
        c = clock(); o = controller.update(t, ekf.p, ekf.v, trajectory)
        d = clock(); applied = saturate(o.T_bar); vehicle.step(applied, dt)
        e = clock(); ekf.predict(dt, model.thrusters.forces(applied))
        f = clock()
        for name, x in zip(stages, (b - a, c - b, d - c, e - d, f - e)):
            stages[name] += x
    out["stages_us"] = {k: v / steps * 1e6 for k, v in stages.items()}
    out["steps"] = steps
print(json.dumps(out))
'''


def interpreter(checkout: Path) -> Path:
    python = checkout / ".venv" / "bin" / "python"
    if not python.exists():
        raise SystemExit(f"bench_inprocess: no interpreter at {python}")
    return python


def measure(checkout: Path, mode: str, runs: int, duration: float) -> dict:
    """One fresh process of ``checkout``: its JSON report plus ``wall_s``, the
    wall time from launch to exit, and ``cpu_s``, the process's CPU time
    (user + system; less disturbed than wall time by a busy machine)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([str(interpreter(checkout)), "-c", _WORKER, mode, str(runs), str(duration)],
                          cwd=checkout, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"bench_inprocess: {checkout} failed:\n{done.stderr}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    report["wall_s"] = wall
    report["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return report


def abba(rounds: int):
    """The order of the two checkouts per round: A B, B A, A B, ..."""
    for r in range(rounds):
        yield ("baseline", "this") if r % 2 == 0 else ("this", "baseline")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, required=True, help="the other checkout (with its .venv)")
    parser.add_argument("--rounds", type=int, default=3, help="single-run rounds (default 3)")
    parser.add_argument("--sweep-runs", type=int, default=20, help="runs per sweep process (default 20)")
    parser.add_argument("--sweep-rounds", type=int, default=2, help="sweep rounds (default 2; 0: none)")
    parser.add_argument("--duration", type=float, default=100.0, help="mission length, s (default 100)")
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("inprocess", "In-process closed loop against a baseline checkout (bench_inprocess)",
                            _run, args)


def _baseline_commit(checkout: Path) -> str:
    done = subprocess.run(["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True)
    return done.stdout.strip() or "?"


def _run(args) -> int:
    checkouts = {"baseline": args.baseline.resolve(), "this": HERE}
    single = {k: [] for k in checkouts}
    for r, order in enumerate(abba(args.rounds)):
        for who in order:
            single[who].append(measure(checkouts[who], "single", 1, args.duration))
            print(f"  round {r + 1}/{args.rounds} {who}: run {single[who][-1]['run_s']:.2f} s",
                  file=sys.stderr)
    sweep = {k: [] for k in checkouts}
    for r, order in enumerate(abba(args.sweep_rounds)):
        for who in order:
            sweep[who].append(measure(checkouts[who], "sweep", args.sweep_runs, args.duration))
            print(f"  sweep {r + 1}/{args.sweep_rounds} {who}: {sweep[who][-1]['wall_s']:.1f} s", file=sys.stderr)

    def med(who, key):
        return median(m[key] for m in single[who])

    base, this = "baseline", "this"
    print(f"Baseline: {_baseline_commit(checkouts[base])}; this checkout: {_baseline_commit(HERE)}. "
          f"FBSTT, scenario noise, {args.duration:g} s helix; medians of {args.rounds} rounds (ABBA).\n")
    print("| | baseline | this | baseline / this |")
    print("|---|---|---|---|")
    for key, label in (("import_s", "imports (s)"), ("run_s", f"one {args.duration:g} s run (s)"),
                       ("run_cpu_s", f"one {args.duration:g} s run, CPU (s)"),
                       ("wall_s", "process: start, imports, run, exit (s)"),
                       ("cpu_s", "process, CPU (s)")):
        b, t = med(base, key), med(this, key)
        print(f"| {label} | {b:.3f} | {t:.3f} | {b / t:.2f} |")
    print(f"| real-time factor of one run | {args.duration / med(base, 'run_s'):.0f}x | "
          f"{args.duration / med(this, 'run_s'):.0f}x | |")
    print("\nPer step by stage (us, median over rounds):\n")
    print("| stage | baseline | this | baseline / this | share of this |")
    print("|---|---|---|---|---|")
    stages = list(single[this][0]["stages_us"])
    st = {who: {s: median(m["stages_us"][s] for m in single[who]) for s in stages} for who in checkouts}
    total_this = sum(st[this].values())
    for s in stages:
        print(f"| {s} | {st[base][s]:.1f} | {st[this][s]:.1f} | {st[base][s] / st[this][s]:.2f} | "
              f"{100 * st[this][s] / total_this:.0f} % |")
    tb = sum(st[base].values())
    print(f"| all stages | {tb:.1f} | {total_this:.1f} | {tb / total_this:.2f} | 100 % |")
    if args.sweep_rounds:
        print(f"\nSweep: {args.sweep_runs} runs of {args.duration:g} s in one process (seeds 0-{args.sweep_runs - 1}), "
              f"interpreter start to exit, median of {args.sweep_rounds}:\n")
        print("| | baseline | this | baseline / this |")
        print("|---|---|---|---|")
        for key, label in (("wall_s", "wall"), ("cpu_s", "CPU")):
            b = median(m[key] for m in sweep[base])
            t = median(m[key] for m in sweep[this])
            print(f"| {label} (s) | {b:.1f} | {t:.1f} | {b / t:.2f} |")
            print(f"| {label} per run (s) | {b / args.sweep_runs:.3f} | {t / args.sweep_runs:.3f} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
