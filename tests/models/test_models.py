import copy

import pytest
import torch

from actionbind.config import ModelConfig
from actionbind.models.encoders import Encoder
from actionbind.kernels import set_kernels
from actionbind.models.loss import contrastive_loss, energy_norm
from actionbind.models.world_model import WorldModel
from actionbind.precision import autocast


def onehot_batch(B, A, gen):
    a = torch.zeros(B, A)
    a[torch.arange(B), torch.randint(0, A, (B,), generator=gen)] = 1
    return a


def position_batch(B, gen):
    """Random 14-dim position actions [one_hot(row) | one_hot(col) | one_hot(dir)]."""
    a = torch.zeros(B, 14)
    idx = torch.arange(B)
    a[idx, torch.randint(0, 5, (B,), generator=gen)] = 1
    a[idx, 5 + torch.randint(0, 5, (B,), generator=gen)] = 1
    a[idx, 10 + torch.randint(0, 4, (B,), generator=gen)] = 1
    return a


def make(binding, dtype=torch.float32, **kw):
    torch.manual_seed(0)
    cfg = ModelConfig(binding=binding, action_dim=20 if binding == "indexed" else 14, **kw)
    return WorldModel(cfg).to(dtype), cfg


def batch(cfg, B=32, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(B, cfg.in_channels, 50, 50, generator=g, dtype=dtype)
    nxt = torch.rand(B, cfg.in_channels, 50, 50, generator=g, dtype=dtype)
    a = (onehot_batch(B, 20, g) if cfg.binding == "indexed" else position_batch(B, g)).to(dtype)
    return obs, a, nxt, torch.randperm(B, generator=g)


# Parameter counts by formula (docs/protocol.md §C10).
@pytest.mark.parametrize("binding,encoder,count", [
    ("copy", "small", 1_352_329), ("copy", "large", 2_630_697), ("hard", "small", 2_948_233),
    ("hard", "large", 4_226_601), ("soft", "small", 3_203_209), ("soft", "large", 4_481_577)])
def test_parameter_counts(binding, encoder, count):
    m, _ = make(binding, encoder=encoder, keep_unused_value=True)
    assert sum(p.numel() for p in m.parameters()) == count


def test_hard_without_unused_value_mlp():
    m, _ = make("hard")
    assert sum(p.numel() for p in m.parameters()) == 2_948_233 - 534_016


@pytest.mark.parametrize("kind,side", [("small", 5), ("medium", 10), ("large", 50)])
def test_encoder_shapes(kind, side):
    enc = Encoder(kind, 6 if kind == "medium" else 3, 50, num_slots=3, embed_dim=4)
    x = torch.rand(2, 6 if kind == "medium" else 3, 50, 50)
    assert enc.cnn(x).shape == (2, 3, side, side)
    assert enc(x).shape == (2, 3, 4)


def _loss_and_grads(m, data, kernels):
    m.zero_grad()
    set_kernels(m, kernels)
    loss, _ = contrastive_loss(m, *data)
    loss.backward()
    return loss.detach().double(), {n: p.grad.to(torch.float64, copy=True) for n, p in m.named_parameters()
                                   if p.grad is not None}


@pytest.mark.parametrize("binding", ["copy", "indexed", "soft", "hard"])
@pytest.mark.parametrize("B", [32, 128])   # B * K below / above the hidden width: lin3 applied / composed
def test_fast_path_equals_reference_loss_and_gradients(binding, B):
    """The fast structure (patch-matmul first conv, fused GNN, folded Linears) against the reference. In fp64
    the same maths: loss and every gradient to 1e-10. In fp32 neither path is exact: with the hinge and the
    BatchNorm backwards (a mean subtracted from each gradient) the reference's own fp32 gradients are up to
    about 2e-3 of their largest entry away from the fp64 ones (on a 2-core AVX2 host). So each fast fp32
    gradient must be no further from the fp64 gradient than 10x the reference's fp32 error, or 1e-3 of its
    largest entry."""
    m32, cfg = make(binding, torch.float32)
    data32 = batch(cfg, B=B)
    m64 = copy.deepcopy(m32).double()
    data64 = tuple(t.double() if t.is_floating_point() else t for t in data32)
    (l_fast, g_fast), (l_ref, g_ref) = (_loss_and_grads(m64, data64, k) for k in ("eager", "reference"))
    assert torch.allclose(l_fast, l_ref, rtol=1e-10, atol=1e-10)
    assert g_fast.keys() == g_ref.keys() and len(g_ref) > 0
    for n in g_ref:
        scale = g_ref[n].abs().max().clamp_min(1e-3)
        assert (g_fast[n] - g_ref[n]).abs().max() / scale < 5e-9, n
    (l32_fast, g32_fast), (l32_ref, g32_ref) = (_loss_and_grads(m32, data32, k) for k in ("eager", "reference"))
    assert torch.allclose(l32_fast, l_ref, rtol=2e-5, atol=2e-5)
    assert g32_fast.keys() == g_ref.keys()
    for n in g_ref:
        scale = g_ref[n].abs().max().clamp_min(1e-3)
        err_fast = (g32_fast[n] - g_ref[n]).abs().max() / scale
        err_ref = (g32_ref[n] - g_ref[n]).abs().max() / scale
        assert err_fast <= max(10 * err_ref, 1e-3), (n, float(err_fast), float(err_ref))


@pytest.mark.parametrize("encoder", ["medium", "large"])
def test_channels_last_encoders_equal_reference_with_batchnorm_statistics(encoder):
    """The medium and large CNNs run channels-last on the CPU (eager kernels): loss, every gradient and the
    BatchNorm running statistics equal those of the NCHW reference: to 1e-10 in fp64 (the same maths); in
    fp32 the convolutions sum in another order and three BatchNorm backwards (a mean subtracted from each
    gradient) amplify that to about 3e-3 of the first conv's weight gradient, hence 1e-2 there."""
    kw = dict(encoder=encoder)
    if encoder == "medium":
        kw.update(in_channels=6, num_slots=3, embed_dim=4)
    for dtype, tol in ((torch.float64, 1e-10), (torch.float32, 2e-4)):
        out = []
        for mode in ("eager", "reference"):
            m, cfg = make("hard", dtype, **kw)
            m.train()
            set_kernels(m, mode)
            obs, a, nxt, perm = batch(cfg, B=8, dtype=dtype)
            loss, _ = contrastive_loss(m, obs, a, nxt, perm)
            loss.backward()
            if mode == "eager":
                assert m.encoder.cnn[0](obs.contiguous(memory_format=torch.channels_last)).is_contiguous(
                    memory_format=torch.channels_last)
            bn = {n: b.clone() for n, b in m.named_buffers() if "running" in n}
            out.append((loss.detach(), {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}, bn))
        (l0, g0, b0), (l1, g1, b1) = out
        torch.testing.assert_close(l0, l1, rtol=tol, atol=tol)
        assert g0.keys() == g1.keys() and len(g0) > 0 and len(b0) == 2 * (3 if encoder == "large" else 1)
        top = max(g.abs().max() for g in g1.values())    # the conv biases before BatchNorm have zero gradient:
        for n in g0:                                     # their fp32 values are rounding noise of this size
            scale = g1[n].abs().max().clamp_min(1e-3)
            assert (g0[n] - g1[n]).abs().max() < tol * 50 * scale + tol * top, n
        for n in b0:
            torch.testing.assert_close(b0[n], b1[n], rtol=tol, atol=tol)


def test_hard_expectation_equals_explicit_loop_over_slot_choices():
    m, cfg = make("hard", torch.float64)
    obs, a, nxt, _ = batch(cfg, dtype=torch.float64)
    z, z_next = m.encode(obs), m.encode(nxt)
    alpha = m.attention_weights(z, a)
    K = cfg.num_slots
    expected = torch.zeros(len(z), dtype=torch.float64)
    for mslot in range(K):          # action to slot m only, one full GNN pass per choice
        rows = torch.zeros(len(z), K, 14, dtype=torch.float64)
        rows[:, mslot] = a
        pred = z + m.gnn(z, rows)
        expected += alpha[:, mslot] * energy_norm(0.5) * (pred - z_next).pow(2).sum(-1).mean(-1)
    got = m.positive_energy(z, a, z_next, energy_norm(0.5))
    torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-12)


