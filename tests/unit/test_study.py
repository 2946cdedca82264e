"""uuv-study end to end: the paper's experiments, run as a user runs them.

One run of the installed console script (module fixture) writes the summary,
tables and figures; each test asserts one of the issue's claims on the
numbers it wrote.
"""
import json
import shutil
import subprocess
import sys

import pytest

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    exe = shutil.which("uuv-study")
    cmd = [exe] if exe else [sys.executable, "-m", "studies.study"]
    done = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    runs = {(r["controller"], r["scenario"]): r for r in summary["runs"]}
    return out, summary, runs, done


def test_every_controller_and_scenario_ran(study):
    _, summary, runs, done = study
    assert set(runs) == {(c, s) for c in ("bstt", "fbstt", "mpc") for s in ("constrained", "noise")}
    for run in summary["runs"]:
        for key in ("max_vc", "max_thrust_demand", "saturated_fraction", "final_error",
                    "rms_error_last_50s", "step_time_us_median"):
            assert key in run
        assert set(run["max_vc"]) == {"u", "v", "w", "r"}
        assert set(run["max_thrust_demand"]) == {"T1", "T2", "T3", "T4", "T5"}
        assert run["steps"] == 5001 and run["duration_s"] == pytest.approx(100.0)
    assert summary["config"]["autopilot"]["kinematic"] == {"k": 2.5, "k_z": 1.0, "k_psi": 1.0}
    assert "%" not in done.stderr  # tqdm stays quiet when stderr is not a terminal


def test_fbstt_constrained_stays_within_the_thrust_limit_and_converges(study):
    run = study[2][("fbstt", "constrained")]
    assert run["peak_abs_thrust_demand"] <= 1.0
    assert run["saturated_fraction"] == 0.0
    for axis in ("x", "y", "z"):
        assert abs(run["final_error"][axis]) < 0.05
    assert abs(run["final_error"]["psi"]) < 0.01


def test_bstt_with_the_same_gains_demands_far_beyond_the_limit(study):
    run = study[2][("bstt", "constrained")]
    assert run["peak_abs_thrust_demand"] > 10.0  # the paper: tens of times the limit
    assert run["saturated_fraction"] > 0.5
    assert abs(run["max_vc"]["v"]) > 10.0  # Table I: the speed jump of raw backstepping
    # and it does not track as FBSTT does
    assert run["rms_error_last_50s"] > 10 * study[2][("fbstt", "constrained")]["rms_error_last_50s"]


@pytest.mark.parametrize("scenario", ["constrained", "noise"])
def test_mpc_never_exceeds_the_limit_and_tracks(study, scenario):
    run = study[2][("mpc", scenario)]
    assert run["peak_abs_thrust_demand"] <= 1.0 + 1e-9
    assert run["rms_error_last_50s"] < 0.1


def test_fbstt_with_noise_stays_within_the_limit_and_the_ekf_beats_the_sensors(study):
    run = study[2][("fbstt", "noise")]
    assert run["peak_abs_thrust_demand"] <= 1.0
    assert run["rms_error_last_50s"] < 0.15
    est = run["estimation"]
    assert est["estimate_rms_position_m"] < est["measurement_rms_position_m"]
    assert est["estimate_rms_heading_rad"] < est["measurement_rms_heading_rad"]
    # the paper's noise: uniform +-0.1 on x, y, z -> 3-D RMS 0.1 m
    assert est["measurement_rms_position_m"] == pytest.approx(0.1, rel=0.1)


def test_tables_put_ours_beside_the_papers(study):
    tables = (study[0] / "tables.md").read_text()
    for title in ("Table I.", "Table II.", "Table III."):
        assert title in tables
    assert "0.9323" in tables and "-52.8408" in tables and "0.9655" in tables  # paper's values
    fbstt = study[2][("fbstt", "constrained")]["max_thrust_demand"]["T1"]
    assert f"{fbstt:.4f}" in tables


def test_figures_are_written(study):
    for name in ("fig6_constrained.png", "fig7_noise.png", "fig8_running_time.png"):
        data = (study[0] / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000


def test_bad_config_is_a_clear_error(tmp_path):
    bad = tmp_path / "study.toml"
    bad.write_text('autopilot = "autopilot.toml"\nsim = "sim.toml"\ncontrollers = ["pid"]\n'
                   'scenarios = ["noise"]\nduration = 100.0\n')
    done = subprocess.run([sys.executable, "-m", "studies.study", "--config", str(bad), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "controllers: items must be among fbstt, bstt, mpc, fbstt_robust, got 'pid'" in done.stderr


def test_fbstt_robust_joins_the_tables_and_figures(tmp_path):
    """uuv-study --controllers fbstt_robust: its rows in the tables, its bar in Fig. 8."""
    done = subprocess.run([sys.executable, "-m", "studies.study", "--out", str(tmp_path), "--controllers",
                           "fbstt", "fbstt_robust", "--scenarios", "constrained", "--duration", "20"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    tables = (tmp_path / "tables.md").read_text()
    assert "| FBSTT robust (ours) |" in tables and "| FBSTT (ours) |" in tables
    runs = {r["controller"]: r for r in json.loads((tmp_path / "summary.json").read_text())["runs"]}
    assert runs["fbstt_robust"]["saturated_fraction"] == 0.0
    assert (tmp_path / "fig8_running_time.png").read_bytes().startswith(PNG_MAGIC)
