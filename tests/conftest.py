import numpy as np
import pytest
import torch

from actionbind.data.collect import collect_gridworld

# A compiled kernel that ran out of recompiles would silently run as eager Python, and a compiled-vs-eager test
# would then compare eager with eager: make that an error.
_FAIL = "fail_on_recompile_limit_hit"
setattr(torch._dynamo.config, _FAIL if hasattr(torch._dynamo.config, _FAIL) else "fail_on_cache_limit_hit", True)


@pytest.fixture(scope="session")
def shapes_data(tmp_path_factory):
    """Tiny Shapes train/eval sets shared by the tests: 6 x 100-step and 40 x 10-step episodes."""
    d = tmp_path_factory.mktemp("data")
    train = collect_gridworld("actionbind/ShapesTrain-v0", d / "train.h5", 6, 1, progress=False)["path"]
    ev = collect_gridworld("actionbind/ShapesEval-v0", d / "eval.h5", 40, 2, progress=False)["path"]
    return train, ev


@pytest.fixture(scope="session")
def pickplace_tiny(tmp_path_factory):
    """A folder with data/train.h5 (40 tower transitions) and data/demos.h5 (2 three-towers demos)."""
    pytest.importorskip("pybullet")
    from actionbind.data.pickplace.collect import collect_pickplace_demos, collect_pickplace_train

    d = tmp_path_factory.mktemp("pickplace")
    collect_pickplace_train(d / "data/train.h5", transitions=40, seed=3, chunk_size=1, progress=False)
    collect_pickplace_demos("three-towers", d / "data/demos.h5", episodes=2, seed=5, chunk_size=1, progress=False)
    return d


@pytest.fixture
def rng():
    return np.random.default_rng(0)
