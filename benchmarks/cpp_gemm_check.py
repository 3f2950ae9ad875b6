"""Is Inductor's AMX GEMM template usable for this project's weight gradients? Correctness and speed, one run.

The weight gradients of the fast training step are long reductions, [512, N] x [N, 512] with N = 5120-25600 rows
(slots, edges, patches), and oneDNN runs them at about half the bf16 peak on these CPUs. Inductor's C++ GEMM
template (``max_autotune`` with the CPP backend) is the one stock way to matmuls with fused epilogues on CPU; it
takes trainable (non-constant) weights only through ``bmm``. With torch 2.13.0 on this project's 2-core Xeon its
bf16 results were wrong for reductions of 8192 rows or more (relative max error above 1), while fp32 was right.

    python benchmarks/cpp_gemm_check.py            # default sizes 4096 6144 8192 10240 20480
    python benchmarks/cpp_gemm_check.py 20480      # one size

Prints, per dtype and reduction length, the template's relative max error against a float64 product and its
time beside oneDNN's ``mm`` on the same operands. A newer torch that prints small errors in bf16 reopens the
fused-epilogue route (docs/performance.md, "The fast paths").
"""

from __future__ import annotations

import sys
import time

import torch


def template_bmm():
    """bmm compiled with only the C++ GEMM template allowed (so the check fails loudly if it cannot be used)."""
    opts = {"max_autotune": True, "max_autotune_gemm_backends": "CPP"}
    return torch.compile(lambda a, b: torch.bmm(a, b), dynamic=False, options=opts)


def seconds(fn, *args, reps: int = 10) -> float:
    fn(*args)
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t)
    return best


def main(sizes: list[int]) -> None:
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"AMX: {torch.cpu._is_amx_tile_supported()}")
    H = 512
    for dtype in (torch.bfloat16, torch.float32):
        for n in sizes:
            torch._dynamo.reset()
            bmm = template_bmm()
            g = torch.Generator().manual_seed(0)
            a = torch.randn(1, H, n, generator=g).to(dtype)     # [1, H, N]: the transposed gradient rows
            b = torch.randn(1, n, H, generator=g).to(dtype)     # [1, N, H]: the layer's input rows
            ref = torch.bmm(a.double(), b.double())
            err = float((bmm(a, b).double() - ref).abs().max() / ref.abs().max())
            t_template = seconds(bmm, a, b)
            t_onednn = seconds(torch.mm, a[0], b[0])
            verdict = "ok" if err < (3e-2 if dtype == torch.bfloat16 else 1e-4) else "WRONG"
            print(f"{str(dtype):15s} N={n:6d}  rel. max error {err:8.1e} {verdict:5s}  "
                  f"template {1e3 * t_template:6.2f} ms"
                  f"  oneDNN mm {1e3 * t_onednn:6.2f} ms", flush=True)


if __name__ == "__main__":
    main([int(x) for x in sys.argv[1:]] or [4096, 6144, 8192, 10240, 20480])
