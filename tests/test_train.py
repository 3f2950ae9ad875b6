import json
from dataclasses import replace

import pytest
import torch
from safetensors.torch import load_file

from actionbind import train as train_mod
from actionbind import kernels
from actionbind.config import ModelConfig, TrainConfig
from actionbind.errors import ActionbindError
from actionbind.evaluate.gridworld import evaluate
from actionbind.runs import load_model


def tiny_cfg(data, tmp_path, **kw):
    return replace(TrainConfig(train_data=data, epochs=2, batch_size=128, precision="fp32", out_dir=str(tmp_path),
                               model=ModelConfig(binding="hard")), **kw)


def test_run_folder_contents(shapes_data, tmp_path):
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, run_name="r"), preset="shapes-hard", progress=False)
    for name in ("config.json", "metadata.json", "metrics.jsonl", "model.safetensors", "last.safetensors",
                 "checkpoint/LATEST", "checkpoint/epoch-000001/trainer_state.pt"):
        assert (run / name).exists(), name
    assert sorted(p.name for p in (run / "checkpoint").iterdir()) == ["LATEST", "epoch-000001"]  # older commit gone
    assert any((run / "tb").iterdir())
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["precision"] == "fp32" and "torch" in meta["versions"] and meta["git_revision"]
    assert meta["kernels"] == "eager"        # auto: batch 128 reaches no compiled kernel's threshold
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines] == [0, 1]
    # model.safetensors holds the weights of the best epoch.
    best = min(lines, key=lambda x: x["loss"])
    assert lines[-1]["best_loss"] == best["loss"]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["preset"] == "shapes-hard" and cfg["model"]["binding"] == "hard"


def test_resume_continues_identically(shapes_data, tmp_path):
    cfg = tiny_cfg(shapes_data[0], tmp_path, epochs=3)
    full = train_mod.train(replace(cfg, run_name="full"), progress=False)
    part = train_mod.train(replace(cfg, run_name="part"), progress=False, stop_after_epoch=1)
    assert len((part / "metrics.jsonl").read_text().splitlines()) == 1
    train_mod.train(None, resume=part, progress=False)
    for f in ("last.safetensors", "model.safetensors"):
        a, b = load_file(str(full / f)), load_file(str(part / f))
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), (f, k)
    la = [json.loads(x)["loss"] for x in (full / "metrics.jsonl").read_text().splitlines()]
    lb = [json.loads(x)["loss"] for x in (part / "metrics.jsonl").read_text().splitlines()]
    assert la == lb
    meta = json.loads((part / "metadata.json").read_text())
    assert meta["resumes"][0]["resumed_at_epoch"] == 1


def test_resume_refuses_other_training_data(shapes_data, tmp_path):
    """A run resumed on data re-collected elsewhere must see the same episodes; the refusal leaves it intact."""
    import shutil

    import h5py

    data = tmp_path / "train.h5"
    shutil.copy(shapes_data[0], data)
    part = train_mod.train(tiny_cfg(str(data), tmp_path, epochs=2, run_name="part"), progress=False,
                           stop_after_epoch=1)
    meta = json.loads((part / "metadata.json").read_text())
    assert len(meta["train_data_digest"]) == 32
    with h5py.File(data, "a") as f:
        f["frames"][0, 0, 0, 0, 0] ^= 1
    with pytest.raises(ActionbindError, match="not the data this run trained on"):
        train_mod.train(None, resume=part, progress=False)
    assert len((part / "metrics.jsonl").read_text().splitlines()) == 1
    assert json.loads((part / "metadata.json").read_text()) == meta
    with h5py.File(data, "a") as f:                          # the original bytes again: it resumes
        f["frames"][0, 0, 0, 0, 0] ^= 1
    train_mod.train(None, resume=part, progress=False)
    meta = json.loads((part / "metadata.json").read_text())
    assert meta["resumes"][0]["train_data_digest"] == meta["train_data_digest"]


def test_resume_of_a_run_without_a_digest_records_one(shapes_data, tmp_path):
    part = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=2, run_name="old"), progress=False,
                           stop_after_epoch=1)
    meta = json.loads((part / "metadata.json").read_text())
    digest = meta.pop("train_data_digest")                   # as written before digests were recorded
    (part / "metadata.json").write_text(json.dumps(meta))
    train_mod.train(None, resume=part, progress=False)
    meta = json.loads((part / "metadata.json").read_text())
    assert "train_data_digest" not in meta and meta["resumes"][0]["train_data_digest"] == digest


