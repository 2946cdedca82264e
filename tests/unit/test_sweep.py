"""uuv-sweep on a local Dask cluster: the spec's validation, the table, resuming,
and the same table on any number of workers.

Short missions (10 s) and a handful of runs; every run flies the real
closed loop (studies.closed_loop.fly_in_process) on real worker processes.
"""
import json

import pandas as pd
import pytest

from studies.sweep import dask_client, run_sweep
from studies.sweep_run import METRICS
from studies.sweep_report import update_results_file
from studies.sweep_spec import SpecError, load_spec, parse_spec

SMALL = """
name = "small"
seed = 3
duration = 10.0
controllers = ["fbstt", "bstt"]
seeds = 2
[grid]
"autopilot.kinematic.k" = [1.0, 2.5]
[draws]
count = 1
[draws."sim.current.speed"]
distribution = "uniform"
low = 0.0
high = 0.2
[draws."sim.true_vehicle.thruster_efficiency"]
distribution = "uniform"
low = 0.8
high = 1.0
broadcast = 5
"""


def spec_file(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def local_one(tmp_path_factory):
    """The small sweep on one local worker."""
    out = tmp_path_factory.mktemp("one")
    spec = load_spec(spec_file(out, SMALL))
    return spec, out, run_sweep(spec, out / "sweep", lambda: dask_client(workers=1), progress=False)


def base(**extra):
    data = {"controllers": ["fbstt"], "duration": 10.0}
    data.update(extra)
    return data


@pytest.mark.parametrize("data, message", [
    (base(colour="red"), "colour: unknown key"),
    ({"duration": 10.0}, "controllers: missing"),
    (base(controllers=["pid"]), "controllers: items must be among"),
    (base(duration=-1.0), "duration: must be > 0"),
    (base(scenario="storm"), "scenario: must be one of"),
    (base(grid={"kinematic.k": [1.0]}), "grid.kinematic.k: must start with one of autopilot., sim."),
    (base(grid={"autopilot.kinematic.kk": [1.0]}), "'autopilot.kinematic.kk' is not a key of autopilot.toml"),
    (base(grid={"autopilot.kinematic": [1.0]}), "is a table; sweep one of its keys"),
    (base(grid={"autopilot.kinematic.k": []}), "grid.autopilot.kinematic.k: must be a non-empty list"),
    (base(grid={"autopilot.model.inertia_scale": [1.0, -0.5]}), "model.inertia_scale: must be > 0.0, got -0.5"),
    (base(grid={"sim.current.speed": ["fast"]}), "current.speed: must be a number"),
    (base(draws={"count": 2, "sim.current.speed": {"distribution": "gamma"}}),
     "draws.sim.current.speed.distribution: must be one of uniform, normal, choice"),
    (base(draws={"count": 2, "sim.current.speed": {"distribution": "uniform", "low": 0.2, "high": 0.1}}),
     "draws.sim.current.speed.high: must be > low"),
    (base(draws={"count": 2, "sim.current.speed": {"distribution": "normal", "mean": 0.1}}),
     "draws.sim.current.speed.std: missing"),
    (base(draws={"sim.current.speed": {"distribution": "uniform", "low": 0.0, "high": 0.1}}), "draws.count: missing"),
    (base(controllers=["fbstt", "mpc"],
          draws={"count": {"fbstt": 3}, "sim.current.speed": {"distribution": "uniform", "low": 0.0, "high": 0.1}}),
     "draws.count: gives no count for controller 'mpc'"),
    (base(draws={"count": 2, "sim.true_vehicle.thruster_efficiency": {"distribution": "uniform", "low": 0.8,
                                                                     "high": 1.0}}),
     "is a list of 5; give broadcast = 5"),
    (base(draws={"count": 2, "sim.current.speed": {"distribution": "uniform", "low": -0.5, "high": 0.1}}),
     "current.speed: must be >= speed_min = 0, got -0.5"),
    (base(grid={"sim.current.speed": [0.1]}, overrides={"sim.current.speed": 0.2}), "is also set in"),
    (base(grid={"sim.current.speed": [0.1]}, report={"heatmap": ["sim.current.speed", "sim.current.direction"]}),
     "report.heatmap: 'sim.current.direction' is not swept"),
])
def test_spec_errors_name_the_key(data, message):
    with pytest.raises(SpecError) as caught:
        parse_spec(data, "bad.toml")
    assert "bad.toml" in str(caught.value)
    assert message in str(caught.value)


def test_shipped_specs_load_with_the_runs_they_promise():
    fig5 = load_spec("fig5_design_parameters.toml")
    assert fig5.controllers == ["fbstt"] and len(fig5.cases) >= 3 and fig5.keep_trajectories
    assert {"autopilot.kinematic.k", "autopilot.kinematic.k_z", "autopilot.kinematic.k_psi"} <= set(fig5.swept_keys)
    robust = load_spec("robustness.toml")
    runs = robust.plan()
    count = {c: sum(r.controller == c for r in runs) for c in robust.controllers}
    assert count["fbstt"] >= 100 and count["bstt"] >= 100 and count["mpc"] >= 20
    speeds = [r.values["sim.current.speed"] for r in runs]
    assert 0.0 <= min(speeds) and max(speeds) <= 0.2
    assert {r.values["sim.current.direction"] for r in runs} == {45.0 * i for i in range(8)}
    inertia = [r.values["autopilot.model.inertia_scale"] for r in runs]
    assert 0.8 <= min(inertia) < 0.85 and 1.15 < max(inertia) <= 1.2
    # common random numbers: the MPC's draws are the FBSTT's first ones
    fb = [r.values for r in runs if r.controller == "fbstt"][:20]
    assert [r.values for r in runs if r.controller == "mpc"] == fb
    unstated = load_spec("unstated_parameters.toml")
    assert {"autopilot.sliding_mode.lambda", "autopilot.sliding_mode.r", "autopilot.sliding_mode.Gamma",
            "autopilot.fuzzy.v_m"} <= set(unstated.swept_keys)


def test_table_has_one_row_per_run_and_the_promised_columns(local_one):
    spec, out, done = local_one
    table = pd.read_csv(out / "sweep" / "runs.csv")
    assert list(table.columns) == (["controller", "seed", "autopilot.kinematic.k", "sim.current.speed",
                                    "sim.true_vehicle.thruster_efficiency"] + list(METRICS))
    assert len(table) == 2 * 2 * 1 * 2 == done["runs"] == done["flown"]
    parquet = pd.read_parquet(out / "sweep" / "runs.parquet")
    pd.testing.assert_frame_equal(parquet, done["table"])
    assert table["completed"].all()
    # the seeds are shared by every controller and grid point (common random numbers)
    assert len(set(table["seed"])) == 2
    bstt, fbstt = table[table.controller == "bstt"], table[table.controller == "fbstt"]
    assert (bstt["saturated_fraction"] > 0.5).all()  # BSTT's demand is far over the limit
    assert (fbstt[fbstt["autopilot.kinematic.k"] == 1.0]["peak_demand"] < 1.0).all()
    report = (out / "sweep" / "report.md").read_text()
    assert "| FBSTT | k = 1 | 2 |" in report and "| BSTT | k = 2.5 | 2 |" in report
    for png in ("distributions.png", "success_heatmap.png"):
        assert (out / "sweep" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_second_run_flies_nothing_and_a_changed_input_flies_only_its_runs(local_one, tmp_path):
    spec, out, first = local_one
    lines = (out / "sweep" / "runs.jsonl").read_text().count("\n")
    again = run_sweep(spec, out / "sweep", lambda: dask_client(workers=1), progress=False, figures=False)
    assert again["flown"] == 0 and again["reused"] == first["runs"]
    assert (out / "sweep" / "runs.jsonl").read_text().count("\n") == lines
    pd.testing.assert_frame_equal(again["table"], first["table"])
    # a torn last line (a sweep killed mid-write) costs that run only
    torn = tmp_path / "torn"
    torn.mkdir()
    kept = (out / "sweep" / "runs.jsonl").read_text().splitlines()[:-1]
    (torn / "runs.jsonl").write_text("\n".join(kept) + "\n" + '{"id": "abc", "run"')
    resumed = run_sweep(spec, torn, lambda: dask_client(workers=1), progress=False, figures=False)
    assert resumed["flown"] == 1
    pd.testing.assert_frame_equal(resumed["table"], first["table"])
    # one more grid value: only its runs fly
    longer = load_spec(spec_file(tmp_path, SMALL.replace("[1.0, 2.5]", "[1.0, 2.5, 4.0]")))
    more = run_sweep(longer, out / "sweep", lambda: dask_client(workers=1), progress=False, figures=False)
    assert more["flown"] == 2 * 1 * 2 and more["runs"] == 12


def test_the_same_table_on_two_workers(local_one, tmp_path):
    spec, _, one = local_one
    two = run_sweep(spec, tmp_path / "two", lambda: dask_client(workers=2), progress=False, figures=False)
    assert two["flown"] == one["runs"]
    pd.testing.assert_frame_equal(two["table"], one["table"])


def test_results_file_section_is_replaced_in_place(tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nintro\n")
    update_results_file(doc, "small", "first table\n")
    update_results_file(doc, "other", "other table\n")
    update_results_file(doc, "small", "second table\n")
    text = doc.read_text()
    assert text.count("## Robustness sweep: small") == 1 and text.count("## Robustness sweep: other") == 1
    assert "first table" not in text and text.count("second table") == 1 and "other table" in text
    assert text.index("<!-- results:sweep-small -->") < text.index("second table") < \
        text.index("<!-- /results:sweep-small -->")
    assert text.index("intro") < text.index("## Robustness sweep: small")


def test_run_results_keep_their_inputs(local_one):
    _, out, _ = local_one
    results = [json.loads(line) for line in (out / "sweep" / "runs.jsonl").read_text().splitlines()]
    for result in results:
        overrides = result["run"]["overrides"]
        assert overrides["sim.current.seed"] == result["run"]["seed"]
        assert overrides["sim.true_vehicle.thruster_efficiency"] == [
            result["run"]["values"]["sim.true_vehicle.thruster_efficiency"]] * 5
        assert result["error"] is None
