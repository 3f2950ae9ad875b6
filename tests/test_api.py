"""The Python API (actionbind.load_run) and the README's "Use as a library" example, run verbatim."""

import re
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import actionbind
import actionbind.envs  # noqa: F401
from actionbind import presets
from actionbind.errors import ActionbindError
from actionbind.train import train

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def demo_run(shapes_data, tmp_path_factory):
    """A tiny run where the README expects the demo's: demo/runs/shapes-hard-demo__seed0__e10."""
    d = tmp_path_factory.mktemp("api")
    cfg = replace(presets.get(presets.TRAIN, "shapes-hard-demo", "train"), train_data=shapes_data[0], eval_data="",
                  epochs=1, batch_size=200, precision="fp32", out_dir=str(d / "demo/runs"),
                  run_name="shapes-hard-demo__seed0__e10")
    train(cfg, preset="shapes-hard-demo", progress=False)
    return d


def test_readme_library_example_runs_verbatim(demo_run, monkeypatch, capsys):
    section = README.read_text().split("## Use as a library", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(demo_run)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert out.count("attention over slots") == 3 and "prediction error:" in out


def test_load_run_is_frozen_and_takes_env_frames(demo_run):
    run = actionbind.load_run(demo_run / "demo/runs/shapes-hard-demo__seed0__e10")
    assert not run.model.training and not any(p.requires_grad for p in run.model.parameters())
    assert run.preset == "shapes-hard-demo" and run.config.model.binding == "hard"
    env = gym.make("actionbind/ShapesEval-v0")
    obs, info = env.reset(seed=1)
    z = run.encode(obs)                                               # HWC uint8, one frame
    assert z.shape == (5, 2) and z.dtype == torch.float32
    chw = torch.from_numpy(obs).permute(2, 0, 1)
    torch.testing.assert_close(run.encode(chw.float() / 255), z, rtol=1e-5, atol=1e-6)   # CHW float
    batch = run.encode(np.stack([obs, obs]))                          # a batch of HWC frames
    assert batch.shape == (2, 5, 2)
    torch.testing.assert_close(batch[0], z, rtol=1e-5, atol=1e-6)     # a batch of two: same slots
    a = run.action(5, info["positions"])
    assert a.shape == (14,) and torch.equal(run.step(z, a), run.step(z[None], a[None])[0])
    assert torch.equal(run.rollout(z, a[None]), run.step(z, a))
    alpha = run.attention_weights(z, a)
    assert alpha.shape == (5,) and abs(float(alpha.sum()) - 1) < 1e-5


def test_load_run_errors(demo_run):
    run = actionbind.load_run(demo_run / "demo/runs/shapes-hard-demo__seed0__e10")
    with pytest.raises(ActionbindError, match="do not fit the model"):
        run.encode(np.zeros((40, 40, 3), np.uint8))
    with pytest.raises(ActionbindError, match="info\\['positions'\\]"):
        run.action(3)
    with pytest.raises(ActionbindError, match="not a run folder"):
        actionbind.load_run(demo_run / "nowhere")


def test_evaluate_takes_the_run_that_load_run_returns(demo_run, shapes_data):
    """The README names ``actionbind.evaluate.gridworld.evaluate(run, data)`` with the loaded run."""
    from actionbind.evaluate.gridworld import evaluate

    path = demo_run / "demo/runs/shapes-hard-demo__seed0__e10"
    run = actionbind.load_run(path)
    by_run = evaluate(run, shapes_data[1], save=False, progress=False)
    by_path = evaluate(path, shapes_data[1], save=False, progress=False)
    assert by_run["horizons"] == by_path["horizons"] and by_run["run"] == str(path)


def test_the_package_exposes_its_submodules_and_the_zoo():
    assert actionbind.api.load_run is actionbind.load_run
    assert actionbind.zoo.load_pretrained is actionbind.load_pretrained
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        actionbind.nope
