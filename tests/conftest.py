import numpy as np
import pytest

from actionbind.data.collect import collect_gridworld


@pytest.fixture(scope="session")
def shapes_data(tmp_path_factory):
    """Tiny Shapes train/eval sets shared by the tests: 6 x 100-step and 40 x 10-step episodes."""
    d = tmp_path_factory.mktemp("data")
    train = collect_gridworld("actionbind/ShapesTrain-v0", d / "train.h5", 6, 1, progress=False)["path"]
    ev = collect_gridworld("actionbind/ShapesEval-v0", d / "eval.h5", 40, 2, progress=False)["path"]
    return train, ev


@pytest.fixture
def rng():
    return np.random.default_rng(0)
