"""The compiled edge kernels, the kernel switch and the folded attention keys against the eager paths they
replace (the MLP kernels: test_mlp.py)."""

import pytest
import torch

from actionbind.config import ModelConfig
from actionbind.errors import ActionbindError
from actionbind import kernels
from actionbind.kernels import cswm as kcswm, edge, mlp as kmlp
from actionbind.models.attention import ActionAttention
from actionbind.models.gnn import TransitionGNN
from actionbind.models.loss import contrastive_loss
from actionbind.models.world_model import WorldModel
from tests.models.test_models import batch

needs_compiler = pytest.mark.skipif(not kernels.compiled_kernels_available(),
                                    reason="torch.compile cannot build CPU kernels on this machine")


def perturbed_gnn(K, D=2, H=64, seed=0):
    torch.manual_seed(seed)
    g = TransitionGNN(D, 14, K, H)
    with torch.no_grad():  # move LayerNorm off its (1, 0) initialisation so its gradients are exercised
        for p in g.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return g


def edge_sum_and_grads(g, z, kernels, autocast=False):
    g.kernels = kernels
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        out = kcswm.edge_hidden_sum(g, z)                        # [B, K, H]
    w = torch.randn(out.shape, generator=torch.Generator().manual_seed(1))
    params = list(g.edge[:4].parameters())                       # the last edge Linear is applied outside
    grads = torch.autograd.grad((out.float() * w).sum(), [z] + params)
    return out.float(), grads


def rel(a, b):
    return float((a - b).detach().abs().max() / b.detach().abs().max().clamp_min(1e-12))


@needs_compiler
@pytest.mark.parametrize("K", [2, 3, 5])
def test_compiled_edge_sum_matches_eager_fp32(K, monkeypatch):
    monkeypatch.setattr(kernels, "MIN_EDGES", 0)
    g = perturbed_gnn(K)
    z = torch.randn(7, K, 2, requires_grad=True)
    ref, ref_grads = edge_sum_and_grads(g, z, "eager")
    out, grads = edge_sum_and_grads(g, z, "compiled")
    assert rel(out, ref) < 1e-5
    for a, b in zip(grads, ref_grads):
        assert rel(a, b) < 1e-4


@needs_compiler
def test_compiled_edge_sum_under_bf16_stays_close_to_fp32(monkeypatch):
    monkeypatch.setattr(kernels, "MIN_EDGES", 0)
    g = perturbed_gnn(5, H=128)
    z = torch.randn(16, 5, 2, requires_grad=True)
    ref, ref_grads = edge_sum_and_grads(g, z, "eager")
    out, grads = edge_sum_and_grads(g, z, "compiled", autocast=True)
    assert rel(out, ref) < 2e-2
    for a, b in zip(grads, ref_grads):
        assert rel(a, b) < 1e-1


def compile_everything(monkeypatch):
    for name in ("MIN_EDGES", "MIN_MLP_ROWS", "MIN_PATCH_BATCH"):
        monkeypatch.setattr(kernels, name, 0)


@needs_compiler
@pytest.mark.parametrize("uint8", [False, True])
def test_compiled_kernels_give_the_same_hard_attention_loss_and_gradients(uint8, monkeypatch):
    compile_everything(monkeypatch)
    torch.manual_seed(0)
    cfg = ModelConfig(binding="hard", hidden=64)
    model = WorldModel(cfg)
    obs, a, nxt, perm = batch(cfg, B=12)
    if uint8:
        obs, nxt = (obs * 255).to(torch.uint8), (nxt * 255).to(torch.uint8)
    results = []
    for mode in ("eager", "compiled"):
        kernels.set_kernels(model, mode)
        model.zero_grad()
        loss, _ = contrastive_loss(model, obs, a, nxt, perm)
        loss.backward()
        results.append((loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}))
    (l0, g0), (l1, g1) = results
    assert torch.allclose(l0, l1, rtol=1e-6)
    assert g0.keys() == g1.keys()
    for n in g0:
        assert torch.allclose(g0[n], g1[n], rtol=1e-4, atol=1e-7), n


@needs_compiler
@pytest.mark.parametrize("dtype", [torch.float32, torch.uint8])
def test_compiled_patch_gather_matches_eager(dtype):
    x = torch.randint(0, 256, (3, 2, 20, 30)).to(dtype)
    ref = x.reshape(3, 2, 2, 10, 3, 10).permute(0, 2, 4, 1, 3, 5).reshape(3, 2, 3, 200).to(torch.bfloat16)
    out = edge.patches(x, 10, torch.bfloat16)
    assert out.shape == (3, 2, 3, 200) and out.is_contiguous()
    assert torch.equal(out, ref)


