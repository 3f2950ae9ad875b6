"""The evaluation driver: ranking at every horizon, slot fit and binding accuracy of a trained run."""


import numpy as np
import pytest
import torch

from dataclasses import replace

from actionbind.config import ModelConfig, TrainConfig
from actionbind.errors import ActionbindError
from actionbind.data.datasets import encode_actions
from actionbind.data.hdf5 import load_episodes
from actionbind.evaluate import evaluate_run
from actionbind.evaluate.gridworld import evaluate
from actionbind.metrics.binding import assign_slots, slot_object_fit
from actionbind.runs import load_model
from actionbind.train import train


@pytest.fixture(scope="module")
def hard_run(shapes_data, tmp_path_factory):
    cfg = TrainConfig(train_data=shapes_data[0], eval_data=shapes_data[1], epochs=1, batch_size=200,
                      precision="fp32", out_dir=str(tmp_path_factory.mktemp("runs")), model=ModelConfig(binding="hard"))
    return train(cfg, preset="shapes-hard", progress=False)


def test_binding_accuracy_matches_the_model_directly(hard_run, shapes_data):
    res = evaluate(hard_run, shapes_data[1], save=False)
    ep = load_episodes(shapes_data[1])
    model, cfg = load_model(hard_run)
    frames = torch.from_numpy(ep.frames).permute(0, 1, 4, 2, 3)              # [E, T+1, 3, 50, 50] uint8
    E, T1 = frames.shape[:2]
    with torch.no_grad():
        z = model.encode(frames.reshape(E * T1, *frames.shape[2:])).reshape(E, T1, 5, 2)
        acts = torch.from_numpy(encode_actions(ep, "position"))             # [E, T, 14]
        alpha = torch.stack([model.attention_weights(z[:, t], acts[:, t]) for t in range(T1 - 1)], 1)
    slot_of_object = assign_slots(slot_object_fit(z.reshape(-1, 5, 2).numpy(),
                                                  ep.extras["positions"].reshape(-1, 5, 2)))
    assert res["slot_fit"]["slot_of_object"] == slot_of_object.tolist()
    chosen = alpha.argmax(-1).numpy()                                        # [E, T]
    expect = (chosen == slot_of_object[ep.actions // 4]).mean()
    assert res["binding"]["accuracy"] == pytest.approx(expect, abs=1e-12)
    r2 = np.asarray(res["slot_fit"]["r2_assigned"])[ep.actions // 4]        # [E, T] fit of the moved object
    tracked = ((chosen == slot_of_object[ep.actions // 4]) & (r2 >= 0.5)).mean()
    assert res["binding"]["tracked_accuracy"] == pytest.approx(tracked, abs=1e-12)
    assert np.asarray(res["binding"]["confusion"]).sum() == E * (T1 - 1)
    assert len(res["sample"]["z"]) == min(256, E * T1)


def test_ranking_fields_and_saved_files(hard_run, shapes_data):
    res = evaluate(hard_run, shapes_data[1], horizons=(1, 2), ks=(1, 3))
    assert set(res["horizons"]) == {"1", "2"} and {"hits@1", "hits@3", "mrr"} <= set(res["horizons"]["1"])
    assert 0 <= res["slot_correlation"] <= 1
    assert (hard_run / "eval.json").exists()


def test_a_library_evaluation_leaves_the_allocator_alone(hard_run, shapes_data, monkeypatch):
    from actionbind import precision

    monkeypatch.setattr(precision, "_allocator_tuning", None)
    monkeypatch.setenv("ACTIONBIND_MALLOC", "jemalloc")     # tune_cpu_allocator() would raise on this
    evaluate(hard_run, shapes_data[1], horizons=(1,), ks=(1,), correlation=False, save=False)
    assert precision._allocator_tuning is None             # process-wide: the program's entry decides it


def test_copy_binding_has_a_slot_fit_but_no_binding(shapes_data, tmp_path):
    cfg = TrainConfig(train_data=shapes_data[0], eval_data=shapes_data[1], epochs=1, batch_size=200,
                      precision="fp32", out_dir=str(tmp_path), model=ModelConfig(binding="copy"))
    res = evaluate_run(train(cfg, progress=False))
    assert "slot_fit" in res and "binding" not in res


def test_evaluate_run_without_eval_data(shapes_data, tmp_path):
    cfg = TrainConfig(train_data=shapes_data[0], epochs=1, batch_size=200, precision="fp32", out_dir=str(tmp_path))
    assert evaluate_run(train(cfg, progress=False)) is None


def test_tensorboard_has_epoch_eval_and_hparams(hard_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    evaluate_run(hard_run)
    ea = EventAccumulator(str(hard_run / "tb"))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    assert {"epoch/loss", "epoch/lr", "epoch/seconds", "epoch/transitions_per_s", "eval/1-step/hits@1",
            "eval/10-step/mrr", "eval/slot_correlation", "eval/binding_accuracy"} <= tags
    import json
    first = json.loads((hard_run / "metrics.jsonl").read_text().splitlines()[0])
    assert ea.Scalars("epoch/loss")[0].value == pytest.approx(first["loss"], rel=1e-6)   # one meaning per name
    hp = EventAccumulator(str(hard_run / "tb" / "hparams"))
    hp.Reload()
    assert "hparam/eval/1-step/hits@1" in hp.Tags()["scalars"]


def test_evaluate_run_passes_every_eval_file(tmp_path, monkeypatch):
    """A pick-and-place run is evaluated on all its demo files at once (Fig. 1 pools the zero-shot tasks); a
    grid-world run takes one file; a config.json of before the tuple (one path string) still loads."""
    import json

    from actionbind import presets, runs
    from actionbind.evaluate import pickplace

    files = [tmp_path / f"demos-{t}.h5" for t in ("wall", "stairs")]
    for f in files:
        f.write_bytes(b"")
    cfg = replace(presets.get(presets.TRAIN, "pickplace-soft-l1", "train"), eval_data=tuple(map(str, files)))
    (tmp_path / "pp").mkdir()
    runs.save_config(tmp_path / "pp", cfg, "pickplace-soft-l1")
    seen = []
    monkeypatch.setattr(pickplace, "evaluate_fwm", lambda run, data, **kw: seen.append(tuple(data)) or {"tasks": {}})
    assert evaluate_run(tmp_path / "pp") == {"tasks": {}} and seen == [tuple(map(str, files))]

    grid = replace(presets.get(presets.TRAIN, "shapes-hard", "train"), eval_data=tuple(map(str, files)))
    (tmp_path / "grid").mkdir()
    runs.save_config(tmp_path / "grid", grid, "shapes-hard")
    with pytest.raises(ActionbindError, match="takes one eval dataset, the config names 2"):
        evaluate_run(tmp_path / "grid")

    old = json.loads((tmp_path / "grid/config.json").read_text())
    old["eval_data"] = str(files[0])
    (tmp_path / "grid/config.json").write_text(json.dumps(old))
    assert runs.load_config(tmp_path / "grid")[0].eval_data == (str(files[0]),)
    assert replace(grid, eval_data="").eval_data == ()


@pytest.fixture(scope="module")
def pong_hard_run(tmp_path_factory):
    pytest.importorskip("ale_py")
    from actionbind import presets
    from actionbind.data.atari import collect_atari

    d = tmp_path_factory.mktemp("pong")
    collect_atari("pong", d, train=12, valid=0, test=8, progress=False)
    cfg = replace(presets.get(presets.TRAIN, "pong-hard", "train"), train_data=str(d / "pong-train.h5"),
                  eval_data=(), epochs=1, batch_size=60, precision="fp32", kernels="eager",
                  out_dir=str(d / "runs"))
    return train(cfg, preset="pong-hard", progress=False), d / "pong-test.h5"


def test_atari_binding_reads_the_objects_from_the_ram(pong_hard_run):
    """Atari: each slot is fitted to the RAM positions of the agent's paddle, the ball and the computer's paddle;
    binding is the share of transitions whose attention argmax is the agent paddle's slot."""
    from actionbind.envs.atari import ram_positions

    run_dir, data = pong_hard_run
    res = evaluate(run_dir, data, save=False)
    ep = load_episodes(data)
    model, cfg = load_model(run_dir)
    frames = torch.from_numpy(ep.frames)                                     # [E, T+2, 3, 50, 50] uint8
    E, T = ep.actions.shape
    obs = torch.cat([frames[:, :-1], frames[:, 1:]], 2)                      # [E, T+1, 6, 50, 50] prev, cur
    with torch.no_grad():
        z = model.encode(obs.reshape(E * (T + 1), 6, 50, 50)).reshape(E, T + 1, 3, 4)
        acts = torch.from_numpy(encode_actions(ep, "onehot"))               # [E, T, 6]
        alpha = torch.stack([model.attention_weights(z[:, t], acts[:, t]) for t in range(T)], 1)
    pos = ram_positions("pong", ep.extras["ram"])                            # [E, T+1, 3, 2]
    r2 = slot_object_fit(z.reshape(-1, 3, 4).numpy(), pos.reshape(-1, 3, 2))
    fit = res["slot_fit"]
    assert fit["objects"] == ["agent paddle", "ball", "computer paddle"]
    assert fit["slot_of_object"] == assign_slots(r2).tolist()
    np.testing.assert_allclose(fit["r2_assigned"], [r2[k, j] for j, k in enumerate(fit["slot_of_object"])],
                               rtol=1e-9)
    agent_slot = fit["slot_of_object"][0]
    assert res["binding"]["accuracy"] == pytest.approx((alpha.argmax(-1) == agent_slot).double().mean().item(),
                                                       abs=1e-12)
    assert np.asarray(res["binding"]["confusion"])[1:].sum() == 0            # every action moves the agent
    # the rank-1 rule beside the run's mask, and the words `actionbind eval` prints
    from actionbind.report.tables import format_eval

    res = evaluate(run_dir, data, save=False, dedup="mask")
    assert "dedup_rank1" in res["horizons"]["1"]
    text = format_eval("pong-hard", res, "pong-hard")
    assert "dedup rank1" in text and "agent paddle" in text and "on the agent's slot" in text
