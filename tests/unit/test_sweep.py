"""uuv-sweep on a local Dask cluster: the spec's validation, the table, resuming,
and the same table on any number of workers.

Short missions (10 s) and a handful of runs; every run flies the real
closed loop (studies.closed_loop.fly_in_process) on real worker processes.
"""
import json
import math

import numpy as np
import pandas as pd
import pytest

from studies.sweep import dask_client, run_sweep
from studies.sweep_run import METRICS, fly_run
from studies.sweep_report import update_results_file
from studies.sweep_spec import SpecError, build_configs, load_spec, parse_spec
from uuv_core.config import resolve_config_path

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
     "is a list of 5; give broadcast = 5 (one draw in all) or elements = 5 (a draw each)"),
    (base(draws={"count": 2, "sim.true_vehicle.thruster_efficiency": {
        "distribution": "uniform", "low": 0.8, "high": 1.0, "broadcast": 5, "elements": 5}}),
     "thruster_efficiency.elements: give one of broadcast (one draw in every element) and elements"),
    (base(draws={"count": 2, "sim.true_vehicle.thruster_efficiency": {
        "distribution": "uniform", "low": 0.8, "high": 1.0, "elements": 4}}),
     "thruster_efficiency.elements: must be the length of the list sim.true_vehicle.thruster_efficiency is, got 4"),
    (base(draws={"count": 2, "sim.true_vehicle.thruster_efficiency": {
        "distribution": "uniform", "low": 0.8, "high": 1.0, "elements": 0}}),
     "thruster_efficiency.elements: must be >= 1, got 0"),
    (base(draws={"count": 2, "sim.current.speed": {"distribution": "uniform", "low": 0.0, "high": 0.1,
                                                   "elements": 5}}),
     "draws.sim.current.speed.elements: sim.current.speed is not a list (it is 0.0)"),
    (base(draws={"count": 2, "sim.current.speed": {"distribution": "uniform", "low": 0.0, "high": 0.1,
                                                   "broadcast": 5}}),
     "draws.sim.current.speed.broadcast: sim.current.speed is not a list"),
    (base(draws={"count": 2, "sim.true_vehicle.thruster_efficiency": {
        "distribution": "uniform", "low": 0.8, "high": 2.5, "elements": 5}}),
     "sim.toml: true_vehicle.thruster_efficiency[0]: must be <= 2.0, got 2.5"),  # the range's end, all five
    (base(grid={"sim.initial.offset": [5.0, -1.0]}), "sim.initial.offset: must be >= 0 (a distance, m), got -1.0"),
    (base(grid={"sim.initial.offset_bearing": ["east"]}),
     "sim.initial.offset_bearing: must be a finite number, got 'east'"),
    (base(draws={"count": 2, "sim.initial.offset": {"distribution": "uniform", "low": -2.0, "high": 5.0}}),
     "bad.toml: sim.initial.offset: must be >= 0 (a distance, m), got -"),
    (base(grid={"sim.initial.offset": [5.0]}, overrides={"sim.initial.pose": [0.0, 0.0, 0.0, 0.0]}),
     "grid.sim.initial.offset: derives sim.initial.pose, which [overrides] also sets; set one of them"),
    (base(grid={"sim.initial.offsett": [5.0]}), "'sim.initial.offsett' is not a key of sim.toml"),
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
    water = load_spec("robustness_water.toml")
    assert water.controllers == ["fbstt_robust", "mpc"] and water.scenario == "noise" and water.duration == 100.0
    wet = water.plan()
    assert [sum(r.controller == c for r in wet) for c in water.controllers] == [100, 20]
    assert [r.values for r in wet if r.controller == "mpc"] == [r.values for r in wet[:20]]
    # robustness.toml's keys draw robustness.toml's numbers (seed and key names shared); its
    # broadcast efficiency is the first of the five independent ones
    dry = [r for r in runs if r.controller == "fbstt_robust"]
    for w, d in zip(wet, dry):
        assert w.seed == d.seed
        assert all(w.values[k] == d.values[k] for k in ("autopilot.model.inertia_scale",
                                                          "autopilot.model.damping_scale", "sim.current.speed",
                                                          "sim.current.direction"))
        assert w.values["sim.true_vehicle.thruster_efficiency"][0] == d.values["sim.true_vehicle.thruster_efficiency"]
    eta = np.array([r.values["sim.true_vehicle.thruster_efficiency"] for r in wet[:100]])
    assert eta.shape == (100, 5) and 0.8 <= eta.min() < 0.81 and 0.99 < eta.max() <= 1.0
    assert len(np.unique(eta)) == 500  # every element drawn on its own
    for key, low, high in (("sim.true_vehicle.net_buoyancy_scale", 0.0, 2.0),
                           ("sim.true_vehicle.added_mass_scale", 0.7, 1.3),
                           ("sim.true_vehicle.thruster_time_constant", 0.0, 0.3),
                           ("sim.current.speed_noise", 0.0, 0.01), ("sim.current.direction_noise", 0.0, 2.0),
                           ("sim.initial.offset", 5.0, 15.0), ("sim.initial.offset_bearing", 0.0, 360.0)):
        drawn = [r.values[key] for r in wet[:100]]
        assert low <= min(drawn) < low + 0.1 * (high - low) and high - 0.1 * (high - low) < max(drawn) <= high, key
    first = wet[0]
    d, theta = first.values["sim.initial.offset"], math.radians(first.values["sim.initial.offset_bearing"])
    assert first.overrides["sim.initial.pose"] == [d * math.cos(theta), d * math.sin(theta), 0.0, 0.0]
    assert "sim.initial.offset" not in first.overrides
    assert {first.overrides[k] for k in ("sim.current.speed_mu", "sim.current.direction_mu")} == {0.05}
    assert first.overrides["sim.current.speed_max"] == 0.3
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