def test_same_seed_same_weights(shapes_data, tmp_path):
    cfg = tiny_cfg(shapes_data[0], tmp_path, epochs=1, model=ModelConfig(binding="soft"))
    a = train_mod.train(replace(cfg, run_name="a"), progress=False)
    b = train_mod.train(replace(cfg, run_name="b"), progress=False)
    wa, wb = load_file(str(a / "last.safetensors")), load_file(str(b / "last.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_checkpoint_load_round_trip(shapes_data, tmp_path):
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=1), progress=False)
    model, cfg = load_model(run)
    state = load_file(str(run / "model.safetensors"))
    for k, v in model.state_dict().items():
        assert torch.equal(v, state[k])
    assert not model.training and cfg.model.binding == "hard"


def test_mismatched_model_and_data(shapes_data, tmp_path):
    with pytest.raises(ActionbindError, match="channels"):
        train_mod.train(tiny_cfg(shapes_data[0], tmp_path, model=ModelConfig(in_channels=6)), progress=False)
    with pytest.raises(ActionbindError, match="--model.action-dim is 14"):
        train_mod.train(tiny_cfg(shapes_data[0], tmp_path, action_encoding="onehot"), progress=False)
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=1, run_name="m"), progress=False)
    cfgj = json.loads((run / "config.json").read_text())
    cfgj["model"]["num_slots"] = 4
    (run / "config.json").write_text(json.dumps(cfgj))
    with pytest.raises(ActionbindError, match="does not fit"):
        evaluate(run, shapes_data[1])


def test_nan_loss_is_reported(shapes_data, tmp_path, monkeypatch):
    real = train_mod.contrastive_loss

    def poisoned(*a, **k):
        loss, parts = real(*a, **k)
        return loss * float("nan"), parts

    monkeypatch.setattr(train_mod, "contrastive_loss", poisoned)
    with pytest.raises(ActionbindError, match="non-finite loss"):
        train_mod.train(tiny_cfg(shapes_data[0], tmp_path), progress=False)


def test_existing_run_folder_is_not_overwritten(shapes_data, tmp_path):
    cfg = tiny_cfg(shapes_data[0], tmp_path, epochs=1, run_name="same")
    train_mod.train(cfg, progress=False)
    with pytest.raises(ActionbindError, match="already holds a run"):
        train_mod.train(cfg, progress=False)


def test_evaluate_results_and_embeddings(shapes_data, tmp_path):
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=1), progress=False)
    res = evaluate(run, shapes_data[1], dedup="mask", negatives=10, embeddings=tmp_path / "emb.npz")
    assert set(res["horizons"]) == {"1", "5", "10"}
    for h in res["horizons"].values():
        assert 0 <= h["hits@1"] <= h["hits@5"] <= h["hits@10"] <= 1 and 0 < h["mrr"] <= 1
    assert 0 <= res["slot_correlation"] <= 1
    import numpy as np
    emb = np.load(tmp_path / "emb.npz")
    assert emb["z_all"].shape == (40, 11, 5, 2) and emb["pred_10"].shape == (40, 5, 2)
    assert (run / "eval.json").exists()


def test_requested_compiled_kernels_are_recorded(shapes_data, tmp_path):
    if not kernels.compiled_kernels_available():
        pytest.skip("torch.compile cannot build CPU kernels on this machine")
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, run_name="k", epochs=1, kernels="compiled"),
                          preset="shapes-hard", progress=False)
    assert json.loads((run / "metadata.json").read_text())["kernels"] == "compiled"


def test_auto_kernels_engage_only_for_large_batches():
    assert not kernels.engages(128, 5) and kernels.engages(1024, 5) and kernels.engages(256, 1)
    assert not kernels.engages(256, 5, patch_encoder=False)          # the Cubes setting: no kernel reaches its size


def test_loss_spike_rule():
    from actionbind.train import SPIKE_AFTER, SPIKE_FACTOR, loss_spike

    assert loss_spike(SPIKE_AFTER, SPIKE_FACTOR * 0.04 + 1e-9, 0.04)          # the paper code's 0.042 -> 0.106
    assert not loss_spike(SPIKE_AFTER, SPIKE_FACTOR * 0.04, 0.04)
    assert not loss_spike(SPIKE_AFTER - 1, 10.0, 0.04)                          # early epochs move a lot
    assert not loss_spike(SPIKE_AFTER, 10.0, float("inf"))


def test_epochs_record_the_spike_flag(shapes_data, tmp_path):
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=1, run_name="s"), progress=False)
    line = json.loads((run / "metrics.jsonl").read_text().splitlines()[0])
    assert line["loss_spike"] is False and line["epoch"] == 0


