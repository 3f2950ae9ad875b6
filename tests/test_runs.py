"""Run folders: atomic writes, configs of this and the previous layout, weights that do or do not fit."""

import json
import os
import subprocess
import sys
import time

import pytest
import torch

from actionbind import runs
from actionbind.config import ModelConfig, TrainConfig, to_dict
from actionbind.errors import ActionbindError
from actionbind.models import build_model


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "sub" / "f.txt"
    runs.atomic_write_text(target, "one")

    def boom(tmp):
        open(tmp, "w").write("half")
        raise RuntimeError("killed")
    with pytest.raises(RuntimeError):
        runs.atomic_write(target, boom)
    assert target.read_text() == "one" and os.listdir(target.parent) == ["f.txt"]


def test_atomic_npz_keeps_the_name(tmp_path):
    import numpy as np

    runs.atomic_save_npz(tmp_path / "a.npz", {"x": np.arange(3)})
    assert np.load(tmp_path / "a.npz")["x"].tolist() == [0, 1, 2]


def test_load_model_of_a_run_folder_written_by_the_previous_layout(tmp_path):
    """Earlier versions wrote ``model_kind`` and both model configs side by side; such runs still load."""
    cfg = TrainConfig(model=ModelConfig(binding="hard", hidden=32))
    model = build_model(cfg)
    d = to_dict(cfg)
    d["model"].pop("kind")
    old = {"preset": "shapes-hard", **d, "model_kind": "cswm",
           "fwm": {"binding": "copy", "layers": 1, "embed_dim": 8}}
    (tmp_path / "config.json").write_text(json.dumps(old))
    runs.save_weights(model.state_dict(), tmp_path / "model.safetensors")
    loaded, loaded_cfg = runs.load_model(tmp_path)
    assert loaded_cfg == cfg and not loaded.training
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v)


def test_load_model_errors(tmp_path):
    with pytest.raises(ActionbindError, match="not a run folder"):
        runs.load_config(tmp_path)
    (tmp_path / "config.json").write_text("{bad")
    with pytest.raises(ActionbindError, match="not valid JSON"):
        runs.load_config(tmp_path)
    runs.save_config(tmp_path, TrainConfig(model=ModelConfig(hidden=32)), "shapes-hard")
    with pytest.raises(ActionbindError, match="not finished an epoch"):
        runs.load_model(tmp_path)
    runs.save_weights(build_model(ModelConfig(hidden=16)).state_dict(), tmp_path / "model.safetensors")
    with pytest.raises(ActionbindError, match="does not fit the model"):
        runs.load_model(tmp_path)


def test_new_run_dir_refuses_a_used_folder(tmp_path):
    cfg = TrainConfig(out_dir=str(tmp_path), run_name="r")
    path = runs.new_run_dir(cfg, "shapes-hard")
    (path / "trainer_state.pt").write_bytes(b"x")
    with pytest.raises(ActionbindError, match="already holds a run"):
        runs.new_run_dir(cfg, "shapes-hard")


def test_read_jsonl_skips_a_torn_last_line(tmp_path):
    p = tmp_path / "m.jsonl"
    runs.append_jsonl(p, {"epoch": 0})
    with open(p, "a") as f:
        f.write('{"epoch": 1, "lo')
    assert runs.read_jsonl(p) == [{"epoch": 0}]


def test_run_files_get_the_usual_permissions(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    runs.atomic_write_text(tmp_path / "x.json", "{}")
    assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o666 & ~umask


def test_flat_metrics_of_an_evaluation():
    ev = {"horizons": {"1": {"hits@1": 0.5, "mrr": 0.7, "duplicate_pairs": 3}}, "slot_correlation": 0.1,
          "binding": {"accuracy": 0.9, "mean_weight": 0.8, "confusion": [[1]]}}
    assert runs.flat_metrics(ev) == {"eval/1-step/hits@1": 0.5, "eval/1-step/mrr": 0.7, "eval/slot_correlation": 0.1,
                                     "eval/binding_accuracy": 0.9, "eval/binding_mean_weight": 0.8}


def test_track_without_wandb_is_a_clear_error(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_wandb(name, *a, **k):
        if name == "wandb":
            raise ImportError(name)
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_wandb)
    with pytest.raises(ActionbindError, match=r"\[track\]"):
        runs.Tracker(TrainConfig(track=True), tmp_path)


def test_cpu_seconds_counts_work_and_finished_children_but_not_sleep():
    c0 = runs.cpu_seconds()
    time.sleep(0.3)
    slept = runs.cpu_seconds() - c0
    c0 = runs.cpu_seconds()
    subprocess.run([sys.executable, "-c", "sum(i * i for i in range(3_000_000))"], check=True)
    child = runs.cpu_seconds() - c0
    assert slept < 0.1 and child > 0.05      # fixed work, not fixed time: a loaded machine changes neither


def test_wandb_gets_the_tensorboard_scalars_and_honours_wandb_dir(shapes_data, tmp_path, monkeypatch):
    """A stand-in wandb module records what a tracked run logs; it must be what TensorBoard holds."""
    import types

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from actionbind.evaluate import evaluate_run
    from actionbind.train import train

    logged, inits = set(), []

    class FakeRun:
        def log(self, scalars, step):
            logged.update(scalars)

        def finish(self):
            pass

    fake = types.SimpleNamespace(init=lambda **kw: inits.append(kw) or FakeRun())
    monkeypatch.setitem(sys.modules, "wandb", fake)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "wandb-files"))
    cfg = TrainConfig(train_data=shapes_data[0], eval_data=shapes_data[1], epochs=1, batch_size=100, log_every=2,
                      precision="fp32", out_dir=str(tmp_path / "runs"), track=True)
    run_dir = train(cfg, preset="shapes-cswm", progress=False)
    evaluate_run(run_dir)
    assert inits and all(kw["dir"] == str(tmp_path / "wandb-files") for kw in inits)
    tags = set()
    for events in (run_dir / "tb").rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events.parent)).Reload()
        tags |= set(acc.Tags()["scalars"])
    tags = {t for t in tags if not t.startswith("hparam/")}     # add_hparams' copies of the eval scalars
    assert any(t.startswith("train/") for t in tags) and any(t.startswith("eval/") for t in tags)
    assert tags == logged
