"""Training-step time under each CPU allocator mode (``ACTIONBIND_MALLOC``: heap, threshold, default).

The allocator is process-wide, so every measurement is its own process; the modes run in alternation, round
after round, so that all of them see the same drift of the host's speed. Each process builds one model with the
kernels training would use, takes 2 warm-up steps and reports the median of ``--steps`` timed steps and the
process's minor page faults per step. Run from the repository root:

    python benchmarks/allocator_ab.py [--rounds 2] [--steps 5] [--configs small:copy:1024 small:hard:1024 ...]

A config is ``encoder:binding:batch`` (encoders small, medium, large, fwm) on synthetic inputs, or
``preset:NAME`` for the training loop's own step on a preset's training data (``data/...``, as collected): the
process then also holds the dataset, and its heap is laid out as in training, which the synthetic step does not
reproduce. To compare two versions of the code instead of two modes, run the same child under each checkout's
sources, e.g. ``PYTHONPATH=OLD_CHECKOUT/src python benchmarks/allocator_ab.py --child preset:cubes-cswm``.
A measurement script, not a test: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

MODES = ("threshold", "heap")
CONFIGS = ("small:copy:1024", "small:hard:1024", "large:hard:256", "medium:copy:1024", "fwm:soft:256")


def timed(step, steps: int) -> dict:
    """Median time of ``steps`` calls of ``step`` after 2 warm-up calls, and the minor page faults per call."""
    import resource
    import time

    step(), step()
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / steps
    return {"ms": 1000 * statistics.median(times), "page_faults_per_step": faults}


def measure_preset(name: str, steps: int) -> dict:
    """One process's measurement of the training loop's step on a preset's data (random batches)."""
    import numpy as np
    import torch

    from actionbind import presets
    from actionbind.data import training_set
    from actionbind.kinds import spec_for
    from actionbind.models import build_model
    from actionbind.kernels import set_kernels, training_kernels
    from actionbind.precision import resolve_precision, tune_cpu_allocator
    from actionbind.train import train_step

    allocator = tune_cpu_allocator()
    cfg = presets.get(presets.TRAIN, name, "train")
    device = torch.device("cpu")
    precision = resolve_precision(cfg.precision, device)
    data = training_set(cfg, device)
    torch.manual_seed(0)
    model = build_model(cfg)
    kernels = training_kernels(cfg.kernels, model, cfg.batch_size, device, spec_for(cfg.model.kind).compiled_kernels)
    set_kernels(model, kernels)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, fused=True)
    scaler = torch.amp.GradScaler("cuda", enabled=False)
    rng = np.random.default_rng(0)

    def step():
        idx = torch.from_numpy(rng.choice(len(data), cfg.batch_size, replace=False))
        perm = torch.from_numpy(rng.permutation(cfg.batch_size))
        train_step(model, opt, scaler, data.batch(idx), perm, device, precision, sigma=cfg.sigma, hinge=cfg.hinge,
                   mode=cfg.hinge_mode, joint=cfg.encode_passes == "joint")

    return {"config": f"preset:{name}", "allocator": allocator, "kernels": kernels, "precision": precision,
            **timed(step, steps)}


def measure(config: str, steps: int) -> dict:
    """One process's measurement (the allocator mode comes from the environment)."""
    if config.startswith("preset:"):
        return measure_preset(config.removeprefix("preset:"), steps)
    import torch

    from actionbind.bench import model_config, train_step_closure
    from actionbind.kernels import engages_for
    from actionbind.precision import tune_cpu_allocator

    allocator = tune_cpu_allocator()
    enc, binding, batch = config.split(":")
    cfg = model_config(enc, binding)
    kernels = "compiled" if engages_for(cfg, int(batch)) else "eager"
    step, _ = train_step_closure(cfg, int(batch), "fp32", kernels)
    torch._dynamo.reset()     # kernels compiled under the FLOP counter stay slow after it: rebuild them (cached)
    return {"config": config, "allocator": allocator, "kernels": kernels, **timed(step, steps)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS))
    ap.add_argument("--modes", nargs="+", default=list(MODES))
    ap.add_argument("--child", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.child, args.steps)))
        return
    results: dict[tuple[str, str], list[dict]] = {}
    for r in range(args.rounds):
        for config in args.configs:
            for mode in args.modes:
                out = subprocess.run([sys.executable, __file__, "--child", config, "--steps", str(args.steps)],
                                     env={**os.environ, "ACTIONBIND_MALLOC": mode}, capture_output=True, text=True,
                                     check=True).stdout
                row = json.loads(out.strip().splitlines()[-1])
                results.setdefault((config, mode), []).append(row)
                print(f"round {r}: {config:18s} {mode:9s} {row['ms']:8.0f} ms/step "
                      f"{row['page_faults_per_step']:9.0f} page faults/step", flush=True)
    print("median over rounds (ms/step), and the speed-up of each mode over the first:")
    for config in args.configs:
        ms = {m: statistics.median(x["ms"] for x in results[(config, m)]) for m in args.modes}
        base = ms[args.modes[0]]
        print(f"  {config:18s} " + "  ".join(f"{m} {v:7.0f} ({base / v:.2f}x)" for m, v in ms.items()))


if __name__ == "__main__":
    main()