def test_attention_weights_sum_to_one():
    for binding in ("soft", "hard"):
        m, cfg = make(binding)
        obs, a, _, _ = batch(cfg)
        alpha = m.attention_weights(m.encode(obs), a)
        assert alpha.shape == (32, 5) and (alpha >= 0).all()
        torch.testing.assert_close(alpha.sum(-1), torch.ones(32))


def test_hard_inference_uses_argmax_slot_recomputed_each_step():
    m, cfg = make("hard", torch.float64)
    m.eval()
    obs, a, _, _ = batch(cfg, dtype=torch.float64)
    z = m.encode(obs)
    actions = torch.stack([a, a.roll(1, 0), a.roll(2, 0)], 1)      # [B, 3, A]
    expected = z
    for t in range(3):
        mslot = m.attention_weights(expected, actions[:, t]).argmax(-1)
        rows = torch.zeros(len(z), 5, 14, dtype=torch.float64)
        rows[torch.arange(len(z)), mslot] = actions[:, t]
        expected = expected + m.gnn(expected, rows)
    torch.testing.assert_close(m.rollout(z, actions), expected)


def test_copy_baseline_gives_every_slot_the_action():
    m, cfg = make("copy", torch.float64)
    obs, a, _, _ = batch(cfg, dtype=torch.float64)
    z = m.encode(obs)
    rows = a[:, None].expand(-1, 5, -1)
    torch.testing.assert_close(m.step(z, a), z + m.gnn(z, rows))


