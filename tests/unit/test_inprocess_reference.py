"""The in-process study's numbers hold to those stored in
tests/unit/data/inprocess_reference.json (made with
tests/support/inprocess_reference.py), each controller to its rule in
``RULES`` there: FBSTT to 1e-6 over the whole 100 s helix, fbstt_robust
(at its thrust limit, where its governor's discrete choices can tip with
another CPU's rounding) to 1e-3 m in position and the RMS of its thrust to 0.01,
the MPC to the order of OSQP's tolerance over its first 10 s (its whole runs:
``pytest -m soak tests/unit/test_inprocess_reference.py`` or ``python
tests/support/inprocess_reference.py --check --only mpc``), BSTT by what it
shows (it saturates and loses the helix), since its saturated loop is chaotic
and its series do not carry from one CPU to another.

A change meant to move the numbers (a new estimator, new gains) is followed
by writing the changed controllers' entries again (``python
tests/support/inprocess_reference.py --only fbstt_robust mpc``)."""
import json

import pytest

from tests.support import inprocess_reference as ref
from tests.support.inprocess_reference import CONTROLLERS, RULES, RUNS, differences, fingerprint, load

#: s flown per controller in the default suite (None: the study's whole
#: mission); one 100 s MPC run costs ~40x an FBSTT run
DURATION = {"fbstt": None, "fbstt_robust": None, "bstt": None, "mpc": 10.0}
#: sampled rows of a whole run and of the MPC's first 10 s (STRIDE 100 at dt 0.02 s)
ROWS = {None: 51, 10.0: 6}


@pytest.fixture(scope="module")
def stored():
    return load()


def _checked_keys(controller):
    return {key for check in RULES[controller].checks for key in check.keys}


def test_every_controller_has_a_rule_and_every_entry_what_it_needs(stored):
    assert set(RULES) == set(CONTROLLERS) == set(DURATION)
    for controller, rule in RULES.items():
        assert len(rule.why) > 40 and rule.checks
    for controller, scenario in RUNS:
        entry = stored[f"{controller}/{scenario}"]
        missing = _checked_keys(controller) - set(entry)
        assert missing == set(), f"{controller}/{scenario} lacks {sorted(missing)}"
        assert len(entry["p_true"]) == ROWS[None]


@pytest.mark.parametrize("controller,scenario", RUNS)
def test_study_numbers_hold(stored, controller, scenario):
    new = fingerprint(controller, scenario, DURATION[controller])
    entry = stored[f"{controller}/{scenario}"]
    assert set(new) <= set(entry)
    assert len(new["p_true"]) == ROWS[DURATION[controller]]
    assert differences(entry, new, controller) == []


@pytest.mark.soak
@pytest.mark.parametrize("scenario", ref.SCENARIOS)
def test_mpc_whole_runs_hold(stored, scenario):
    """The MPC's whole 100 s runs (~40 s and ~20 s), outside the default suite."""
    new = fingerprint("mpc", scenario)
    assert set(new) == set(stored[f"mpc/{scenario}"])
    assert differences(stored[f"mpc/{scenario}"], new, "mpc") == []


def test_rules_allow_what_they_say():
    """The checks on made-up numbers: within, beyond, and keys not flown."""
    stored = {"p_true": [[0.0, 1.0]], "T_demand": [[0.5, 0.5], [0.5, 0.5]], "rms_last_50s": 10.0,
              "peak_abs_thrust_demand": 1.0}
    assert ref.Within(("p_true",), 1e-3).failures(stored, {"p_true": [[5e-4, 1.0]]}) == []
    assert ref.Within(("p_true",), 1e-3).failures(stored, {"p_true": [[2e-3, 1.0]]}) != []
    # one row of two flown: compared over the rows flown
    assert ref.RmsWithin(("T_demand",), 0.02).failures(stored, {"T_demand": [[0.52, 0.5]]}) == []
    assert ref.RmsWithin(("T_demand",), 0.02).failures(stored, {"T_demand": [[0.56, 0.56]]}) != []
    assert ref.Relative(("rms_last_50s",), 0.1).failures(stored, {"rms_last_50s": 10.9}) == []
    assert ref.Relative(("rms_last_50s",), 0.1).failures(stored, {"rms_last_50s": 8.0}) != []
    peak = ref.Between("peak_abs_thrust_demand", hi=1.001)
    assert peak.failures(stored, {"peak_abs_thrust_demand": 1.0}) == []
    assert peak.failures(stored, {"peak_abs_thrust_demand": 1.01}) != []
    assert ref.Between("saturated_fraction", lo=0.5).failures(stored, {}) == []


def test_regeneration_is_selective_and_keeps_what_holds(tmp_path, monkeypatch, stored):
    """``--only`` rewrites the runs named and leaves the others; in those, a
    number that holds to its rule keeps its stored value, one that moved is
    rewritten, a new one is added."""
    path = tmp_path / "reference.json"
    path.write_text(ref.DEFAULT_FILE.read_text())

    def fake(controller, scenario, duration=None):
        entry = json.loads(json.dumps(stored[f"{controller}/{scenario}"]))
        shift = 1e-9 if controller == "fbstt" else 0.1
        entry["p_true"] = [[x + shift for x in row] for row in entry["p_true"]]
        if controller == "mpc":  # within the MPC's rule for T_demand, an RMS of 0.05
            entry["T_demand"] = [[x + 1e-4 for x in row] for row in entry["T_demand"]]
        entry["new_figure"] = 1.0
        return entry

    monkeypatch.setattr(ref, "fingerprint", fake)
    assert ref.main([str(path), "--only", "fbstt", "mpc/noise"]) == 0
    written = load(path)
    assert set(written) == set(stored)
    for key in stored:
        if key in ("fbstt/constrained", "fbstt/noise"):
            assert written[key] == {**stored[key], "new_figure": 1.0}
        elif key == "mpc/noise":
            # the number that moved is rewritten, the one that holds keeps its stored value
            assert written[key]["p_true"][1][0] == pytest.approx(stored[key]["p_true"][1][0] + 0.1, abs=1e-12)
            assert written[key]["T_demand"] == stored[key]["T_demand"]
            assert written[key]["new_figure"] == 1.0
        else:
            assert written[key] == stored[key]
    assert ref.main([str(path), "--check", "--only", "mpc/noise"]) == 0