def test_robustness_draws_are_pinned():
    """robustness.toml's first draw, as its figures in docs/results.md were flown:
    the broadcast efficiency is one number in all five thrusters."""
    first = load_spec("robustness.toml").plan()[0]
    assert first.seed == 871735279
    assert first.values["autopilot.model.inertia_scale"] == 0.8698553321247837
    assert first.values["sim.current.speed"] == 0.029719392788521162
    assert first.overrides["sim.true_vehicle.thruster_efficiency"] == [0.9219359926099226] * 5


ELEMENTS = """
controllers = ["fbstt"]
duration = 10.0
seed = 5
[draws]
count = 3
[draws."sim.true_vehicle.thruster_efficiency"]
distribution = "normal"
mean = 0.9
std = 0.05
high = 1.0
"""


def test_elements_draw_each_element_and_broadcast_writes_one(tmp_path):
    """elements = 5: five successive draws of the key's stream, the first of
    them the number broadcast = 5 writes into all five."""
    each = load_spec(spec_file(tmp_path, ELEMENTS + "elements = 5\n", "each.toml")).plan()
    one = load_spec(spec_file(tmp_path, ELEMENTS + "broadcast = 5\n", "one.toml")).plan()
    again = load_spec(spec_file(tmp_path, ELEMENTS + "elements = 5\n", "again.toml")).plan()
    assert [r.overrides for r in again] == [r.overrides for r in each]
    for e, o in zip(each, one):
        eta = e.values["sim.true_vehicle.thruster_efficiency"]
        assert len(eta) == 5 and len(set(eta)) == 5 and max(eta) <= 1.0
        assert e.overrides["sim.true_vehicle.thruster_efficiency"] == eta
        assert eta[0] == o.values["sim.true_vehicle.thruster_efficiency"]
        assert o.overrides["sim.true_vehicle.thruster_efficiency"] == [eta[0]] * 5
        assert e.seed == o.seed
        sim = build_configs("autopilot.toml", "sim.toml", e)[1]
        np.testing.assert_array_equal(sim.true_vehicle.thrusters.efficiency, eta)
    # the table's column holds each run's list
    assert len({json.dumps(r.values["sim.true_vehicle.thruster_efficiency"]) for r in each}) == 3


def test_the_initial_offset_is_the_start_from_the_helixs_first_point(tmp_path):
    """d, theta -> sim.initial.pose = [x_0 + d cos theta, y_0 + d sin theta, z, psi]:
    the base (configs/sim.toml from configs/study.toml) is d = 10 m at 270 deg."""
    spec = parse_spec(base(grid={"sim.initial.offset": [10.0, 5.0], "sim.initial.offset_bearing": [270.0, 90.0]}),
                      "offset.toml")
    assert spec.base_values == {"sim.initial.offset": 10.0, "sim.initial.offset_bearing": 270.0}
    poses = {(r.values["sim.initial.offset"], r.values["sim.initial.offset_bearing"]): r.overrides["sim.initial.pose"]
             for r in spec.plan()}
    np.testing.assert_allclose(poses[10.0, 270.0], [0.0, -10.0, 0.0, 0.0], atol=1e-14)  # configs/sim.toml's
    np.testing.assert_allclose(poses[5.0, 90.0], [0.0, 5.0, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(poses[10.0, 90.0], [0.0, 10.0, 0.0, 0.0], atol=1e-14)
    run = next(r for r in spec.plan() if r.values["sim.initial.offset"] == 5.0)
    assert "initial.pose=" in " ".join(run.program_overrides("sim"))
    np.testing.assert_allclose(build_configs("autopilot.toml", "sim.toml", run)[1].initial_pose,
                               run.overrides["sim.initial.pose"])
    # the bearing alone keeps the base distance; from a helix that starts elsewhere, at depth and heading
    mission = tmp_path / "mission.toml"
    mission.write_text(_shipped("study.toml").replace("start = [0.0, 0.0, 0.0, 0.0]", "start = [3.0, 4.0, 2.0, 1.0]"))
    sim = tmp_path / "sim.toml"
    sim.write_text(_shipped("sim.toml").replace("pose = [0.0, -10.0, 0.0, 0.0]", "pose = [0.0, 0.0, 1.5, 0.5]"))
    moved = parse_spec(base(mission=str(mission), sim=str(sim), overrides={"sim.initial.offset_bearing": 0.0}),
                       "moved.toml")
    assert moved.derived_base["sim.initial.offset"] == 5.0  # |(0, 0) - (3, 4)|
    assert moved.derived_base["sim.initial.offset_bearing"] == pytest.approx(math.degrees(math.atan2(-4.0, -3.0)) + 360)
    np.testing.assert_allclose(moved.plan()[0].overrides["sim.initial.pose"], [8.0, 4.0, 1.5, 0.5], atol=1e-14)


def _shipped(name):
    """The text of a file of configs/."""
    return resolve_config_path(name).read_text()


def test_a_run_of_robustness_water_flies_in_process():
    """Run 0 of robustness_water.toml (every new draw at once), shortened to 10 s."""
    run = load_spec("robustness_water.toml").plan()[0].to_dict() | {"duration": 10.0}
    result = fly_run(run)
    assert result["error"] is None and result["metrics"]["completed"]
    assert 0.8 < result["metrics"]["thrust_need"] < 0.95
