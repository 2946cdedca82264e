import atexit
import os
import shutil
import tempfile

import numpy as np
import pytest

from uuv_core.falcon import Falcon, FalconParameters

# The autopilot keeps its parameters and mission in a per-user state folder
# (autopilot/storage.py): every test, and every program a test starts (they
# inherit the environment), keeps them in a temporary one instead.
os.environ["XDG_STATE_HOME"] = tempfile.mkdtemp(prefix="pytest-uuv-state-")
atexit.register(shutil.rmtree, os.environ["XDG_STATE_HOME"], True)


@pytest.fixture(scope="session")
def params() -> FalconParameters:
    return FalconParameters.load()


@pytest.fixture(scope="session")
def falcon(params) -> Falcon:
    return Falcon(params)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
