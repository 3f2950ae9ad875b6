"""The compiled MLP blocks (hidden, tail, dot) against the eager modules they replace."""

import pytest
import torch

from actionbind import kernels as switch
from actionbind.kernels import mlp as kmlp
from actionbind.models.layers import MLP
from tests.models.kernels.test_edge import needs_compiler, perturbed_gnn, rel


@needs_compiler
@pytest.mark.parametrize("autocast", [False, True])
def test_compiled_mlp_hidden_matches_eager(autocast, monkeypatch):
    monkeypatch.setattr(switch, "MIN_MLP_ROWS", 0)
    torch.manual_seed(0)
    net = MLP(*perturbed_gnn(2, H=96).node)                 # a C-SWM mlp with trained-looking LayerNorm
    pre = torch.randn(6, 5, 96, requires_grad=True)
    w = torch.randn(6, 5, 96)
    out = []
    for kernels in ("eager", "compiled"):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            h = kmlp.mlp_hidden(net, pre, kernels, full=True)
        assert h.dtype == torch.float32 and h.shape == (6, 5, 96)
        grads = torch.autograd.grad((h * w).sum(), [pre] + list(net[2:4].parameters()))
        out.append((h, grads))
    (h0, g0), (h1, g1) = out
    tol = 3e-2 if autocast else 1e-5
    assert rel(h1, h0) < tol
    for a, b in zip(g1, g0):
        assert rel(a, b) < (1e-1 if autocast else 1e-4)


@needs_compiler
@pytest.mark.parametrize("autocast", [False, True])
@pytest.mark.parametrize("B", [6, 7])                           # 30 rows: blocks of 2; 35 rows: blocks of 1
def test_compiled_mlp_tail_matches_eager(autocast, B, monkeypatch):
    monkeypatch.setattr(switch, "MIN_MLP_ROWS", 0)
    torch.manual_seed(0)
    net = MLP(*perturbed_gnn(2, H=96).node)                 # ends in a D = 2 Linear: the fused tail
    pre = torch.randn(B, 5, 96, requires_grad=True)
    w = torch.randn(B, 5, 2)
    out = []
    for kernels in ("eager", "compiled"):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            y = kmlp.mlp_tail(net, pre, kernels)
        assert y.dtype == torch.float32 and y.shape == (B, 5, 2)
        grads = torch.autograd.grad((y * w).sum(), [pre] + list(net[2:].parameters()))
        out.append((y, grads))
    (y0, g0), (y1, g1) = out
    assert rel(y1, y0) < (3e-2 if autocast else 1e-5)
    for a, b in zip(g1, g0):
        assert rel(a, b) < (1e-1 if autocast else 1e-4)


@needs_compiler
@pytest.mark.parametrize("autocast", [False, True])
def test_compiled_mlp_dot_matches_eager(autocast, monkeypatch):
    monkeypatch.setattr(switch, "MIN_MLP_ROWS", 0)
    torch.manual_seed(0)
    net = MLP(*perturbed_gnn(2, H=96).edge)                # any C-SWM mlp: only its hidden block is used
    pre = torch.randn(7, 5, 96, requires_grad=True)
    q = torch.randn(7, 96, requires_grad=True)
    w = torch.randn(7, 5)
    out = []
    for kernels in ("eager", "compiled"):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            y = kmlp.mlp_dot(net, pre, q, kernels)
        assert y.dtype == torch.float32 and y.shape == (7, 5)
        grads = torch.autograd.grad((y * w).sum(), [pre, q] + list(net[2:4].parameters()))
        out.append((y, grads))
    (y0, g0), (y1, g1) = out
    assert rel(y1, y0) < (3e-2 if autocast else 1e-5)
    for a, b in zip(g1, g0):
        assert rel(a, b) < (1e-1 if autocast else 1e-4)


def test_wide_mlp_tail_uses_the_hidden_kernel(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("fused tail used")
    monkeypatch.setattr(switch, "MIN_MLP_ROWS", 0)
    monkeypatch.setattr(kmlp.MLPTail, "apply", boom)
    calls = []
    monkeypatch.setattr(kmlp, "mlp_hidden", lambda *a, **k: calls.append(1) or torch.zeros(3, 64))
    net = MLP(*perturbed_gnn(2, H=64).edge)                # ends in a 64-wide Linear
    y = kmlp.mlp_tail(net, torch.randn(3, 64, requires_grad=True), "compiled")
    assert calls and y.shape == (3, 64)
