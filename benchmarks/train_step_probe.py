"""What a training preset's step time depends on: the hinge form, the frames, denormals.

Times :func:`actionbind.train.train_step` on a preset's own training batches, one fresh model per variant, the
variants interleaved step by step (median over ``--reps``):

* the preset's hinge against the other form (``per_slot`` / ``slot_mean``);
* real frames against random uint8 frames of the same shape (data-dependent speed);
* denormals flushed to zero (``torch.set_flush_denormal``) or not.

    python benchmarks/train_step_probe.py spaceinvaders-cswm --reps 6

It needs the preset's training file (``actionbind collect``). docs/performance.md has what it measured.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from actionbind import presets
from actionbind.data import training_set
from actionbind.kernels import set_kernels, training_kernels
from actionbind.models import build_model
from actionbind.precision import cpu_allocator_tuning, resolve_precision
from actionbind.train import train_step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("preset", choices=[k for k, (_, c) in presets.TRAIN.items() if c.model.kind == "cswm"])
    ap.add_argument("--reps", type=int, default=6, help="timed steps per variant (after one warm-up step)")
    ap.add_argument("--precision", default="auto", help="auto (what training would use), bf16 or fp32")
    args = ap.parse_args()
    cpu_allocator_tuning()
    _, cfg = presets.TRAIN[args.preset]
    device = torch.device("cpu")
    precision = resolve_precision(args.precision, device)
    data = training_set(cfg, device)
    other = "slot_mean" if cfg.hinge_mode == "per_slot" else "per_slot"
    variants = {f"{cfg.hinge_mode} (preset)": (cfg.hinge_mode, "real", False),
                f"{other}": (other, "real", False),
                "random frames": (cfg.hinge_mode, "random", False),
                "denormals flushed": (cfg.hinge_mode, "real", True)}
    models = {}
    for name in variants:
        torch.manual_seed(cfg.seed)
        model = build_model(cfg).train()
        set_kernels(model, training_kernels(cfg.kernels, cfg.model, cfg.batch_size, device))
        models[name] = model, torch.optim.Adam(model.parameters(), lr=cfg.lr, fused=True)
    scaler = torch.amp.GradScaler("cuda", enabled=False)
    rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
    times: dict[str, list[float]] = {name: [] for name in variants}
    for rep in range(args.reps + 1):
        idx = torch.from_numpy(rng.permutation(len(data))[:cfg.batch_size])
        perm = torch.from_numpy(rng.permutation(len(idx)))
        obs, action, nxt = data.batch(idx)
        noise = tuple(torch.randint(0, 256, obs.shape, generator=gen, dtype=torch.uint8) for _ in range(2))
        for name, (mode, frames, flush) in variants.items():
            batch = (obs, action, nxt) if frames == "real" else (noise[0], action, noise[1])
            model, opt = models[name]
            torch.set_flush_denormal(flush)
            t = time.perf_counter()
            train_step(model, opt, scaler, batch, perm, device, precision, sigma=cfg.sigma, hinge=cfg.hinge,
                       mode=mode)
            if rep:
                times[name].append(time.perf_counter() - t)
            torch.set_flush_denormal(False)
    print(f"{args.preset}: train_step at batch {cfg.batch_size}, {precision}, {torch.get_num_threads()} threads, "
          f"median of {args.reps}")
    for name, ts in times.items():
        print(f"  {name:22s} {statistics.median(ts) * 1e3:8.1f} ms  (min {min(ts) * 1e3:.1f})")


if __name__ == "__main__":
    main()
