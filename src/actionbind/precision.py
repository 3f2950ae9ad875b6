"""Device and numeric precision: detect what the hardware does fast, never assume it.

``auto`` picks bf16 autocast on CPUs with AMX or AVX512-BF16 (measured here: ~6x the fp32 matmul rate),
bf16 AMP on CUDA GPUs that support it (fp16 with a gradient scaler otherwise), and fp32 elsewhere. Only the
matmuls and convolutions run in reduced precision: slot embeddings, GNN outputs, attention weights, energies
and the loss stay fp32 (the models cast at those points), which a measured caution requires
(docs/performance.md; docs/protocol.md §C8).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import platform
import sys

import torch

from actionbind.errors import ActionbindError


def resolve_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ActionbindError(f"device {name!r} requested but CUDA is not available")
    return torch.device(name)


def cpu_features() -> dict[str, bool | str]:
    cpu = torch.cpu
    feats: dict[str, bool | str] = {"capability": torch.backends.cpu.get_cpu_capability()}
    for name in ("amx_tile", "avx512_bf16", "avx512", "avx2"):
        fn = getattr(cpu, f"_is_{name}_supported", None)
        feats[name] = bool(fn()) if fn else False
    return feats


def cpu_model(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The CPU's model name (``cpuinfo`` on Linux, else the platform's processor string, else "unknown")."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def fast_bf16_cpu() -> bool:
    f = cpu_features()
    return bool(f["amx_tile"] or f["avx512_bf16"])


def resolve_precision(requested: str, device: torch.device) -> str:
    """The precision actually used: fp32, bf16 or fp16."""
    if requested not in ("auto", "fp32", "bf16", "fp16"):
        raise ActionbindError(f"precision must be auto, fp32, bf16 or fp16, got {requested!r}")
    if requested != "auto":
        if requested == "fp16" and device.type == "cpu":
            raise ActionbindError("precision fp16 is for CUDA; use bf16 or fp32 on CPU")
        return requested
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return "bf16" if fast_bf16_cpu() else "fp32"


def compute_dtype(x: torch.Tensor, default: torch.dtype | None = None) -> torch.dtype:
    """The dtype matmuls on ``x``'s device run in: autocast's when it is on, else ``default`` (``x.dtype``)."""
    if torch.is_autocast_enabled(x.device.type):
        return torch.get_autocast_dtype(x.device.type)
    return default or x.dtype


def autocast(device: torch.device, precision: str):
    """Autocast context for the chosen precision (a no-op for fp32)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float16
    return torch.autocast(device.type, dtype=dtype)


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_MMAP_MAX = -1, -3, -4   # glibc mallopt parameters (malloc.h)
_allocator_tuning: str | None = None
ALLOCATOR_MODES = ("heap", "threshold", "default")


def tune_cpu_allocator() -> str:
    """Keep large CPU temporaries in glibc's heap instead of fresh ``mmap`` pages.

    A training step allocates and frees tens of tensors of 10-80 MB. By default glibc serves those with
    ``mmap`` and returns them with ``munmap``, so every step page-faults (and zeroes) them again. Modes, from
    ``ACTIONBIND_MALLOC``:

    * ``heap`` (default): no ``mmap`` for any size (``M_MMAP_MAX`` 0) and no trimming of the heap's top
      (``M_TRIM_THRESHOLD`` -1), so freed blocks of every size are reused and the process keeps its peak heap.
      Measured on a 2-core AVX-512 host without AMX, fp32, processes alternated
      (``benchmarks/allocator_ab.py``): a Cubes hard-attention step at batch 256 5193 -> 3013 ms (0.72 million
      page faults a step -> 0), Shapes C-SWM at batch 1024 984 -> 806 ms, Shapes hard attention 1195 -> 1165
      ms. A finite trim threshold is not enough: at batch 1024 the large encoder frees 1.3-2.6 GB at the heap's
      top at once, so a 1 GiB threshold gave the memory back and faulted it in again every step
      (``docs/performance.md`` has the measurement).
    * ``threshold``: the mmap threshold raised to glibc's maximum (32 MiB) and a 1 GiB trim threshold; blocks
      above 32 MiB (the [256, 32, 50, 50] activations of the Cubes encoder, the Shapes edge tensors at batch
      1024) still page-fault. Measured on an AMX host: a Shapes hard-attention step 223 -> 204 ms (bf16).
    * ``default``: glibc left alone.

    Process-wide and idempotent; returns what was done (for run metadata). Being process-wide, it belongs to a
    program's entry, before the work allocates (the command line and a sweep's job processes call it through
    :func:`tune_cpu_allocator_for`), not to library calls: a program that calls the library keeps its allocator.
    """
    global _allocator_tuning
    if _allocator_tuning is None:
        mode = os.environ.get("ACTIONBIND_MALLOC", "") or "heap"
        if mode not in ALLOCATOR_MODES:
            raise ActionbindError(f"ACTIONBIND_MALLOC must be one of {', '.join(ALLOCATOR_MODES)}, got {mode!r}")
        _allocator_tuning = "default"
        if mode != "default" and sys.platform.startswith("linux"):
            try:
                libc = ctypes.CDLL("libc.so.6")
                if mode == "heap":
                    if libc.mallopt(_M_MMAP_MAX, 0) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, -1) == 1:
                        _allocator_tuning = "glibc mmap_max=0 no_trim"
                elif libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30) == 1:
                    _allocator_tuning = "glibc mmap_threshold=32MiB trim_threshold=1GiB"
            except (OSError, AttributeError):   # not glibc (musl, ...): nothing to tune
                pass
    return _allocator_tuning


def cpu_allocator_tuning() -> str:
    """What :func:`tune_cpu_allocator` did in this process ("default" if it has not run): for run metadata,
    without tuning anything."""
    return _allocator_tuning or "default"


def tune_cpu_allocator_for(device: str | None) -> str:
    """:func:`tune_cpu_allocator` when ``device`` resolves to the CPU (None: on any device), for a program's
    entry; returns :func:`cpu_allocator_tuning`. An unusable device is left for the work to report."""
    if device is not None:
        try:
            if resolve_device(device).type != "cpu":
                return cpu_allocator_tuning()
        except ActionbindError:
            return cpu_allocator_tuning()
    return tune_cpu_allocator()
