"""Training a factored world model through the shared loop (train.py): resume, data checks, batches."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from actionbind import presets
from actionbind import train as train_mod
from actionbind.config import FWMConfig
from actionbind.errors import ActionbindError


def tiny(d, model=None, **kw):
    base = presets.get(presets.TRAIN, "pickplace-soft-l2", "train")
    return replace(base, train_data=str(d / "data/train.h5"), eval_data=(), out_dir=str(d / "runs-train"),
                   batch_size=16, device="cpu",
                   model=model or replace(base.model, hidden=32, edge_dim=16, value_dim=16), **kw)


def test_resume_continues_identically(pickplace_tiny):
    cfg = tiny(pickplace_tiny, epochs=2)
    full = train_mod.train(replace(cfg, run_name="full"), preset="pickplace-soft-l2", progress=False)
    part = train_mod.train(replace(cfg, run_name="part"), progress=False, stop_after_epoch=1)
    train_mod.train(None, resume=part, progress=False)
    a, b = load_file(str(full / "last.safetensors")), load_file(str(part / "last.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    losses = [json.loads(x)["loss"] for x in (full / "metrics.jsonl").read_text().splitlines()]
    assert len(losses) == 2 and all(np.isfinite(losses))
    # select_best=False (the presets): model.safetensors holds the last epoch's weights.
    m = load_file(str(full / "model.safetensors"))
    assert all(torch.equal(a[k], m[k]) for k in a)


def test_batches_and_data_checks(pickplace_tiny):
    from actionbind.data.pickplace.datasets import PickPlaceTransitions

    cfg = tiny(pickplace_tiny, max_train_episodes=1)
    data = PickPlaceTransitions.for_training(replace(cfg, model=replace(cfg.model, action_type_bit=True)))
    obs, a, nxt = data.batch(torch.arange(3))
    assert obs.shape == nxt.shape == (3, 6, 14, 18, 18) and a.shape == (3, 3)
    assert (a[:, :2].abs() <= 1).all() and set(a[:, 2].tolist()) <= {0.0, 1.0}
    assert len(data) < 40                                 # only the first episode's transitions
    with pytest.raises(ActionbindError, match="--model.in-channels is 7"):
        train_mod.train(tiny(pickplace_tiny, run_name="bad", model=FWMConfig(in_channels=7)), progress=False)
