"""Fixtures shared by the estimator's unit tests."""
import pytest

from autopilot.estimator import EstimatorSettings
from uuv_core.config import Section


@pytest.fixture(scope="module")
def settings() -> EstimatorSettings:
    """The EKF's settings of configs/estimator_example.toml (the paper's sensor set)."""
    return EstimatorSettings.from_config(Section.load("estimator_example.toml").section("estimator"))
