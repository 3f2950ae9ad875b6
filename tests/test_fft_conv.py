"""``benchmarks/fft_conv.py``: its FFT convolution is the Atari encoder's first convolution, and its own check
(which guards every timing it prints) notices a wrong one."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch
from torch.nn import functional as F

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "fft_conv.py"


def _load():
    spec = importlib.util.spec_from_file_location("fft_conv", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fft_conv_matches_conv2d_and_its_gradients():
    fc = _load()
    gen = torch.Generator().manual_seed(3)
    x = torch.rand(2, fc.IN, fc.SIDE, fc.SIDE, dtype=torch.float64, generator=gen)
    w = torch.randn(fc.OUT, fc.IN, fc.KERNEL, fc.KERNEL, dtype=torch.float64, generator=gen, requires_grad=True)
    b = torch.randn(fc.OUT, dtype=torch.float64, generator=gen, requires_grad=True)
    ref = F.conv2d(x, w, b, padding=fc.PAD)
    ref_grads = torch.autograd.grad(ref.square().sum(), (w, b))
    for size in (54, 60):
        y = fc.fft_conv2d(x, w, b, size)
        assert y.shape == ref.shape
        torch.testing.assert_close(y, ref, rtol=0, atol=1e-10)
        for g, r in zip(torch.autograd.grad(y.square().sum(), (w, b)), ref_grads):
            torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-8)


def test_check_catches_a_wrong_fft_conv(monkeypatch):
    fc = _load()
    assert fc.check([54, 64]) < 1e-9
    right = fc.fft_conv2d
    monkeypatch.setattr(fc, "fft_conv2d", lambda x, w, b, n: right(x, w.flip(-1, -2), b, n))   # a convolution, not
    assert fc.check([54]) > 1e-3                                                            # a cross-correlation