@needs_compiler
def test_compiled_kernels_have_their_own_recompile_limit(monkeypatch):
    # conftest makes Dynamo raise instead of silently running eager past the limit; the default limit (8)
    # would allow two shapes, so raising here shows that compiled()'s own limit is the one in force.
    def double(x):
        return x * 2

    kernel = kernels.compiled(double)
    monkeypatch.setattr(kernels, "RECOMPILE_LIMIT", 1)
    assert torch.equal(kernel(torch.ones(3)), torch.full((3,), 2.0))
    with pytest.raises(Exception, match="recompile_limit|RecompileLimit|cache_size_limit|CacheLimit"):
        kernel(torch.ones(4))
    monkeypatch.setattr(kernels, "RECOMPILE_LIMIT", 64)
    assert kernels.RECOMPILE_LIMIT > getattr(torch._dynamo.config, kernels._LIMIT)
    assert torch.equal(kernel(torch.ones(4)), torch.full((4,), 2.0))


def test_small_batches_and_inference_stay_eager(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("fused path used")
    monkeypatch.setattr(edge.EdgeHiddenSum, "apply", boom)
    monkeypatch.setattr(kmlp.MLPHidden, "apply", boom)
    monkeypatch.setattr(kmlp.MLPTail, "apply", boom)
    monkeypatch.setattr(kmlp.MLPDot, "apply", boom)
    g = perturbed_gnn(5)
    g.kernels = "compiled"
    z = torch.randn(4, 5, 2, requires_grad=True)                 # 80 edges < MIN_EDGES
    kcswm.edge_hidden_sum(g, z)
    kcswm.node_out(g, torch.randn(4, 5, 64, requires_grad=True))  # 20 rows < MIN_MLP_ROWS
    monkeypatch.setattr(kernels, "MIN_EDGES", 0)
    with torch.no_grad():
        kcswm.edge_hidden_sum(g, z)
    with pytest.raises(AssertionError, match="fused path used"):
        kcswm.edge_hidden_sum(g, z)


def test_resolve_kernels(monkeypatch):
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert kernels.resolve_kernels("eager", cpu) == "eager"
    assert kernels.resolve_kernels("auto", cuda) == "eager"
    with pytest.raises(ActionbindError, match="kernels must be"):
        kernels.resolve_kernels("fast", cpu)
    with pytest.raises(ActionbindError, match="for CPU training"):
        kernels.resolve_kernels("compiled", cuda)
    monkeypatch.setattr(kernels, "compiled_kernels_available", lambda: False)
    assert kernels.resolve_kernels("auto", cpu) == "eager"
    with pytest.raises(ActionbindError, match="C\\+\\+ compiler"):
        kernels.resolve_kernels("compiled", cpu)
    monkeypatch.setattr(kernels, "compiled_kernels_available", lambda: True)
    assert kernels.resolve_kernels("auto", cpu) == "compiled"


def test_set_kernels_reaches_every_fused_module():
    model = WorldModel(ModelConfig(binding="soft", hidden=32))
    kernels.set_kernels(model, "compiled")
    assert model.gnn.kernels == model.encoder.kernels == model.attention.kernels == "compiled"
    kernels.set_kernels(model, "eager")
    assert model.gnn.kernels == model.encoder.kernels == model.attention.kernels == "eager"


def test_shift_layout_lists_every_ordered_pair_once():
    for K in (2, 3, 5, 7):
        send = edge.shift_senders(K).view(K - 1, K)
        pairs = {(int(i), int(send[s, i])) for s in range(K - 1) for i in range(K)}
        assert pairs == {(i, j) for i in range(K) for j in range(K) if i != j}


def test_folded_attention_keys_match_the_explicit_keys():
    torch.manual_seed(0)
    att = ActionAttention(2, 14, hidden=64, key_dim=48)
    with torch.no_grad():
        for p in att.parameters():
            p.add_(0.1 * torch.randn_like(p))
    z = torch.randn(9, 5, 2, requires_grad=True)
    a = torch.randn(9, 14)
    w = torch.randn(9, 5)
    out = []
    for mode in ("reference", "eager"):
        att.kernels = mode
        alpha = att.weights(z, a)
        grads = torch.autograd.grad((alpha * w).sum(), [z] + list(att.parameters()), allow_unused=True)
        out.append((alpha, grads))
    (a0, g0), (a1, g1) = out
    assert torch.allclose(a0, a1, atol=1e-6)
    for x, y in zip(g0, g1):
        if x is None or y is None:
            assert x is None and y is None or float((x if x is not None else y).abs().max()) < 1e-6
            continue
        assert torch.allclose(x, y, rtol=1e-4, atol=1e-6)
