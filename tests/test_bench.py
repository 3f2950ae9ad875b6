"""The benchmark's building blocks (the end-to-end run is the CLI smoke test in test_cli.py)."""

import numpy as np
import pytest
import torch

from actionbind.bench import BenchConfig, matmul_peak, run_bench, speedups, train_step_closure
from actionbind.config import ModelConfig
from actionbind.errors import ActionbindError


def test_train_step_closure_trains_on_the_requested_device():
    cfg = ModelConfig(binding="hard", hidden=32)
    step, flops = train_step_closure(cfg, 8, "fp32", "eager", device=torch.device("cpu"))
    assert flops > 0
    before = {n: p.detach().clone() for n, p in step.model.named_parameters()}
    step()                                                     # forward, backward and an Adam update
    assert all(p.device.type == "cpu" for p in step.model.parameters())
    moved = [n for n, p in step.model.named_parameters() if not torch.equal(p, before[n])]
    assert "gnn.node.0.weight" in moved and "attention.key.0.weight" in moved


def test_reference_and_fast_steps_count_different_flops():
    cfg = ModelConfig(binding="hard", hidden=32)
    _, fast = train_step_closure(cfg, 8, "fp32", "eager")
    _, ref = train_step_closure(cfg, 8, "fp32", "reference")
    assert ref > fast  # the reference runs K full GNN passes


def test_matmul_peak_is_flops_over_the_fastest_repeat(monkeypatch):
    import actionbind.bench as bench

    ticks = iter([0.0, 0.5, 10.0, 10.25, 20.0, 20.4])           # three repeats: 0.5 s, 0.25 s, 0.4 s
    monkeypatch.setattr(bench.time, "perf_counter", lambda: next(ticks))
    rate = matmul_peak(torch.float32, torch.device("cpu"), reps=3)
    assert rate == pytest.approx(2 * 2048 ** 3 / 0.25)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error where CUDA is missing")
def test_cuda_bench_without_cuda_is_a_clear_error():
    with pytest.raises(ActionbindError, match="CUDA is not available"):
        run_bench(BenchConfig(device="cuda", eval_episodes=0, cubes_frames=0))


def test_speedups_pair_each_fast_row_with_its_reference():
    row = dict(model="hard", encoder="small")
    rows = [dict(row, path="reference", precision="fp32", kernels="reference", ms_per_step=1000.0),
            dict(row, path="fast", precision="bf16", kernels="compiled", ms_per_step=50.0),
            dict(row, path="fast", precision="bf16", kernels="eager", ms_per_step=100.0)]
    out = {(s["precision"], s["kernels"]): s for s in speedups(rows)}
    assert out[("bf16", "compiled")]["speedup_over_fp32_reference"] == pytest.approx(20.0)
    assert out[("bf16", "compiled")]["speedup_over_eager_kernels"] == pytest.approx(2.0)
    assert out[("bf16", "eager")]["speedup_over_fp32_reference"] == pytest.approx(10.0)
    assert "speedup_over_eager_kernels" not in out[("bf16", "eager")]


@pytest.mark.parametrize("slots", [3, 5])
def test_medium_encoder_step_is_the_atari_model(slots):
    """The medium (Atari) rows train the Atari presets' model: 6 x 50 x 50 frame pairs, K slots, D = 4 and
    one-hot actions of 6."""
    from actionbind.bench import label, model_config
    from actionbind.bench_kinds import cswm_batch

    cfg = model_config("medium", "hard", slots)
    assert (cfg.encoder, cfg.in_channels, cfg.num_slots, cfg.embed_dim, cfg.action_dim) == ("medium", 6, slots, 4, 6)
    obs, a, nxt, _ = cswm_batch(cfg, 8)
    assert obs.shape == nxt.shape == (8, 6, 50, 50) and obs.dtype == torch.uint8
    assert torch.equal(a.sum(1), torch.ones(8)) and a.shape == (8, 6)
    step, flops = train_step_closure(cfg, 8, "fp32", "eager")
    before = [p.detach().clone() for p in step.model.parameters()]
    step()
    assert flops > 0 and any(not torch.equal(p, q) for p, q in zip(step.model.parameters(), before))
    assert label({"encoder": "medium", "slots": slots}).strip() == f"medium-K{slots}"


def test_fwm_rows_per_depth_pair_with_their_own_reference():
    """``fwm_layers`` times the factored model at each GNN depth; rows are labelled and paired by depth, and the
    fast step counts fewer FLOPs than the reference (edge Linears off the K(K-1) edges, the value per sample)."""
    from actionbind.bench import bench_training, label, model_config

    assert model_config("fwm", "soft", layers=3).layers == 3
    cfg = BenchConfig(models=("soft",), encoders=("fwm",), fwm_layers=(1, 2), large_batch=2, steps=1,
                      reference_steps=1, precision="fp32", kernels="eager")
    rows = bench_training(cfg, "fp32")
    assert sorted((r["layers"], r["path"]) for r in rows) == [(1, "fast"), (1, "reference"), (2, "fast"),
                                                              (2, "reference")]
    assert {label(r).strip() for r in rows} == {"fwm-L1", "fwm-L2"}
    by = {(r["layers"], r["path"]): r["flops_per_step"] for r in rows}
    assert by[(2, "fast")] > by[(1, "fast")] and by[(2, "reference")] > by[(2, "fast")]
    assert sorted(s["layers"] for s in speedups(rows)) == [1, 2]


def test_fwm_batch_has_the_training_layout():
    """The bench feeds the factored model channels-last views, as ``factored_batch`` builds them in training."""
    from actionbind.bench_kinds import fwm_batch
    from actionbind.config import FWMConfig
    from actionbind.data.pickplace.datasets import factored_batch
    from actionbind.envs.pickplace.observe import coord_table

    cfg = FWMConfig()
    obs, a, nxt, perm = fwm_batch(cfg, 3)
    crops = torch.zeros(3, 6, 2, 3, 18, 18, dtype=torch.uint8)
    boxes = torch.tensor([0, 18, 0, 18]).expand(3, 6, 2, 4)
    train = factored_batch(crops, boxes, torch.zeros(3, 6, dtype=torch.bool), torch.from_numpy(np.array(coord_table())))
    assert obs.shape == nxt.shape == train.shape and a.shape == (3, cfg.action_dim) and sorted(perm) == [0, 1, 2]
    assert obs.stride() == nxt.stride() == train.stride()
