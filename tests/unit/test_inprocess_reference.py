"""The in-process study's numbers stay those stored in
tests/unit/data/inprocess_reference.json (made with
tests/support/inprocess_reference.py): FBSTT and BSTT over the whole 100 s
helix, MPC over its first 10 s (its whole runs: ``python
tests/support/inprocess_reference.py --check``), both scenarios, to 1e-6.

BSTT's runs saturate nearly every step, and there a change at the rounding
level (1e-15) of any part grows to centimetres: a change meant to move the
numbers (a new estimator, new gains) is followed by writing the file again
(``python tests/support/inprocess_reference.py``)."""
import pytest

from tests.support.inprocess_reference import RUNS, differences, fingerprint, load

#: s flown per controller (None: the study's whole mission)
DURATION = {"fbstt": None, "bstt": None, "mpc": 10.0}


@pytest.fixture(scope="module")
def stored():
    return load()


@pytest.mark.parametrize("controller,scenario", RUNS)
def test_study_numbers_unchanged(stored, controller, scenario):
    new = fingerprint(controller, scenario, DURATION[controller])
    assert set(new) <= set(stored[f"{controller}/{scenario}"])
    assert len(new["p_true"]) == (51 if DURATION[controller] is None else 6)
    assert differences(stored[f"{controller}/{scenario}"], new) == []