def test_single_slot_model_has_no_edges():
    m, cfg = make("copy", num_slots=1)
    obs, a, nxt, perm = batch(cfg)
    assert m.gnn.edge is None
    loss, _ = contrastive_loss(m, obs, a, nxt, perm)
    assert torch.isfinite(loss)


@pytest.mark.parametrize("mode", ["per_slot", "slot_mean"])
def test_hinge_modes(mode):
    z = torch.tensor([[[0.0, 0.0], [0.0, 0.0]]])
    zn = torch.tensor([[[0.1, 0.0], [1.0, 0.0]]])
    from actionbind.models.loss import negative_hinge
    got = negative_hinge(z, zn, 2.0, 1.0, mode).item()
    # Per-slot distances 2*0.01 and 2*1.
    want = (0.98 + 0.0) / 2 if mode == "per_slot" else max(0.0, 1 - (0.02 + 2.0) / 2)
    assert got == pytest.approx(want)


def test_bf16_autocast_keeps_embeddings_and_loss_fp32():
    m, cfg = make("hard")
    obs, a, nxt, perm = batch(cfg)
    with autocast(torch.device("cpu"), "bf16"):
        z = m.encode(obs)
        alpha = m.attention_weights(z, a)
        step = m.step(z, a)
        loss, _ = contrastive_loss(m, obs, a, nxt, perm)
    assert z.dtype == alpha.dtype == step.dtype == loss.dtype == torch.float32
    ref, _ = contrastive_loss(m, obs, a, nxt, perm)
    assert abs(loss.item() - ref.item()) < 0.05 * abs(ref.item())


@pytest.mark.parametrize("encoder", ["small", "medium", "large"])
def test_uint8_frames_encode_like_float_frames(encoder):
    """The training loop hands the encoder uint8 frames; they must give the slots of frames / 255."""
    m, cfg = make("hard", encoder=encoder, in_channels=6 if encoder == "medium" else 3)
    g = torch.Generator().manual_seed(3)
    frames = torch.randint(0, 256, (6, cfg.in_channels, 50, 50), generator=g, dtype=torch.uint8)
    for mode in ("eager", "reference"):
        set_kernels(m, mode)
        want = m.encode(frames.float() / 255)
        torch.testing.assert_close(m.encode(frames), want, rtol=1e-5, atol=1e-6)
    set_kernels(m, "eager")
    with torch.autocast("cpu", torch.bfloat16):
        got, want = m.encode(frames), m.encode(frames.float() / 255)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, want, rtol=2e-2, atol=2e-2)


def test_joint_encoding_pass_shares_batchnorm_statistics():
    m, cfg = make("copy")
    m.train()
    obs, a, nxt, perm = batch(cfg)
    nxt = nxt * 0.5                              # o_t+1 batches with other statistics than o_t batches
    bn = m.encoder.cnn[1]
    loss_sep, _ = contrastive_loss(m, obs, a, nxt, perm)
    assert bn.num_batches_tracked.item() == 2    # two passes, two running-statistics updates
    loss_joint, parts = contrastive_loss(m, obs, a, nxt, perm, joint=True)
    assert bn.num_batches_tracked.item() == 3
    z, z_next = m.encode(torch.cat([obs, nxt])).split(len(obs))
    pos = m.positive_energy(z, a, z_next, energy_norm(0.5)).mean()
    torch.testing.assert_close(parts["pos"], pos.detach())
    assert not torch.allclose(loss_sep, loss_joint)
