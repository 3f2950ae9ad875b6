"""How much of a fast Shapes training step its matmuls take, and how fast the same calls run on their own.

Times, in one process and in alternation, the reference and the fast training step (batch 1024, the automatic
precision and kernels), then records every mm/addmm/bmm call of one fast step: their total time inside the step,
and the sum of each call repeated alone on copies of its inputs (median of 7), split into calls whose reduction
runs over the batch rows (weight gradients: K >= 4096) and the rest. Run from the repository root:

    python benchmarks/matmul_share.py [copy|soft|hard]

A measurement script, not a test: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import statistics
import sys
import time

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from actionbind.bench import time_interleaved, train_step_closure
from actionbind.config import ModelConfig
from actionbind.kernels import resolve_kernels
from actionbind.precision import resolve_precision, tune_cpu_allocator

MATMULS = ("mm", "addmm", "bmm")


class RecordMatmuls(TorchDispatchMode):
    """Runs every op; for matmuls also keeps (op, copied inputs, seconds inside the step)."""

    def __init__(self):
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func.__name__.split(".")[0] not in MATMULS:
            return func(*args, **kwargs)
        t = time.perf_counter()
        out = func(*args, **kwargs)
        sec = time.perf_counter() - t
        self.calls.append((func, [a.clone() if isinstance(a, torch.Tensor) else a for a in args], kwargs, sec))
        return out


def main(binding: str = "hard") -> None:
    tune_cpu_allocator()
    cpu = torch.device("cpu")
    precision, kernels = resolve_precision("auto", cpu), resolve_kernels("auto", cpu)
    cfg = ModelConfig(binding=binding)
    fast, _ = train_step_closure(cfg, 1024, precision, kernels)
    ref, _ = train_step_closure(cfg, 1024, "fp32", "reference")
    secs = time_interleaved({"reference": ref, "fast": fast}, {"reference": 3, "fast": 6})
    rec = RecordMatmuls()
    with rec:
        fast()
    totals: dict[str, list[float]] = {}                          # kind -> [GFLOP, s inside, s alone]
    for func, args, kwargs, sec in rec.calls:
        func(*args, **kwargs)
        runs = []
        for _ in range(7):
            t = time.perf_counter()
            func(*args, **kwargs)
            runs.append(time.perf_counter() - t)
        a, b = [x for x in args if isinstance(x, torch.Tensor)][-2:]
        kind = "long reduction" if a.shape[-1] >= 4096 else "short reduction"  # weight gradients: K = rows
        row = totals.setdefault(kind, [0.0, 0.0, 0.0])
        row[0] += 2 * a.numel() * b.shape[-1] / 1e9
        row[1] += sec
        row[2] += statistics.median(runs)
    inside, alone = sum(r[1] for r in totals.values()), sum(r[2] for r in totals.values())
    print(f"{binding}, {precision}, {kernels} kernels: reference {1000 * secs['reference']:.0f} ms/step, fast "
          f"{1000 * secs['fast']:.0f} ms/step ({secs['reference'] / secs['fast']:.1f}x; 25x needs "
          f"{40 * secs['reference']:.0f} ms)")
    print(f"{len(rec.calls)} matmul calls: {1000 * inside:.0f} ms inside the step, {1000 * alone:.0f} ms each alone")
    for kind, (gflop, sec_in, sec_alone) in sorted(totals.items()):
        print(f"  {kind:15s} (K {'>=' if kind.startswith('long') else '<'} 4096): {gflop:5.1f} GFLOP, "
              f"{1000 * sec_in:5.1f} ms inside ({gflop / sec_in:5.0f} GFLOP/s), "
              f"{1000 * sec_alone:5.1f} ms alone ({gflop / sec_alone:5.0f} GFLOP/s)")


if __name__ == "__main__":
    main(*sys.argv[1:2])
