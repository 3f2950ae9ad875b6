"""Where the Cubes (large), Atari (medium) and pick-and-place (fwm) training steps' time goes, against this
machine's bounds.

For one encoder at its training batch, the script times on the CPU, channels-last (the fast path's layout), in
fp32 or under bf16 autocast as training runs it (``--precision bf16``: convolutions in bf16, and so BatchNorm
and the activations on their bf16 outputs):
- each convolution alone, forward and backward (input and weight gradients; the first layer, which reads the
  frames, needs no input gradient), with its FLOPs and the fraction of the fp32 matmul peak it reaches;
- each BatchNorm + activation pair alone, forward and backward, with the bytes an unfused eager pass moves
  (13 activation-sized reads and writes) and the fewest a fused pass could move (8);
- the whole CNN forward and backward, and the whole training step (``bench.train_step_closure``);
and measures the matmul peak and the copy bandwidth. Where ``torch.compile`` can build CPU kernels, each pair and
the whole CNN are also timed with the fused BatchNorm + activation kernels (``kernels/batchnorm.py``), as
training with compiled kernels runs them, and the step with compiled kernels beside the eager one.
The lower bound printed at the end is: every convolution
at the matmul peak plus the fused BatchNorm + activation traffic at the copy bandwidth, times the two encoder
passes of a step (o_t and o_t+1 are encoded separately), against the measured CNN time and step time; and
the step's compute floor, all its FLOPs at the matmul peak.

``--encoder fwm`` times the factored model's per-object CNN (its two 5 x 5 / 2 convolutions on the B * K crops
of 18 x 18; the third, a matmul in the fast path, is left to the step) and its training step (copy binding,
K = 6, one GNN layer, batch 256; ``--binding soft`` and ``--layers L`` for the others). Its BatchNorm pairs run
eager in training, so no fused pairs are timed for it. Run from the repository root:

    python benchmarks/conv_bound.py [--encoder large|medium|fwm] [--precision fp32|bf16] [--batch N] [--reps 3]

A measurement script, not a test: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from actionbind import kernels
from actionbind.bench import encoder_kind, matmul_peak, model_config, time_interleaved, train_step_closure
from actionbind.models.encoders import Encoder
from actionbind.models.fwm import ObjectEncoder
from actionbind.kernels import batchnorm
from actionbind.kernels.cswm import fused_cnn
from actionbind.precision import autocast, tune_cpu_allocator

# reads + writes of activation-sized tensors by BatchNorm + activation, forward and backward
EAGER_PASSES = 13   # BN: stats 1, normalise 2; act: 2; act backward: 3; BN backward: reduce 2, input grad 3
FUSED_PASSES = 8    # forward: stats 1, normalise + act 2; backward: reduce 2 (grad, x), input grad 3
CPU = torch.device("cpu")
STEPS = {"large": ("hard", 5, 256), "medium": ("copy", 3, 1024), "fwm": ("copy", 6, 256)}
"""The training step timed for each encoder: binding, slots, batch (Cubes hard attention; Atari C-SWM, Pong;
the factored model without attention)."""


def timed(fn, reps: int) -> float:
    """Median seconds of ``reps`` calls after the warm-up calls of :func:`bench.time_interleaved`."""
    return time_interleaved({"fn": fn}, {"fn": reps})["fn"]


def copy_bandwidth(mb: int = 256, reps: int = 5) -> float:
    """Bytes per second read plus written by a large tensor copy."""
    src = torch.empty(mb * 2 ** 20 // 4).uniform_()
    dst = torch.empty_like(src)
    return 2 * src.numel() * 4 / timed(lambda: dst.copy_(src), reps)


def fwd_bwd_times(module: nn.Module, inp: torch.Tensor, out: torch.Tensor, reps: int,
                  precision: str = "fp32") -> tuple[float, float]:
    """Median seconds of ``module``'s forward alone and of its forward + backward, timed in alternation
    (``out``: a forward's output, whose shape the random output gradient takes, channels-last like the
    activations)."""
    g = torch.randn_like(out).contiguous(memory_format=torch.channels_last)

    def fwd():
        with torch.no_grad(), autocast(CPU, precision):
            module(inp)

    def fwd_bwd():
        module.zero_grad(set_to_none=True)
        inp.grad = None
        with autocast(CPU, precision):
            y = module(inp)
        y.backward(g)
    times = time_interleaved({"fwd": fwd, "fwd_bwd": fwd_bwd}, {"fwd": reps, "fwd_bwd": reps})
    return times["fwd"], times["fwd_bwd"]


class FusedPair(nn.Module):
    """A (BatchNorm, activation) pair through the fused training-mode kernels."""

    def __init__(self, bn: nn.BatchNorm2d, act: nn.Module):
        super().__init__()
        self.bn, self.slope = bn, batchnorm.fusable_slope(bn, act)

    def forward(self, x):
        return batchnorm.batchnorm_act(x, self.bn, self.slope)


def conv_rows(cnn: nn.Sequential, x: torch.Tensor, reps: int, precision: str = "fp32",
              fused: bool = False) -> tuple[list[dict], list[dict]]:
    """Per-conv and per-(BatchNorm, activation) timings along the CNN, on its own activations."""
    convs, pairs = [], []
    layers = list(cnn)
    i = 0
    while i < len(layers):
        layer = layers[i]
        if isinstance(layer, nn.Conv2d):
            first = i == 0
            inp = x.detach().requires_grad_(not first)
            with torch.no_grad(), autocast(CPU, precision):
                out = layer(inp)
            B, Co, H, W = out.shape
            Ci, k = layer.in_channels, layer.kernel_size[0] * layer.kernel_size[1]
            fwd_flop = 2 * B * Co * H * W * Ci * k
            fwd_s, fwd_bwd_s = fwd_bwd_times(layer, inp, out, reps, precision)
            convs.append({"layer": i, "shape": f"{Ci}->{Co} {layer.kernel_size[0]}x{layer.kernel_size[1]}"
                          f"/{layer.stride[0]} at {H}x{W}", "fwd_s": fwd_s, "fwd_flop": fwd_flop,
                          "fwd_bwd_s": fwd_bwd_s, "bwd_flop": fwd_flop * (1 if first else 2)})
            x = out
            i += 1
        elif isinstance(layer, nn.BatchNorm2d) and i + 1 < len(layers):
            pair = nn.Sequential(layer, layers[i + 1])
            inp = x.detach().requires_grad_()
            with torch.no_grad(), autocast(CPU, precision):
                out = pair(inp)
            fwd_s, fwd_bwd_s = fwd_bwd_times(pair, inp, out, reps, precision)
            pairs.append({"layer": i, "bytes": out.numel() * out.element_size(), "fwd_s": fwd_s,
                          "fwd_bwd_s": fwd_bwd_s})
            if fused:
                pairs[-1]["fused_fwd_bwd_s"] = fwd_bwd_times(FusedPair(layer, layers[i + 1]), inp, out, reps,
                                                             precision)[1]
            x = out
            i += 2
        else:
            with autocast(CPU, precision):
                x = layer(x).detach()
            i += 1
    return convs, pairs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--encoder", choices=("large", "medium", "fwm"), default="large")
    ap.add_argument("--precision", choices=("fp32", "bf16"), default="fp32",
                    help="bf16: under autocast, as training on an AMX / AVX512-BF16 CPU runs it")
    ap.add_argument("--batch", type=int, default=0, help="0: the training batch (large 256, medium 1024, fwm 256)")
    ap.add_argument("--binding", choices=("copy", "soft", "hard"), default="",
                    help="the step's binding instead of the encoder's default (fwm: copy or soft)")
    ap.add_argument("--layers", type=int, default=1, help="fwm: GNN layers of the timed step")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--no-step", action="store_true", help="skip timing the whole training step")
    args = ap.parse_args()
    tune_cpu_allocator()
    binding, slots, batch = STEPS[args.encoder]
    B = args.batch or batch
    factored = encoder_kind(args.encoder).name == "fwm"      # an encoder of the factored kind: per-object crops
    cfg = model_config(args.encoder, args.binding or binding, slots, args.layers)
    torch.manual_seed(0)
    compiled = kernels.compiled_kernels_available()
    if factored:   # the per-object CNN up to its last conv, on B * K crops
        cnn = ObjectEncoder(cfg.in_channels, cfg.embed_dim, cfg.hidden).cnn[:-1]
        frames = torch.rand(B * cfg.num_slots, cfg.in_channels, cfg.crop_size, cfg.crop_size)
        fused = False                                         # its BatchNorm pairs run eager
    else:
        enc = Encoder(args.encoder, cfg.in_channels, 50, cfg.num_slots, cfg.embed_dim)
        cnn = enc.cnn                                         # object_extractor's CNN
        frames = torch.rand(B, cfg.in_channels, 50, 50)
        fused = compiled
    cnn = cnn.to(memory_format=torch.channels_last)
    frames = frames.contiguous(memory_format=torch.channels_last)

    prec = args.precision
    peak = matmul_peak(torch.float32 if prec == "fp32" else torch.bfloat16)
    bw = copy_bandwidth()
    rows = "crops" if factored else "batch"
    print(f"{args.encoder} encoder, {rows} {len(frames)}, {prec} channels-last, {torch.get_num_threads()} threads; "
          f"matmul peak {peak / 1e9:.0f} GFLOP/s, copy bandwidth {bw / 1e9:.1f} GB/s (read + write)")
    convs, pairs = conv_rows(cnn, frames, args.reps, prec, fused)
    for c in convs:
        bwd_s = c["fwd_bwd_s"] - c["fwd_s"]
        print(f"  conv {c['shape']:<24} fwd {1e3 * c['fwd_s']:7.1f} ms ({c['fwd_flop'] / c['fwd_s'] / peak:4.0%} "
              f"of peak)  bwd {1e3 * bwd_s:7.1f} ms ({c['bwd_flop'] / bwd_s / peak:4.0%})")
    for p in pairs:
        A = p["bytes"]
        print(f"  BN + act after layer {p['layer'] - 1}: fwd+bwd {1e3 * p['fwd_bwd_s']:6.1f} ms; "
              f"{EAGER_PASSES} passes of {A / 1e6:.0f} MB at the copy bandwidth: {1e3 * EAGER_PASSES * A / bw:5.1f} ms,"
              f" fused ({FUSED_PASSES}): {1e3 * FUSED_PASSES * A / bw:5.1f} ms")
        if fused:
            print(f"    fused kernels: fwd+bwd {1e3 * p['fused_fwd_bwd_s']:6.1f} ms")

    def cnn_pass(run=cnn):
        cnn.zero_grad(set_to_none=True)
        with autocast(CPU, prec):
            out = run(frames)
        out.backward(torch.ones_like(out))
    fused_pass = {"fused": lambda: cnn_pass(lambda x: fused_cnn(enc.cnn, x))} if fused else {}
    times = time_interleaved({"eager": cnn_pass, **fused_pass},
                             {"eager": args.reps, "fused": args.reps})
    cnn_s = times["eager"]
    conv_flop = sum(c["fwd_flop"] + c["bwd_flop"] for c in convs)
    bound_s = conv_flop / peak + FUSED_PASSES * sum(p["bytes"] for p in pairs) / bw
    print(f"CNN forward + backward: {1e3 * cnn_s:.0f} ms measured; bound {1e3 * bound_s:.0f} ms "
          f"({conv_flop / 1e9:.1f} conv GFLOP at the peak + fused BN/activation traffic at the bandwidth); "
          f"{cnn_s / bound_s:.1f}x the bound")
    if fused:
        print(f"CNN forward + backward with the fused pairs: {1e3 * times['fused']:.0f} ms, "
              f"{times['fused'] / bound_s:.1f}x the bound")
    if not args.no_step:
        modes = ("eager", "compiled") if compiled else ("eager",)
        steps = {m: train_step_closure(cfg, B, prec, m) for m in modes}
        step_s = time_interleaved({m: s[0] for m, s in steps.items()}, {m: args.reps for m in modes})
        for m in modes:
            flop, cnn_m = steps[m][1], times["fused" if m == "compiled" and fused else "eager"]
            depth = f", L = {cfg.layers}" if factored else ""
            print(f"training step ({cfg.binding}, K = {cfg.num_slots}{depth}, batch {B}, {m} kernels): "
                  f"{1e3 * step_s[m]:.0f} ms, {flop / 1e9:.1f} GFLOP ({flop / step_s[m] / peak:.0%} of peak; compute "
                  f"floor {1e3 * flop / peak:.0f} ms); two CNN passes {1e3 * 2 * cnn_m:.0f} ms "
                  f"({2 * cnn_m / step_s[m]:.0%} of it), their bound {1e3 * 2 * bound_s:.0f} ms")


if __name__ == "__main__":
    main()