def test_fit_check_leaves_training_unchanged(shapes_data, tmp_path):
    """The per-epoch eval-mode check draws no training randomness and updates no BatchNorm statistics."""
    cfg = tiny_cfg(shapes_data[0], tmp_path, epochs=2)
    on = train_mod.train(replace(cfg, run_name="on", fit_check=100), progress=False)
    off = train_mod.train(replace(cfg, run_name="off", fit_check=0), progress=False)
    a, b = load_file(str(on / "last.safetensors")), load_file(str(off / "last.safetensors"))
    assert any("running_mean" in k for k in a)
    assert all(torch.equal(a[k], b[k]) for k in a)
    lines_on = [json.loads(x) for x in (on / "metrics.jsonl").read_text().splitlines()]
    lines_off = [json.loads(x) for x in (off / "metrics.jsonl").read_text().splitlines()]
    assert [x["loss"] for x in lines_on] == [x["loss"] for x in lines_off]
    assert "fit_eval" not in lines_off[0] and "fit_train" not in lines_off[0]


def test_fit_check_values(shapes_data, tmp_path):
    """fit_eval is the eval-mode one-step error of the epoch's weights on the fixed sample, against a
    transition-by-transition recomputation; fit_train is the mean positive energy over the epoch's batches."""
    from actionbind.data import training_set

    cfg = tiny_cfg(shapes_data[0], tmp_path, epochs=1, fit_check=50, run_name="f")
    run = train_mod.train(cfg, progress=False)
    line = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    fit = line["fit_eval"]
    model, _ = load_model(run, "last.safetensors")
    data = training_set(cfg, torch.device("cpu"))
    idx = train_mod.fit_sample(len(data), 50, cfg.seed)
    assert len(set(idx.tolist())) == 50 and int(idx.max()) < len(data)
    err, still = [], []
    with torch.no_grad():
        for i in idx.tolist():
            obs, action, next_obs = data.batch(torch.tensor([i]))
            z, zn = model.encode(obs), model.encode(next_obs)
            err.append((model.step(z, action) - zn).pow(2).sum(-1).mean().item())
            still.append((z - zn).pow(2).sum(-1).mean().item())
    assert fit["model"] == pytest.approx(sum(err) / 50, rel=1e-4)
    assert fit["no_change"] == pytest.approx(sum(still) / 50, rel=1e-4)
    assert fit["ratio"] == pytest.approx(fit["model"] / fit["no_change"])
    assert line["fit_train"] > 0 and model.training is False


def test_evaluate_unseen_queries(shapes_data, tmp_path):
    """With a train split that holds the first half of the eval episodes, `unseen` ranks every query among all
    candidates but averages over the other half only."""
    import numpy as np

    from actionbind.data.collect import collect_gridworld
    from actionbind.data.hdf5 import EpisodeWriter, load_episodes
    from actionbind.metrics.ranking import positive_ranks, ranking_metrics
    from actionbind.report.tables import format_eval

    ev = load_episodes(shapes_data[1])
    half = tmp_path / "half.h5"
    with EpisodeWriter(half, env_id="actionbind/ShapesTrain-v0", seed=0, steps=ev.steps,
                       frame_shape=ev.frames.shape[2:],
                       extras={"positions": (ev.extras["positions"].shape[2:], np.int8)},
                       state_id="positions") as w:
        w.append(ev.frames[:20], ev.actions[:20], positions=ev.extras["positions"][:20])
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=1), progress=False)
    res = evaluate(run, shapes_data[1], horizons=(1, 5), embeddings=tmp_path / "emb.npz", unseen_in=half)
    emb = np.load(tmp_path / "emb.npz")
    assert res["unseen_in"] == str(half)
    for h in (1, 5):
        ranks = positive_ranks(emb[f"target_{h}"], emb[f"pred_{h}"])
        unseen = res["horizons"][str(h)]["unseen"]
        assert unseen == {"queries": 20, **ranking_metrics(ranks[20:])}
        assert res["horizons"][str(h)]["hits@1"] == ranking_metrics(ranks)["hits@1"]
    assert "queries unseen in train" in format_eval("r", res)
    none_left = evaluate(run, shapes_data[1], horizons=(1,), unseen_in=shapes_data[1], save=False)
    assert none_left["horizons"]["1"]["unseen"] == {"queries": 0}
    assert "queries unseen in train" not in format_eval("r", none_left)
    cubes = collect_gridworld("actionbind/CubesEval-v0", tmp_path / "c.h5", 2, 2, progress=False)["path"]
    with pytest.raises(ActionbindError, match="not splits of one environment"):
        evaluate(run, shapes_data[1], unseen_in=cubes, save=False)


def test_a_library_training_leaves_the_allocator_alone(shapes_data, tmp_path, monkeypatch):
    from actionbind import precision

    monkeypatch.setattr(precision, "_allocator_tuning", None)
    monkeypatch.setenv("ACTIONBIND_MALLOC", "jemalloc")      # tune_cpu_allocator() would raise on this
    run = train_mod.train(tiny_cfg(shapes_data[0], tmp_path, epochs=1, run_name="r"), progress=False)
    assert precision._allocator_tuning is None               # process-wide: the program's entry decides it
    assert json.loads((run / "metadata.json").read_text())["allocator"] == "default"
