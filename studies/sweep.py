"""uuv-sweep: many in-process missions -- parameter grids and Monte-Carlo
draws over any autopilot or simulator config key -- on Dask.

Each run flies the helix through the same closed loop as uuv-study
(:func:`studies.closed_loop.fly_in_process`: sensors, EKF, controller,
saturation, physics), with the spec's values applied as config overrides
(studies/sweep_spec.py describes the spec; studies/sweep_run.py flies one
run and reduces it to the table's figures of merit).  It writes to ``DIR``:

- ``runs.jsonl``: one line per finished run, appended as each finishes (the
  sweep resumes from it: a run whose input hash is there is not flown again);
- ``runs.csv``, ``runs.parquet``: the table, one row per run in plan order;
- ``report.md``: success rates per controller and case, percentiles;
- ``tracking_3d.png`` (with ``keep_trajectories``), ``distributions.png``,
  ``success_heatmap.png`` (with two swept keys).

The engine is Dask distributed: by default a local cluster of one
single-threaded worker process per core on loopback; ``--scheduler`` runs
the same sweep on an existing cluster (TLS with ``--tls-*``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from uuv_core.config import ConfigError

from .sweep_run import fly_run
from .sweep_spec import Run, SweepSpec, load_spec

# -- results on disk -------------------------------------------------------

class ResultStore:
    """``DIR/runs.jsonl``: one JSON line per finished run, flushed to disk as
    it comes, so a killed sweep loses at most the runs in flight.  A torn
    last line (killed mid-write) is ignored and that run flown again."""

    def __init__(self, path: Path):
        self.path = path

    def load(self) -> dict[str, dict[str, Any]]:
        results: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return results
        with open(self.path, encoding="utf-8") as handle:
            for line in handle:
                try:
                    result = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(result, dict) and "id" in result:
                    results[result["id"]] = result
        return results

    def append(self, result: dict[str, Any]) -> None:
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(result, allow_nan=True) + "\n")
            handle.flush()
            os.fsync(handle.fileno())


# -- the Dask engine -------------------------------------------------------

def security_from(ca_file: str | None, cert: str | None, key: str | None):
    """Dask's TLS settings from the three files, or None without them."""
    given = [x for x in (ca_file, cert, key) if x]
    if not given:
        return None
    if len(given) != 3:
        raise ConfigError("TLS needs all of --tls-ca-file, --tls-cert and --tls-key")
    for name in (ca_file, cert, key):
        if not Path(name).is_file():
            raise ConfigError(f"TLS file not found: {name}")
    from distributed.security import Security

    return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key,
                    tls_scheduler_cert=cert, tls_scheduler_key=key, tls_worker_cert=cert, tls_worker_key=key,
                    require_encryption=True)


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None, security=None) -> Iterator[Any]:
    """A Dask client: on ``scheduler``'s cluster, or on a local cluster of
    ``workers`` single-threaded worker processes (default one per core)
    bound to loopback: the dashboard off, the scheduler's HTTP health
    routes on a free loopback port."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, security=security) as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    extra = {"security": security, "protocol": "tls"} if security is not None else {}
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None,
                      scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"}, **extra) as cluster, Client(cluster, security=security) as client:
        yield client


def execute(client, runs: list[Run], on_result: Callable[[dict[str, Any]], None]) -> None:
    """Submit every run; hand each result to ``on_result`` as it finishes.
    A run on a worker that dies is rescheduled by Dask on another worker.
    The MPC's runs (the longest) are given priority, so they start first."""
    from distributed import as_completed

    futures = [client.submit(fly_run, run.to_dict(), key=f"uuv-run-{run.run_id}",
                             priority=1 if run.controller == "mpc" else 0) for run in runs]
    for future in as_completed(futures):
        on_result(future.result())
        future.release()


# -- the sweep -------------------------------------------------------------

def run_sweep(spec: SweepSpec, out: Path, client_factory: Callable[[], Any] | None = None, progress: bool = True,
              figures: bool = True, results_file: Path | None = None) -> dict[str, Any]:
    """Fly the runs of ``spec`` not already in ``out``, then write the table,
    report and figures from all of them.  Returns counts and the table."""
    from tqdm import tqdm

    from .sweep_report import results_table, update_results_file, write_figures, write_report

    out.mkdir(parents=True, exist_ok=True)
    runs = spec.plan()
    store = ResultStore(out / "runs.jsonl")
    results = store.load()
    todo: dict[str, Run] = {}
    for run in runs:
        if run.run_id not in results:
            todo.setdefault(run.run_id, run)
    if todo:
        bar = tqdm(total=len(todo), desc=spec.name, unit="run", disable=not progress or not sys.stderr.isatty(),
                   dynamic_ncols=True)

        def finished(result: dict[str, Any]) -> None:
            store.append(result)
            results[result["id"]] = result
            bar.update(1)

        with (client_factory or dask_client)() as client:
            execute(client, list(todo.values()), finished)
        bar.close()
    table = results_table(spec, runs, results)
    table.to_csv(out / "runs.csv", index=False)
    table.to_parquet(out / "runs.parquet", index=False)
    report = write_report(spec, table, runs, results, out / "report.md")
    if figures:
        write_figures(spec, table, runs, results, out)
    if results_file is not None:
        update_results_file(results_file, spec.name, report)
    return {"runs": len(runs), "flown": len(todo), "reused": len(runs) - len(todo), "table": table}


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="uuv-sweep", description=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", help="the sweep spec (a path, or a name in configs/sweeps/)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (resumed if it holds runs.jsonl)")
    parser.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:PORT or tls://HOST:PORT")
    parser.add_argument("--tls-ca-file", help="CA certificate for TLS to the cluster")
    parser.add_argument("--tls-cert", help="this client's (and a local cluster's) certificate")
    parser.add_argument("--tls-key", help="the certificate's private key")
    parser.add_argument("--results", type=Path,
                        help="also write report.md's tables into FILE between <!-- uuv-sweep:NAME --> markers")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if args.workers is not None and args.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {args.workers}")
        if args.workers is not None and args.scheduler:
            raise ConfigError("--workers is for the local cluster; an existing cluster (--scheduler) has its own")
        spec = load_spec(args.spec)
        security = security_from(args.tls_ca_file, args.tls_cert, args.tls_key)
        done = run_sweep(spec, args.out,
                         lambda: dask_client(args.workers, args.scheduler, security),
                         progress=not args.quiet, figures=not args.no_figures, results_file=args.results)
    except ConfigError as exc:
        print(f"uuv-sweep: {exc}", file=sys.stderr)
        return 2
    table = done["table"]
    print(f"{spec.name}: {done['runs']} runs ({done['flown']} flown, {done['reused']} already in {args.out}); "
          f"{int(table['completed'].sum())} completed")
    print(f"wrote {args.out}/runs.csv, runs.parquet, report.md" + ("" if args.no_figures else " and figures"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
