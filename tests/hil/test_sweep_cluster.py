"""uuv-sweep on an existing Dask cluster: real ``dask scheduler`` and ``dask
worker`` processes over loopback, the sweep run by the console script with
``--scheduler``.

The cluster's table is the local cluster's, and a worker SIGKILLed while it
flies a run loses no run: Dask gives the run to the other worker.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
from distributed import Client

from studies.sweep import dask_client, run_sweep
from studies.sweep_spec import load_spec

pytestmark = pytest.mark.hil

SPEC = """
name = "cluster"
seed = 11
duration = 15.0
controllers = ["fbstt", "bstt"]
seeds = 2
[grid]
"autopilot.kinematic.k" = [1.0, 2.5, 4.0]
[draws]
count = 1
[draws."autopilot.model.inertia_scale"]
distribution = "normal"
mean = 1.0
std = 0.1
low = 0.8
high = 1.2
"""
RUNS = 2 * 3 * 2


def _wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _sweep_command():
    exe = shutil.which("uuv-sweep", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "studies.sweep"]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two single-threaded workers (no nanny: a SIGKILL is a dead worker)."""
    root = tmp_path_factory.mktemp("cluster")
    scheduler_file = root / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for(scheduler_file.exists, 60, "the scheduler file")
        _wait_for(lambda: "address" in scheduler_file.read_text(), 10, "the scheduler address")
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = {}
        for name in ("w1", "w2"):
            workers[name] = subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(scheduler_file),
                 "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1", "--no-dashboard", "--name", name],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(workers[name])
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            yield address, workers, root
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.fixture(scope="module")
def local_table(cluster):
    _, _, root = cluster
    (root / "cluster.toml").write_text(SPEC)
    spec = load_spec(root / "cluster.toml")
    return run_sweep(spec, root / "local", lambda: dask_client(workers=2), progress=False, figures=False)["table"]


def test_the_cluster_gives_the_local_table(cluster, local_table):
    address, _, root = cluster
    done = subprocess.run(_sweep_command() + [str(root / "cluster.toml"), "--out", str(root / "remote"),
                                              "--scheduler", address, "--no-figures", "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{RUNS} runs ({RUNS} flown" in done.stdout
    remote = pd.read_parquet(root / "remote" / "runs.parquet")
    assert len(remote) == RUNS
    pd.testing.assert_frame_equal(remote, local_table)


def test_a_worker_killed_mid_sweep_loses_no_run(cluster, local_table):
    address, workers, root = cluster
    out = root / "killed"
    sweep = subprocess.Popen(_sweep_command() + [str(root / "cluster.toml"), "--out", str(out),
                                                 "--scheduler", address, "--no-figures", "--quiet"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with Client(address, timeout=30) as client:
            victim = next(w for w, info in client.scheduler_info()["workers"].items() if info["name"] == "w1")

            def victim_busy():
                done = (out / "runs.jsonl").read_text().count("\n") if (out / "runs.jsonl").exists() else 0
                return done >= 1 and client.processing(workers=[victim]).get(victim)

            _wait_for(victim_busy, 120, "w1 to fly a run after the first result")
            in_flight = client.processing(workers=[victim])[victim]
            workers["w1"].send_signal(signal.SIGKILL)
            workers["w1"].wait(timeout=10)
            finished = (out / "runs.jsonl").read_text().count("\n")
        assert in_flight and finished < RUNS  # killed while it flew a run, with runs left to fly
        stdout, stderr = sweep.communicate(timeout=300)
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert sweep.returncode == 0, stderr
    table = pd.read_parquet(out / "runs.parquet")
    assert len(table) == RUNS and table["completed"].all()
    pd.testing.assert_frame_equal(table, local_table)
    ids = [json.loads(line)["id"] for line in (out / "runs.jsonl").read_text().splitlines()]
    assert len(ids) == len(set(ids)) == RUNS


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make a certificate")
def test_a_tls_cluster_runs_the_sweep_with_the_users_certificates(tmp_path):
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "1", "-subj", "/CN=localhost", "-addext",
                    "subjectAltName=IP:127.0.0.1,DNS:localhost"], check=True, capture_output=True)
    tls = ["--tls-ca-file", str(cert), "--tls-cert", str(cert), "--tls-key", str(key)]
    scheduler_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--protocol", "tls",
                               "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(scheduler_file)] + tls,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for(lambda: scheduler_file.exists() and "address" in scheduler_file.read_text(), 60,
                  "the scheduler address")
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads",
                                       "1", "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"] + tls,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        (tmp_path / "tiny.toml").write_text('name = "tiny"\nduration = 5.0\ncontrollers = ["fbstt"]\nseeds = 2\n')
        done = subprocess.run(_sweep_command() + [str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "out"),
                                                  "--scheduler", address, "--no-figures", "--quiet"] + tls,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        table = pd.read_csv(tmp_path / "out" / "runs.csv")
        assert len(table) == 2 and table["completed"].all()
    finally:
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
