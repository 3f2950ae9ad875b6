"""Would an FFT convolution make the Atari encoder's 9 x 9 convolution cheaper on a CPU without bf16?

The medium encoder's first layer (6 -> 32 channels, 9 x 9, padding 4, on 50 x 50 frames) holds most of an Atari
training step's FLOPs, and on an fp32-only host it already runs at the matmul rate (docs/performance.md, the
bound on a 2-core AVX2 host). An FFT convolution needs far fewer FLOPs for a 9 x 9 kernel: a spectral product of
6 x 32 per frequency instead of 81 x 6 x 32 per pixel. This script measures whether that wins in time:

- ``direct``: ``F.conv2d`` on channels-last frames (oneDNN), what training runs;
- ``fft N``: ``rfft2`` of the frames zero-padded to N x N (N >= 50 + 4 keeps the cropped output free of
  wrap-around), a batched complex matmul over the frequencies, ``irfft2`` and the crop.

Each is timed forward and backward (the weight and bias gradients; the frames need none), and the FFT path's three
stages alone. Before timing, both paths are checked to agree in fp64. Run from the repository root:

    python benchmarks/fft_conv.py [--batch 1024] [--sizes 54 64] [--reps 3]

A measurement script, not a test: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse

import torch
from torch.nn import functional as F

from actionbind.bench import time_interleaved

IN, OUT, KERNEL, PAD, SIDE = 6, 32, 9, 4, 50   # the medium encoder's first convolution on Atari frames


def spectra(t: torch.Tensor, size: int) -> torch.Tensor:
    """rfft2 of [N, C, h, w] zero-padded to ``size`` x ``size``, flattened over the frequencies: [N, C, F]."""
    return torch.fft.rfft2(t, s=(size, size)).flatten(2)


def product(xf: torch.Tensor, wf: torch.Tensor) -> torch.Tensor:
    """Spectral product of frames [B, C, F] and kernels [O, C, F], summed over C: [B, O, F]."""
    return torch.bmm(xf.permute(2, 0, 1), wf.permute(2, 1, 0)).permute(1, 2, 0)    # [F, B, O] -> [B, O, F]


def maps(yf: torch.Tensor, size: int, side: int) -> torch.Tensor:
    """Output maps [B, O, side, side] from their spectra [B, O, F]: irfft2 and the crop."""
    y = torch.fft.irfft2(yf.reshape(*yf.shape[:2], size, size // 2 + 1), s=(size, size))   # [B, O, size, size]
    return y[..., PAD:PAD + side, PAD:PAD + side]


def fft_conv2d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, size: int) -> torch.Tensor:
    """``F.conv2d(x, weight, bias, padding=PAD)`` for square frames, computed with FFTs of ``size`` x ``size``."""
    yf = product(spectra(x, size), spectra(weight.flip(-1, -2), size))              # [B, O, F]
    return maps(yf, size, x.shape[-1]) + bias[:, None, None]                          # [B, O, H, W]


def check(sizes: list[int]) -> float:
    """Largest fp64 difference between the direct and FFT paths (outputs and weight gradients) over ``sizes``."""
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(3, IN, SIDE, SIDE, dtype=torch.float64, generator=gen)
    w = torch.randn(OUT, IN, KERNEL, KERNEL, dtype=torch.float64, generator=gen, requires_grad=True)
    b = torch.randn(OUT, dtype=torch.float64, generator=gen, requires_grad=True)
    g = torch.randn(3, OUT, SIDE, SIDE, dtype=torch.float64, generator=gen)
    ref = F.conv2d(x, w, b, padding=PAD)
    ref_dw, = torch.autograd.grad(ref, w, g)
    worst = 0.0
    for size in sizes:
        y = fft_conv2d(x, w, b, size)
        dw, = torch.autograd.grad(y, w, g)
        worst = max(worst, (y - ref).abs().max().item(), (dw - ref_dw).abs().max().item() / ref_dw.abs().max().item())
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=1024, help="frames per pass (an Atari step encodes two such)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[54, 64], help="FFT sizes, each >= 54")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    if min(args.sizes) < SIDE + PAD:
        ap.error(f"--sizes: each FFT size must be at least {SIDE + PAD} (smaller ones cannot hold the cropped output)")
    err = check(args.sizes)
    if err > 1e-9:
        raise SystemExit(f"fft_conv2d disagrees with F.conv2d in fp64 (largest difference {err:.2e})")
    print(f"fp64 check: FFT and direct agree to {err:.1e}; {torch.get_num_threads()} threads, batch {args.batch}")

    x = torch.rand(args.batch, IN, SIDE, SIDE)
    x_nhwc = x.contiguous(memory_format=torch.channels_last)
    w = torch.randn(OUT, IN, KERNEL, KERNEL, requires_grad=True)
    b = torch.randn(OUT, requires_grad=True)
    paths = {"direct": lambda: F.conv2d(x_nhwc, w, b, padding=PAD)}
    paths.update({f"fft {n}": (lambda n=n: fft_conv2d(x, w, b, n)) for n in args.sizes})

    fwd = time_interleaved(paths, {k: args.reps for k in paths})
    both = time_interleaved({k: (lambda f=f: f().sum().backward()) for k, f in paths.items()},
                            {k: args.reps for k in paths})
    flops = 2 * args.batch * SIDE * SIDE * OUT * IN * KERNEL * KERNEL
    print(f"\nforward {flops / 1e9:.1f} GFLOP as a direct convolution; backward (weight gradient) the same")
    print("| path | forward ms | backward ms | forward + backward ms | time over direct |")
    print("|---|---|---|---|---|")
    for k in paths:
        print(f"| {k} | {1e3 * fwd[k]:.0f} | {1e3 * (both[k] - fwd[k]):.0f} | {1e3 * both[k]:.0f} | "
              f"{both[k] / both['direct']:.2f}x |")

    print("\nFFT stages alone (forward):")
    print("| size | rfft2 of the frames ms | spectral product ms | irfft2 + crop ms |")
    print("|---|---|---|---|")
    for n in args.sizes:
        xf = spectra(x, n)                                                                       # [B, C, F]
        wf = spectra(w.detach().flip(-1, -2), n)                                                 # [O, C, F]
        yf = product(xf, wf).contiguous()                                                        # [B, O, F]
        t = time_interleaved({"rfft2": lambda: spectra(x, n), "product": lambda: product(xf, wf).contiguous(),
                              "irfft2": lambda: maps(yf, n, SIDE).contiguous()},
                             {"rfft2": args.reps, "product": args.reps, "irfft2": args.reps})
        print(f"| {n} | {1e3 * t['rfft2']:.0f} | {1e3 * t['product']:.0f} | {1e3 * t['irfft2']:.0f} |")


if __name__ == "__main__":
    main()
