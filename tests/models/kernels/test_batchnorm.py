"""The fused BatchNorm + activation kernel against the module pair it replaces (nn.BatchNorm2d, then nn.ReLU or
nn.LeakyReLU), alone and inside the medium and large encoders."""

import pytest
import torch
from torch import nn

from actionbind import kernels
from actionbind.kernels import batchnorm as kbn
from actionbind.models.loss import contrastive_loss
from tests.models.kernels.test_edge import needs_compiler, rel
from tests.models.test_models import batch, make

CL = torch.channels_last


def pair(C, slope, dtype, momentum=0.1, seed=0):
    torch.manual_seed(seed)
    bn = nn.BatchNorm2d(C, momentum=momentum).to(dtype)
    with torch.no_grad():                                   # off the (1, 0) initialisation
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.3, 0.3)
    return bn, (nn.ReLU() if slope == 0.0 else nn.LeakyReLU(slope))


def run_both(x, g, slope, dtype, momentum=0.1, calls=2):
    """Outputs, input / weight / bias gradients and running statistics of the module pair and of the kernel,
    each after ``calls`` training-mode calls on the same input."""
    bn_ref, act = pair(x.shape[1], slope, dtype, momentum)
    bn_fused, _ = pair(x.shape[1], slope, dtype, momentum)
    out = []
    for fused, bn in ((False, bn_ref), (True, bn_fused)):
        for _ in range(calls):
            xi = x.clone().requires_grad_()
            bn.zero_grad()
            y = kbn.batchnorm_act(xi, bn, slope) if fused else act(bn(xi))
            y.backward(g)
        out.append(dict(y=y.detach(), dx=xi.grad, dw=bn.weight.grad, db=bn.bias.grad, rm=bn.running_mean.clone(),
                        rv=bn.running_var.clone(), n=bn.num_batches_tracked.clone(),
                        layout=y.is_contiguous(memory_format=CL)))
    return out


@needs_compiler
@pytest.mark.parametrize("slope", [0.0, 0.01])
@pytest.mark.parametrize("shape", [(4, 8, 6, 6), (3, 5, 7, 5), (1, 3, 7, 11)])   # blocks of 64, 5 and 1 rows
@pytest.mark.parametrize("momentum", [0.1, None])
def test_fused_pair_equals_module_pair_in_fp64(slope, shape, momentum):
    """Same maths: outputs, every gradient and the running statistics (two calls, so the momentum update and
    the cumulative average are both exercised) to 1e-10; the input's mean far from zero (50 against a spread
    of 3) checks the shifted variance."""
    torch.manual_seed(1)
    x = (torch.randn(shape, dtype=torch.float64) * 3 + 50).contiguous(memory_format=CL)
    g = torch.randn(shape, dtype=torch.float64).contiguous(memory_format=CL)
    ref, fused = run_both(x, g, slope, torch.float64, momentum)
    for k in ("y", "dx", "dw", "db", "rm", "rv"):
        torch.testing.assert_close(fused[k], ref[k], rtol=1e-10, atol=1e-10, msg=k)
    assert fused["n"] == ref["n"] == 2 and fused["layout"]


