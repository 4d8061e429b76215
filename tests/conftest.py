import os
import tempfile

import numpy as np
import pybullet_data
import pytest

# keep generated geometry out of the user's home during tests, but share it across the session
os.environ.setdefault("BINPICK_CACHE", os.path.join(tempfile.gettempdir(), "binpick-test-cache"))


@pytest.fixture
def world():
    from cell.world import World

    with World() as w:
        yield w


@pytest.fixture
def floor_world():
    """A World with a ground plane at z = 0."""
    from cell.world import World

    with World() as w:
        w.p.setAdditionalSearchPath(pybullet_data.getDataPath())
        w.p.loadURDF("plane.urdf")
        yield w


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
