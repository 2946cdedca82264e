import numpy as np
import pytest

from uuv_core.falcon import Falcon, FalconParameters


@pytest.fixture(scope="session")
def params() -> FalconParameters:
    return FalconParameters.load()


@pytest.fixture(scope="session")
def falcon(params) -> Falcon:
    return Falcon(params)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