@needs_compiler
@pytest.mark.parametrize("slope", [0.0, 0.01])
def test_fused_pair_under_bf16_autocast_stays_close_to_fp32(slope):
    """bf16 input and output (as a bf16 convolution hands them over), fp32 statistics: within bf16 rounding of
    the fp32 module pair on the same bf16 values."""
    torch.manual_seed(2)
    x = (torch.randn(8, 16, 10, 10) * 2 + 1).to(torch.bfloat16).contiguous(memory_format=CL)
    g = torch.randn(8, 16, 10, 10).to(torch.bfloat16).contiguous(memory_format=CL)
    ref, _ = run_both(x.float(), g.float(), slope, torch.float32, calls=1)
    bn, _ = pair(16, slope, torch.float32)
    xi = x.clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = kbn.batchnorm_act(xi, bn, slope)
    y.backward(g)
    assert y.dtype == xi.grad.dtype == torch.bfloat16 and bn.weight.grad.dtype == torch.float32
    assert rel(y.float(), ref["y"]) < 1e-2 and rel(xi.grad.float(), ref["dx"]) < 2e-2
    assert rel(bn.weight.grad, ref["dw"]) < 1e-3 and rel(bn.bias.grad, ref["db"]) < 1e-3
    torch.testing.assert_close(bn.running_mean, ref["rm"], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(bn.running_var, ref["rv"], rtol=1e-5, atol=1e-6)


def test_block_rows_divide_the_row_count():
    assert kbn.block_rows(256 * 2500) == 64 and kbn.block_rows(105) == 5 and kbn.block_rows(77) == 1
    assert all(M % kbn.block_rows(M) == 0 for M in range(1, 400))


@needs_compiler
@pytest.mark.parametrize("encoder", ["medium", "large"])
def test_encoders_with_the_fused_pairs_equal_the_eager_ones(encoder, monkeypatch):
    """A whole C-SWM loss through the medium / large encoder: compiled kernels (the fused pairs forced on at
    this tiny batch) against eager ones, in fp64 to 1e-10: loss, every gradient, every running statistic. The
    fused path must actually run, once per BatchNorm and per encoder pass."""
    calls = []
    real = kbn.batchnorm_act
    monkeypatch.setattr(kbn, "batchnorm_act", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(kernels, "MIN_BN_ROWS", 0)
    kw = (dict(encoder=encoder, in_channels=6, num_slots=3, embed_dim=4) if encoder == "medium"
          else dict(encoder=encoder))
    out = []
    for mode in ("compiled", "eager"):
        m, cfg = make("hard", torch.float64, **kw)
        m.train()
        kernels.set_kernels(m, mode)
        obs, a, nxt, perm = batch(cfg, B=4, dtype=torch.float64)
        loss, _ = contrastive_loss(m, obs, a, nxt, perm)
        loss.backward()
        out.append((loss.detach(), {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None},
                    {n: b.clone() for n, b in m.named_buffers()}))
    n_bn = 3 if encoder == "large" else 1
    assert len(calls) == 2 * n_bn                           # o_t and o_t+1, each through every pair
    (l0, g0, b0), (l1, g1, b1) = out
    torch.testing.assert_close(l0, l1, rtol=1e-10, atol=1e-12)
    assert g0.keys() == g1.keys() and b0.keys() == b1.keys()
    for n in g0:
        torch.testing.assert_close(g0[n], g1[n], rtol=1e-9, atol=1e-12, msg=n)
    for n in b0:
        torch.testing.assert_close(b0[n], b1[n], rtol=1e-10, atol=1e-12, msg=n)


def test_fused_pairs_stay_off_in_eval_mode_and_small_batches(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("fused path used")
    monkeypatch.setattr(kbn, "batchnorm_act", boom)
    m, cfg = make("copy", torch.float32, encoder="large")
    kernels.set_kernels(m, "compiled")
    obs = batch(cfg, B=2)[0]
    m.train()
    m.encode(obs)                                           # 2 x 50 x 50 rows < MIN_BN_ROWS
    monkeypatch.setattr(kernels, "MIN_BN_ROWS", 0)
    m.eval()
    m.encode(obs)                                           # eval: running statistics, eager
    m.train()
    with torch.no_grad():
        m.encode(obs)                                       # no autograd: not a training step
    with pytest.raises(AssertionError, match="fused path used"):
        m.encode(obs)


def test_cubes_and_atari_training_batches_engage_the_kernels():
    assert kernels.engages(256, 5, patch_encoder=False, bn_pixels=50 * 50)       # Cubes, batch 256
    assert kernels.engages(1024, 3, patch_encoder=False, bn_pixels=50 * 50)      # Atari, batch 1024
    assert not kernels.engages(8, 5, patch_encoder=False, bn_pixels=50 * 50)


def test_only_affine_batchnorms_with_running_statistics_and_relu_kinds_are_fused():
    assert kbn.fusable_slope(nn.BatchNorm2d(4), nn.ReLU()) == 0.0
    assert kbn.fusable_slope(nn.BatchNorm2d(4), nn.LeakyReLU(0.01)) == 0.01
    assert kbn.fusable_slope(nn.BatchNorm2d(4, affine=False), nn.ReLU()) is None
    assert kbn.fusable_slope(nn.BatchNorm2d(4, track_running_stats=False), nn.ReLU()) is None
    assert kbn.fusable_slope(nn.BatchNorm2d(4), nn.Sigmoid()) is None
    assert kbn.fusable_slope(nn.ReLU(), nn.ReLU()) is None
