#!/usr/bin/env python3
"""EKF step time against a baseline checkout, side by side in one run.

Each round runs one worker process per tree (this one and ``--baseline``,
each with its own interpreter: ``BASELINE/.venv/bin/python`` unless
``--baseline-python``), alternating which goes first, so that drift in the
shared machine's speed hits both alike.  A worker builds the EKF of its own
tree from its configs/estimator_example.toml and feeds it the same
recorded sequence: the full sensor suite (configs/sensors.toml, the paper's
noise) on the paper's helix for ``--duration`` s, the applied tau of the
helix, and a 50 m acoustic offset for 0.6 s and for 2 s (gating and a
reset).  Every 50 Hz step (``handle_all`` of the step's measurements, then
``predict``) is timed; a worker reports the median over its passes.

Prints, per prediction mode, the median per-step time of each tree over the
rounds and their ratio, and the largest difference between the two trees'
state and covariance over the whole sequence (the results must agree);
then this tree's dynamic filter with the water-current states (10 states)
against its 8-state one, in the same rounds.

Usage: python -m bench.bench_estimator --baseline PATH/TO/OTHER/CHECKOUT [--rounds 5]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from studies.results import results_argument, run_with_results

ROOT = Path(__file__).resolve().parent.parent

#: run as ``python -c WORKER MODE DURATION PASSES OUT.npz [current]`` with the tree
#: as cwd; uses only the API both trees have (``current``: this tree's current states)
WORKER = r'''
import json, sys, time
from dataclasses import replace
import numpy as np
from autopilot.estimator import EstimatorSettings, FalconEKF
from autopilot.reference import Helix
from sim_vehicle.sensors import SensorSuite
from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters

mode, duration, passes, out = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
changes = {"current_states": True} if sys.argv[5:] == ["current"] else {}
DT = 0.02
settings = replace(EstimatorSettings.from_config(Section.load("estimator_example.toml").section("estimator")),
                   prediction=mode, **changes)
model = Falcon(FalconParameters.load())
sensors = SensorSuite.from_config(Section.load("sensors.toml").section("sensors"), np.random.default_rng(3))
helix = Helix(duration=duration)
offset = np.array([50.0, 0.0])
steps = []
for k in range(int(round(duration / DT)) + 1):
    t = k * DT
    ref = helix.sample(t)
    fresh = sensors.sample(t, ref.p, ref.v, ref.v_dot)
    if 10.0 <= t < 10.6 or 15.0 <= t < 17.0:
        fresh = [m._replace(value=m.value + offset) if m.kind == "position" else m for m in fresh]
    steps.append((fresh, model.inverse_dynamics(ref.v, ref.v_dot)))
clock = time.perf_counter
medians = []
for _ in range(passes):
    ekf = FalconEKF(settings, model)
    xs, Ps, times = [], [], []
    for fresh, tau in steps:
        start = clock()
        ekf.handle_all(fresh)
        ekf.predict(DT, tau)
        times.append(clock() - start)
        xs.append(ekf.x)
        Ps.append(ekf.P)
    medians.append(float(np.median(times)))
np.savez(out, x=np.array(xs), P=np.array(Ps))
print(json.dumps({"median_s": float(np.median(medians)), "counters": ekf.counters}))
'''


def run_worker(python: str, tree: Path, mode: str, duration: float, passes: int, out: Path,
               current: bool = False) -> dict:
    proc = subprocess.run([python, "-c", WORKER, mode, str(duration), str(passes), str(out)]
                          + (["current"] if current else []), cwd=tree, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"worker in {tree} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _commit(tree: Path) -> str:
    """The tree's commit (with "+changes" when its work tree differs from it)."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True)
    if head.returncode != 0:
        return "an unknown commit"
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=tree,
                           capture_output=True, text=True).stdout.strip()
    return head.stdout.strip() + (" +changes" if dirty else "")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout to compare against")
    parser.add_argument("--baseline-python", help="its interpreter (default BASELINE/.venv/bin/python)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--passes", type=int, default=3, help="runs of the sequence per worker")
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--modes", nargs="+", default=["kinematic", "dynamic"])
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("estimator", "EKF step time against the baseline (bench_estimator)", _run, args)


def _run(args) -> int:
    base = args.baseline.resolve()
    sides = {"baseline": (args.baseline_python or str(base / ".venv" / "bin" / "python"), base),
             "this tree": (sys.executable, ROOT)}
    times = {mode: {side: [] for side in sides} for mode in args.modes}
    current = []
    diffs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for mode in args.modes:
                order = list(sides) if r % 2 == 0 else list(sides)[::-1]
                for side in order:
                    python, tree = sides[side]
                    out = Path(tmp) / f"{mode}-{side.replace(' ', '_')}.npz"
                    res = run_worker(python, tree, mode, args.duration, args.passes, out)
                    times[mode][side].append(res["median_s"])
                print(f"  round {r + 1}/{args.rounds} {mode}: "
                      + ", ".join(f"{s} {times[mode][s][-1] * 1e6:.1f} us" for s in sides), file=sys.stderr)
            if "dynamic" in args.modes:
                current.append(run_worker(sys.executable, ROOT, "dynamic", args.duration, args.passes,
                                          Path(tmp) / "current.npz", current=True)["median_s"])
        for mode in args.modes:
            a = np.load(Path(tmp) / f"{mode}-baseline.npz")
            b = np.load(Path(tmp) / f"{mode}-this_tree.npz")
            diffs[mode] = (float(np.max(np.abs(a["x"] - b["x"]))), float(np.max(np.abs(a["P"] - b["P"]))))
    steps = int(round(args.duration / 0.02)) + 1
    print(f"\nEKF step (handle_all + predict, full sensor suite, paper's helix with gating and a reset), "
          f"{steps} steps x {args.passes} passes per worker, {args.rounds} interleaved rounds; "
          f"baseline {base.name} at {_commit(base)}, this tree at {_commit(ROOT)}\n")
    print("| prediction | baseline median (us) | this tree median (us) | this / baseline | "
          "max abs x difference | max abs P difference |")
    print("|---|---|---|---|---|---|")
    for mode in args.modes:
        tb = float(np.median(times[mode]["baseline"])) * 1e6
        tn = float(np.median(times[mode]["this tree"])) * 1e6
        dx, dP = diffs[mode]
        print(f"| {mode} | {tb:.1f} | {tn:.1f} | {tn / tb:.2f} | {dx:.1e} | {dP:.1e} |")
    if current:
        tc = float(np.median(current)) * 1e6
        td = float(np.median(times["dynamic"]["this tree"])) * 1e6
        print(f"\nThis tree, dynamic prediction with current_states = true (10 states): median {tc:.1f} us "
              f"per step, {tc / td:.2f} x its 8-state dynamic filter.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
