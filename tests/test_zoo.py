"""The model zoo: a finished run's weights shipped as one float16 safetensors file, loaded by row name and
evaluated to the number its record holds."""

import json
import os
import shutil
from dataclasses import replace

import pytest
import torch
from safetensors.torch import load_file

from actionbind import zoo
from actionbind.config import ModelConfig, TrainConfig, to_dict
from actionbind.errors import ActionbindError
from actionbind.evaluate.gridworld import evaluate
from actionbind.runs import entry_metadata, load_config
from actionbind.train import train
from test_cli import run


@pytest.fixture(scope="module")
def hard_run(shapes_data, tmp_path_factory):
    cfg = TrainConfig(train_data=shapes_data[0], eval_data=shapes_data[1], epochs=1, batch_size=200,
                      precision="fp32", out_dir=str(tmp_path_factory.mktemp("runs")),
                      model=ModelConfig(binding="hard", hidden=64))
    return train(cfg, preset="shapes-hard", progress=False)


@pytest.fixture(scope="module")
def shipped(hard_run, tmp_path_factory):
    root = tmp_path_factory.mktemp("zoo")
    info = zoo.ship(hard_run, root, row="shapes-hard+tiny", seed=3, preset="shapes-hard")
    return root, info


def test_an_entry_holds_float16_parameters_float32_buffers_and_the_config(hard_run, shipped):
    root, info = shipped
    path = root / "shapes-hard+tiny" / "seed3.safetensors"
    assert info["file"] == str(path) and info["sha256"] == zoo.sha256(path) and info["bytes"] == path.stat().st_size
    source = load_file(str(hard_run / "model.safetensors"))
    stored = load_file(str(path))
    assert set(stored) == set(source)
    buffers = {k for k in source if "running_" in k or "num_batches" in k}
    assert buffers
    for k, v in stored.items():
        if k in buffers:
            assert torch.equal(v, source[k])                                     # unchanged
        elif source[k].is_floating_point():
            assert v.dtype == torch.float16 and torch.equal(v, source[k].half())  # rounded once
    meta = entry_metadata(path)
    assert meta["row"] == "shapes-hard+tiny" and meta["seed"] == "3" and meta["preset"] == "shapes-hard"
    assert meta["source_sha256"] == zoo.sha256(hard_run / "model.safetensors")
    cfg, preset = load_config(path)
    assert to_dict(cfg) == to_dict(load_config(hard_run)[0]) and preset == "shapes-hard"
    # half the size of the float32 weights, give or take the buffers and the metadata
    assert info["bytes"] < 0.6 * (hard_run / "model.safetensors").stat().st_size


def test_a_value_beyond_float16_stays_float32():
    state = {"w": torch.tensor([1.0, 7e4]), "b": torch.tensor([0.5]), "bn.running_var": torch.tensor([1e-6])}
    out = zoo.shipped_state(state, {"bn.running_var"})
    assert out["w"].dtype == torch.float32 and out["b"].dtype == torch.float16
    assert out["bn.running_var"].dtype == torch.float32


def test_load_pretrained_and_its_evaluation_reproduce_the_shipped_numbers(shipped, shapes_data):
    root, info = shipped
    r = zoo.load_pretrained("shapes-hard+tiny", zoo=root)
    assert r.preset == "shapes-hard" and r.config.model.binding == "hard"
    assert next(r.model.parameters()).dtype == torch.float32
    again = evaluate(info["file"], shapes_data[1], save=False, progress=False)
    assert again["horizons"] == info["eval"]["horizons"]                        # bit for bit on this machine
    assert again["binding"] == info["eval"]["binding"] and "sample" not in info["eval"]
    assert sorted(os.listdir(root / "shapes-hard+tiny")) == ["seed3.safetensors"]  # nothing written beside it
    with pytest.raises(ActionbindError, match="did you mean 'shapes-hard\\+tiny'"):
        zoo.find("shapes-hard+tinny", zoo=root)
    with pytest.raises(ActionbindError, match="seeds \\[3\\], not seed 0"):
        zoo.find("shapes-hard+tiny", seed=0, zoo=root)


def test_eval_pretrained_on_the_command_line(shipped, shapes_data, tmp_path):
    root, info = shipped
    env = {**os.environ, "ACTIONBIND_ZOO": str(root)}
    p = run("eval", "--pretrained", "shapes-hard+tiny", "--data", shapes_data[1], "--json", "out.json",
            cwd=tmp_path, env=env)
    assert "1-step H@1" in p.stdout and "paper: shapes-hard" in p.stdout and "results: out.json" in p.stdout
    assert json.loads((tmp_path / "out.json").read_text())["horizons"] == info["eval"]["horizons"]
    p = run("eval", info["file"], "--save", "--data", shapes_data[1], cwd=tmp_path, env=env, ok=False)
    assert p.returncode == 2 and "is a model file, not a run folder" in p.stderr


def test_the_demo_evaluates_the_shipped_models_first(shipped, tmp_path, monkeypatch, capsys):
    from actionbind.demo import DemoConfig, run_demo

    root, info = shipped
    (tmp_path / "zoo/shapes-hard").mkdir(parents=True)
    shutil.copy(info["file"], tmp_path / "zoo/shapes-hard/seed0.safetensors")
    monkeypatch.setenv("ACTIONBIND_ZOO", str(tmp_path / "zoo"))
    rows = run_demo(DemoConfig(workdir=str(tmp_path / "d"), train_episodes=2, eval_episodes=15, models=(),
                               pretrained=("shapes-cswm", "shapes-hard"), workers=1))
    out = capsys.readouterr().out
    assert "shapes-cswm: no shipped model" in out and "shapes-hard: the shipped model (seed 0" in out
    res = rows["shapes-hard (shipped, seed 0)"]
    assert set(res["horizons"]) == {"1", "5", "10"} and "binding" in res
    assert "the attention's argmax is the moved object's slot" in out


def test_the_readme_zoo_example_runs_as_written(shipped, tmp_path, monkeypatch):
    import re
    from pathlib import Path

    root, info = shipped
    for row, seed in (("pong-cswm", 0), ("shapes-hard", 3)):      # the rows and seeds the example names
        (tmp_path / "zoo" / row).mkdir(parents=True)
        shutil.copy(info["file"], tmp_path / "zoo" / row / f"seed{seed}.safetensors")
    monkeypatch.setenv("ACTIONBIND_ZOO", str(tmp_path / "zoo"))
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme.split("## Use as a library", 1)[1], re.S)
    code = next(b for b in blocks if "load_pretrained" in b)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["run"].config.model.binding == "hard"


def test_a_missing_zoo_folder_says_where_to_point_it(tmp_path, monkeypatch):
    """An installed wheel has no zoo beside it: the error names the folder it looked in and ACTIONBIND_ZOO."""
    monkeypatch.setenv("ACTIONBIND_ZOO", str(tmp_path / "nowhere"))
    with pytest.raises(ActionbindError, match=r"^no zoo folder at .*nowhere: set ACTIONBIND_ZOO to the zoo/ folder"):
        zoo.load_pretrained("shapes-hard")
