"""uuv-sweep's engine: runs per second on a local Dask cluster of 1 and 2
workers (their ratio), Dask's overhead per run against the same runs flown
bare in this process, and the wall time of a 1000-run FBSTT sweep projected
from the 2-worker rate.

    python -m bench.bench_sweep [--runs N] [--duration S]

Each run is the 100 s FBSTT helix with the paper's noise (a seed apiece),
as the robustness sweep flies it.  Cluster start-up is timed apart from
the runs.
"""
from __future__ import annotations

import argparse
import time

from studies.sweep import dask_client, execute
from studies.sweep_run import fly_run
from studies.results import results_argument, run_with_results
from studies.sweep_spec import parse_spec


def plan(runs: int, duration: float):
    spec = parse_spec({"name": "bench", "controllers": ["fbstt"], "duration": duration, "seeds": runs}, "bench")
    return spec.plan()


def bare(runs) -> float:
    """Seconds to fly ``runs`` one after another in this process."""
    start = time.perf_counter()
    for run in runs:
        fly_run(run.to_dict())
    return time.perf_counter() - start


def on_dask(runs, workers: int) -> tuple[float, float]:
    """(cluster start-up s, seconds to fly ``runs``) on a local cluster of ``workers``."""
    start = time.perf_counter()
    with dask_client(workers=workers) as client:
        client.wait_for_workers(workers)
        client.submit(sum, [1]).result()  # the first task warms the workers' imports
        ready = time.perf_counter()
        results = []
        execute(client, runs, results.append)
        done = time.perf_counter()
    if len(results) != len(runs) or not all(r["metrics"]["completed"] for r in results):
        raise RuntimeError("a run did not complete")
    return ready - start, done - ready


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=12, help="runs per measurement (default 12)")
    parser.add_argument("--duration", type=float, default=100.0, help="mission length, s (default 100)")
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("sweep", "Sweeps on Dask: runs per second and overhead (bench_sweep)", _run, args)


def _run(args) -> int:
    runs = plan(args.runs, args.duration)
    fly_run(runs[0].to_dict())  # warm this process's imports and caches
    t_bare = bare(runs)
    start1, t1 = on_dask(runs, 1)
    start2, t2 = on_dask(runs, 2)
    n = len(runs)
    per_bare, per_1 = t_bare / n, t1 / n
    print(f"{n} FBSTT runs of {args.duration:g} s")
    print("| engine | wall (s) | runs/s | s per run |")
    print("|---|---|---|---|")
    print(f"| bare, in process | {t_bare:.2f} | {n / t_bare:.3f} | {per_bare:.3f} |")
    print(f"| Dask, 1 worker | {t1:.2f} | {n / t1:.3f} | {per_1:.3f} |")
    print(f"| Dask, 2 workers | {t2:.2f} | {n / t2:.3f} | {t2 / n:.3f} |")
    print(f"2 workers / 1 worker: {t1 / t2:.2f}x runs per second")
    print(f"Dask's overhead per run (1 worker against bare): {per_1 - per_bare:+.3f} s, "
          f"{100 * (per_1 - per_bare) / per_bare:+.1f} %")
    print(f"cluster start-up: {start1:.1f} s (1 worker), {start2:.1f} s (2 workers)")
    print(f"1000-run FBSTT sweep on 2 workers, projected from this rate: {start2 + 1000 * t2 / n:.0f} s "
          f"({(start2 + 1000 * t2 / n) / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
