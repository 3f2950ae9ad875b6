"""The factored model's compiled edge kernel (``kernels/factored.py``) against the eager fast path and the
pairwise reference."""

import pytest
import torch

from actionbind.config import FWMConfig
from actionbind.kinds import spec_for
from actionbind import kernels
from actionbind.models.fwm import FactoredWorldModel, GNNLayer
from actionbind.kernels import factored
from actionbind.models.loss import contrastive_loss
from tests.models.test_fwm import _gnn_outputs, inputs

needs_compiler = pytest.mark.skipif(not kernels.compiled_kernels_available(),
                                    reason="torch.compile cannot build CPU kernels on this machine")


def perturbed_layer(K, edge_actions, soft, dtype=torch.float64, seed=0):
    torch.manual_seed(seed + K)
    layer = GNNLayer(4, 3, 2 if edge_actions else 0, K, hidden=16, edge_dim=12).to(dtype)
    for p in layer.parameters():            # non-trivial LayerNorm affine and biases
        torch.nn.init.normal_(p, std=0.5)
    g = torch.Generator().manual_seed(1)
    y = torch.randn(7, K, 4, generator=g, dtype=dtype)
    a = torch.randn(*((7, 3) if soft else (7, K, 3)), generator=g, dtype=dtype)
    alpha = torch.softmax(torch.randn(7, K, generator=g, dtype=dtype), -1) if soft else None
    e = torch.randn(7, 2, generator=g, dtype=dtype) if edge_actions else None
    return layer, y, a, e, alpha


@needs_compiler
@pytest.mark.parametrize("K", [2, 3, 6])
@pytest.mark.parametrize("edge_actions", [False, True])
@pytest.mark.parametrize("soft", [False, True])
def test_compiled_layer_equals_eager_and_reference_fp64(K, edge_actions, soft, monkeypatch):
    """Output and every gradient (parameters, LayerNorm's included; slots, actions, attention weights) of the
    compiled layer match the eager fast path and the pairwise reference to rounding in fp64."""
    monkeypatch.setattr(kernels, "MIN_FWM_EDGES", 0)
    layer, y, a, e, alpha = perturbed_layer(K, edge_actions, soft)
    o_c, g_c = _gnn_outputs(layer, y, a, e, alpha, "compiled")
    for other in ("eager", "reference"):
        o, g = _gnn_outputs(layer, y, a, e, alpha, other)
        assert (o - o_c).abs().max() < 1e-12 * (1 + o.abs().max()), other
        assert g.keys() == g_c.keys() and {"edge.1.weight", "edge.1.bias", "y"} <= g.keys()
        for n in g:
            assert (g[n] - g_c[n]).abs().max() < 1e-11 * (1 + g[n].abs().max()), (other, n)


@needs_compiler
def test_compiled_layer_under_bf16_matches_eager_bf16(monkeypatch):
    """Under bf16 autocast both paths round the same bf16 receiver and sender products and then work in fp32: the
    compiled layer's output and gradients equal the eager fast path's to fp32 rounding, and its output stays
    within bf16 rounding of the fp32 pairwise reference."""
    monkeypatch.setattr(kernels, "MIN_FWM_EDGES", 0)
    torch.manual_seed(0)
    layer = GNNLayer(8, 2, 0, 6, hidden=64, edge_dim=64)
    g = torch.Generator().manual_seed(2)
    y, a = torch.randn(32, 6, 8, generator=g), torch.randn(32, 6, 2, generator=g)
    kernels.set_kernels(layer, "reference")
    ref32 = layer(y, a).detach()
    runs = {}
    for mode in ("eager", "compiled"):
        kernels.set_kernels(layer, mode)
        layer.zero_grad()
        yy = y.clone().requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = layer(yy, a)
        (out.float() * torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
        runs[mode] = (out.float().detach(), dict({n: p.grad.clone() for n, p in layer.named_parameters()}, y=yy.grad))
    (o_e, g_e), (o_c, g_c) = runs["eager"], runs["compiled"]
    assert (o_c - ref32).abs().max() < 0.02 * ref32.abs().max()
    assert (o_c - o_e).abs().max() < 1e-2 * o_e.abs().max()     # the bf16 output rounding may differ by one ulp
    for n in g_e:
        assert (g_c[n] - g_e[n]).abs().max() < 1e-2 * g_e[n].abs().max(), n


@needs_compiler
@pytest.mark.parametrize("binding", ["copy", "soft"])
def test_compiled_kernels_give_the_same_factored_loss_and_gradients(binding, monkeypatch):
    """The whole slot-mean loss (encoder, L = 2 GNN layers with edge actions) and every parameter's gradient:
    compiled against eager kernels in fp32."""
    monkeypatch.setattr(kernels, "MIN_FWM_EDGES", 0)
    torch.manual_seed(0)
    m = FactoredWorldModel(FWMConfig(binding=binding, layers=2, hidden=32, edge_dim=16, value_dim=24,
                                     edge_actions=True))
    obs, a = inputs(B=6)
    nxt, _ = inputs(B=6, seed=1)
    perm = torch.randperm(6, generator=torch.Generator().manual_seed(0))
    results = []
    for mode in ("eager", "compiled"):
        kernels.set_kernels(m, mode)
        m.zero_grad()
        loss, _ = contrastive_loss(m, obs, a, nxt, perm, mode="slot_mean")
        loss.backward()
        results.append((loss.detach(), {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}))
    (l0, g0), (l1, g1) = results
    assert torch.allclose(l0, l1, rtol=1e-5)
    assert g0.keys() == g1.keys() and "layers.1.edge.1.weight" in g0
    # a conv bias that feeds a BatchNorm has a gradient of zero: both paths give rounding noise, which depends on
    # the thread count, so those are checked to be zero at the scale of the other gradients, not against each other
    cnn = list(m.encoder.cnn)
    before_norm = {f"encoder.cnn.{i}.bias" for i, (a, b) in enumerate(zip(cnn, cnn[1:]))
                   if isinstance(a, torch.nn.Conv2d) and isinstance(b, torch.nn.BatchNorm2d)}
    assert len(before_norm) == 2
    scale = max(float(g.abs().max()) for g in g0.values())
    for n in g0:
        if n in before_norm:
            assert max(float(g0[n].abs().max()), float(g1[n].abs().max())) < 1e-5 * scale, n
        else:
            assert torch.allclose(g0[n], g1[n], rtol=1e-4, atol=1e-6), n


def test_small_batches_and_inference_stay_eager(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("fused path used")
    monkeypatch.setattr(factored.EdgeNormSum, "apply", boom)
    layer, y, a, e, alpha = perturbed_layer(6, False, False, dtype=torch.float32)
    kernels.set_kernels(layer, "compiled")
    yy = y.clone().requires_grad_()
    layer(yy, a)                                                  # 7 * 30 edges < MIN_FWM_EDGES
    monkeypatch.setattr(kernels, "MIN_FWM_EDGES", 0)
    with torch.no_grad():
        layer(yy, a)
    with pytest.raises(AssertionError, match="fused path used"):
        layer(yy, a)


def test_kernels_engage_at_training_batches():
    cfg = FWMConfig()                                             # K = 6: 30 edges a sample
    assert spec_for("fwm").compiled_kernels
    assert kernels.engages_for(cfg, 256) and not kernels.engages_for(cfg, 32)
    assert not kernels.engages_for(FWMConfig(num_slots=1), 4096)
