"""``actionbind bench``: throughput, FLOPs and speed-ups of the fast paths over their references.

Everything is measured side by side in one process on this machine, the training steps and the evaluation on
the CPU or on a CUDA device (``--device``):

* the matmul peak of the machine in fp32 and in the reduced precision (a large square matmul);
* per model (copy / soft / hard) and encoder (small / large; fwm: the factored model): ms per training step
  (forward, backward, Adam), transitions per second, matmul+conv FLOPs per step (``torch.utils.flop_counter``),
  achieved FLOP/s and its fraction of the peak of the same precision;
* the reference kernels (the models' plain computation, the original code's structure: edge list + scatter-add,
  K full GNN passes for hard attention; fp32, unfused Adam) against the fast path in fp32 and in the automatic
  precision, and (with compiled kernels) against the same fast path with eager kernels. The variants of one model run in
  alternation, step by step, and the median step is reported: the host's speed drifts by tens of percent over
  minutes, and alternation exposes every variant to the same drift. The matmul peak is measured before and after
  the training steps and the faster measurement is used;
* evaluation of a 10000-episode Shapes eval set at 1/5/10 steps plus slot correlation;
* Cubes frames per second, fast renderer against the matplotlib reference, with their pixel difference.

This is a benchmark, not a test: numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from actionbind import interrupt, validation
from actionbind.bench_kinds import KindBench
from actionbind.config import FWMConfig, ModelConfig, TrainConfig
from actionbind.errors import ActionbindError
from actionbind.kinds import KINDS, ModelSpec, binding_names, spec_for
from actionbind.models import build_model
from actionbind.kernels import engages_for, fused_optimizer, resolve_kernels, set_kernels
from actionbind.precision import cpu_allocator_tuning, resolve_device, resolve_precision
from actionbind.train import train_step


@dataclass(frozen=True)
class BenchConfig:
    models: tuple[str, ...] = ("copy", "soft", "hard")
    """Bindings to benchmark."""
    encoders: tuple[str, ...] = ("small", "medium", "large", "fwm")
    """Encoders to benchmark (small: Shapes, medium: Atari, 6 x 50 x 50 frame pairs and one-hot actions of 6,
    large: Cubes, fwm: the factored pick-and-place model with ``fwm_layers`` GNN layers, copy and soft bindings
    only)."""
    atari_slots: tuple[int, ...] = (3, 5)
    """Slot counts of the medium (Atari) encoder: Pong 3, Space Invaders 5."""
    fwm_layers: tuple[int, ...] = (1,)
    """GNN depths L of the factored model (Fig. 1 sweeps 1-4; the GNN's share of the step grows with L)."""
    batch: int = 1024
    """Batch size for the small and medium encoders (the paper's 1024)."""
    large_batch: int = 256
    """Batch size for the large encoder and the factored model (Fig. 1: 256)."""
    steps: int = 9
    """Timed training steps per fast variant (after 2 warm-up steps; the median is reported)."""
    reference: bool = True
    """Also time the reference implementation (slow: seconds per step)."""
    reference_steps: int = 3
    """Timed steps for the reference implementation (interleaved with the first fast ones)."""
    precision: str = "auto"
    """Reduced precision to compare against fp32 (auto: what training would use)."""
    kernels: str = "auto"
    """CPU kernels of the fast C-SWM path (auto: what training would use; see ``TrainConfig.kernels``). With
    compiled kernels each C-SWM model is also timed with eager ones, side by side."""
    eval_episodes: int = 10000
    """Episodes of the synthetic Shapes eval set timed by the evaluation benchmark (0: skip)."""
    cubes_frames: int = 200
    """Random Cubes states rendered by both renderers (0: skip)."""
    cubes_collect_episodes: int = 200
    """Also time collecting this many 3D Cubes episodes (101 frames each) with the fast renderer in one worker
    process per CPU core, start-up included (0: skip)."""
    device: str = "auto"
    """Device of the training-step and evaluation benchmarks: cpu, cuda (cuda:N) or auto (cuda when available).
    On CUDA the kernels are eager, the reduced precision is AMP (bf16, or fp16 with a gradient scaler) and each
    timed step ends with a device synchronisation; rendering and collection always run on the CPU."""
    threads: int = 0
    """torch threads (0: default)."""
    out: str = ""
    """Also write the results as JSON to this file."""

    def __post_init__(self):
        validation.positive(self, "batch", "large_batch", "steps", "reference_steps")
        validation.non_negative(self, "eval_episodes", "cubes_frames", "cubes_collect_episodes", "threads")
        validation.device_name(self)
        for enc in self.encoders:
            encoder_kind(enc)                                  # a one-line error naming the known encoders
        known = sorted({b for spec in KINDS.values() for b in binding_names(spec.name)})
        for model in self.models:
            if model not in known:
                raise ActionbindError(f"--models: unknown binding {model!r}; known: {', '.join(known)}")


def synchronize(device: torch.device) -> None:
    """Wait for the device's queued work (CUDA runs asynchronously; a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def matmul_peak(dtype: torch.dtype, device: torch.device = torch.device("cpu"), reps: int = 10) -> float:
    """Achieved FLOP/s of an n x n x n matmul in ``dtype`` (best of ``reps``; n = 2048 on the CPU, 8192 on a
    GPU, which a 2048 cube leaves mostly idle)."""
    n = 8192 if device.type == "cuda" else 2048
    a, b = torch.randn(n, n, device=device).to(dtype), torch.randn(n, n, device=device).to(dtype)
    a @ b
    synchronize(device)
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        synchronize(device)
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best


def matmul_peaks(precision: str, device: torch.device = torch.device("cpu")) -> dict[str, float]:
    """fp32 and reduced-precision matmul peaks (printed)."""
    out = {"fp32": matmul_peak(torch.float32, device)}
    if precision != "fp32":
        out[precision] = matmul_peak(torch.bfloat16 if precision == "bf16" else torch.float16, device)
    print("matmul peak: " + ", ".join(f"{k} {v / 1e9:.0f} GFLOP/s" for k, v in out.items()))
    return out


def model_config(encoder: str, binding: str, slots: int = 5, layers: int | None = 1) -> ModelConfig | FWMConfig:
    """The benchmarked model of an encoder: small (Shapes) and large (Cubes) with the presets' 14-dim
    position actions, medium as the Atari presets (``slots`` objects, D = 4, one-hot actions of 6), fwm the
    factored model with ``layers`` GNN layers (the encoder's model kind's :class:`KindBench`)."""
    return bench_of(encoder).model(encoder, binding, slots, layers)


def bench_of(encoder: str) -> KindBench:
    """The :class:`KindBench` of the encoder's model kind."""
    return encoder_kind(encoder).load("bench")


def encoder_kind(encoder: str) -> ModelSpec:
    """The spec of the model kind that lists ``encoder`` in its ``bench_encoders``."""
    for spec in KINDS.values():
        if encoder in spec.bench_encoders:
            return spec
    known = [e for spec in KINDS.values() for e in spec.bench_encoders]
    raise ActionbindError(f"--encoders: unknown encoder {encoder!r}; known: {', '.join(known)}")



def train_step_closure(cfg: ModelConfig | FWMConfig, B: int, precision: str, kernels: str = "eager",
                       device: torch.device = torch.device("cpu")) -> tuple[Callable[[], None], int]:
    """One configuration's training step (:func:`actionbind.train.train_step`, as ``actionbind train`` runs it;
    ``kernels`` reference: the plain computation with unfused Adam) as a closure that returns once the device
    is done, and its FLOPs per step."""
    from torch.utils.flop_counter import FlopCounterMode

    torch.manual_seed(0)
    kind = spec_for(cfg.kind).load("bench")
    model = set_kernels(build_model(cfg).to(device), kernels)
    opt = torch.optim.Adam(model.parameters(), lr=5e-4, fused=fused_optimizer(kernels))
    scaler = torch.amp.GradScaler(device.type, enabled=precision == "fp16")
    obs, a, nxt, perm = (t.to(device) for t in kind.batch(cfg, B))
    mode = kind.hinge

    def step():
        train_step(model, opt, scaler, (obs, a, nxt), perm, device, precision, mode=mode)
        synchronize(device)
    step.model = model                                         # for inspection

    with FlopCounterMode(display=False) as fc:
        step()
    return step, fc.get_total_flops()


def time_interleaved(steps: dict[str, Callable[[], None]], rounds: dict[str, int]) -> dict[str, float]:
    """Median seconds per call of each closure, timed in alternation (round r calls every closure still due):
    the host's speed drifts over seconds to minutes here, and alternation exposes every variant to the same drift."""
    torch._dynamo.reset()        # kernels compiled under FlopCounterMode stay slow after it: rebuild them (cached)
    for f in steps.values():     # warm-up: compilation, oneDNN primitives, allocator
        f()
        f()
    times: dict[str, list[float]] = {k: [] for k in steps}
    for r in range(max(rounds.values())):
        interrupt.check()
        for k, f in steps.items():
            if r < rounds[k]:
                t = time.perf_counter()
                f()
                times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def _cases(cfg: BenchConfig):
    """(encoder, slots, GNN layers or None) of every benchmarked model, as the encoder's model kind lists them:
    one per Atari slot count for the medium encoder, one per depth for the factored model, one otherwise."""
    for enc in cfg.encoders:
        yield from ((enc, slots, layers) for slots, layers in bench_of(enc).cases(cfg, enc))


def bench_training(cfg: BenchConfig, precision: str, device: torch.device = torch.device("cpu")) -> list[dict]:
    rows = []
    compiled = resolve_kernels(cfg.kernels, device)
    for enc, slots, layers in _cases(cfg):
        spec = encoder_kind(enc)
        B = spec.load("bench").batch_size(cfg, enc)
        for binding in cfg.models:
            if binding not in binding_names(spec.name):   # a binding the kind does not take (hard: image models only)
                continue
            mcfg = model_config(enc, binding, slots, layers)
            # the kernels training would run: eager for the factored model and where no kernel reaches its size
            kern = compiled if engages_for(mcfg, B) else "eager"
            # (path, precision, kernels): the fast path as training runs it, then its eager-kernel form, fp32,
            # and the reference; all timed in alternation.
            variants = [("fast", precision, kern), ("fast", precision, "eager"), ("fast", "fp32", kern)]
            if cfg.reference:
                variants.append(("reference", "fp32", "reference"))
            variants = list(dict.fromkeys(variants))
            closures, flops = {}, {}
            for v in variants:
                closures[v], flops[v] = train_step_closure(mcfg, B, v[1], v[2], device)
            secs = time_interleaved(closures, {v: cfg.reference_steps if v[0] == "reference" else cfg.steps
                                               for v in variants})
            for (path, prec, k) in variants:
                sec = secs[(path, prec, k)]
                r = {"ms_per_step": 1000 * sec, "transitions_per_s": B / sec, "flops_per_step": flops[(path, prec, k)],
                     "flop_per_s": flops[(path, prec, k)] / sec}
                r.update(model=binding, encoder=enc, slots=mcfg.num_slots, batch=B, path=path, precision=prec,
                         kernels=k, device=str(device), **({"layers": layers} if layers is not None else {}))
                rows.append(r)
                print(f"  {label(r)} {binding:4s} {path:9s} {prec:4s} {k:8s} {r['ms_per_step']:9.1f} ms/step "
                      f"{r['transitions_per_s']:8.0f} tr/s {r['flops_per_step'] / 1e9:7.1f} GFLOP "
                      f"{r['flop_per_s'] / 1e9:7.1f} GFLOP/s", flush=True)
    return rows


def label(row: dict) -> str:
    """Encoder name of a result row, with K for the medium (Atari) encoder (``medium-K3``) and L for the
    factored model (``fwm-L1``)."""
    name = (f"{row['encoder']}-K{row['slots']}" if row["encoder"] == "medium"
            else f"{row['encoder']}-L{row['layers']}" if "layers" in row else row["encoder"])
    return f"{name:9s}"


def speedups(rows: list[dict]) -> list[dict]:
    """Throughput of each fast path over the fp32 reference of the same model and encoder, and of compiled
    kernels over eager ones at the same precision."""
    out = []
    for r in rows:
        if r["path"] != "fast":
            continue
        key = lambda x: (x["model"], x["encoder"], x.get("slots"), x.get("layers"))
        same = [x for x in rows if key(x) == key(r)]
        ref = [x for x in same if x["path"] == "reference"]
        s = {"model": r["model"], "encoder": r["encoder"], "slots": r.get("slots"), "precision": r["precision"],
             "kernels": r["kernels"], **({"layers": r["layers"]} if "layers" in r else {})}
        if ref:
            s["speedup_over_fp32_reference"] = ref[0]["ms_per_step"] / r["ms_per_step"]
        eager = [x for x in same
                 if x["path"] == "fast" and x["precision"] == r["precision"] and x["kernels"] == "eager"]
        if r["kernels"] == "compiled" and eager:
            s["speedup_over_eager_kernels"] = eager[0]["ms_per_step"] / r["ms_per_step"]
        if any(k.startswith("speedup") for k in s):
            out.append(s)
    return out


def bench_eval(episodes: int, precision: str, device: torch.device = torch.device("cpu")) -> dict:
    """Seconds to evaluate an untrained hard-attention model on a fresh Shapes eval set."""
    from actionbind.data.collect import collect_gridworld
    from actionbind.evaluate.gridworld import evaluate
    from actionbind import runs

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        data = collect_gridworld("actionbind/ShapesEval-v0", Path(d) / "eval.h5", episodes, 2, progress=False)
        collect_s = time.perf_counter() - t
        run = Path(d) / "run"
        run.mkdir()
        tcfg = TrainConfig(model=ModelConfig(binding="hard"))
        runs.save_config(run, tcfg, "bench")
        torch.manual_seed(0)
        runs.save_weights(build_model(tcfg).state_dict(), run / "model.safetensors")
        out = {"episodes": episodes, "collect_seconds": collect_s, "device": str(device)}
        for prec in dict.fromkeys(["fp32", precision]):
            t = time.perf_counter()
            res = evaluate(run, data["path"], precision=prec, save=False, device=str(device))
            out[f"eval_seconds_{prec}"] = time.perf_counter() - t
            out[f"encode_seconds_{prec}"] = res["encode_seconds"]
    return out


def bench_cubes_collection(episodes: int, reference_ms_per_frame: float) -> dict:
    """Frames per second of ``actionbind collect`` on 3D Cubes (env steps, fast renderer, HDF5 writes), one
    worker per core, against the single-process matplotlib reference's frame rate measured in the same run."""
    import os

    from actionbind.data.collect import collect_gridworld

    workers = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        info = collect_gridworld("actionbind/CubesTrain-v0", Path(d) / "cubes.h5", episodes, 1, workers=workers,
                                 progress=False)
        sec = time.perf_counter() - t
    frames = episodes * (info["steps"] + 1)
    fps = frames / sec
    return {"episodes": episodes, "frames": frames, "workers": workers, "seconds": sec, "frames_per_s": fps,
            "speedup_over_reference_renderer": fps * reference_ms_per_frame / 1e3}


def run_bench(cfg: BenchConfig) -> dict:
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    from actionbind.runs import run_metadata

    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg.precision, device)
    results: dict = {"machine": run_metadata(allocator=cpu_allocator_tuning()), "device": str(device),
                     "precision": precision, "kernels": resolve_kernels(cfg.kernels, device)}
    where = (f"{torch.cuda.get_device_name(device)} ({device})" if device.type == "cuda"
             else f"{torch.get_num_threads()} threads")
    print(f"torch {torch.__version__}, {where}, reduced precision: {precision}")
    before = matmul_peaks(precision, device)
    print("training steps (median of interleaved steps):")
    rows = bench_training(cfg, precision, device)
    after = matmul_peaks(precision, device)
    # The host's speed drifts: the fraction of peak uses the faster of the two peak measurements.
    peak = {k: max(before[k], after[k]) for k in before}
    results["matmul_peak_flop_per_s"] = peak
    results["matmul_peak_measurements"] = {"before": before, "after": after}
    for r in rows:
        r["peak_fraction"] = r["flop_per_s"] / peak[r["precision"]]
    results["training"] = rows
    results["speedups"] = speedups(rows)
    for s in results["speedups"]:
        ref = s.get("speedup_over_fp32_reference")
        parts = [f"{ref:.1f}x over the fp32 reference"] if ref is not None else []
        if "speedup_over_eager_kernels" in s:
            parts.append(f"{s['speedup_over_eager_kernels']:.2f}x over eager kernels")
        print(f"  speed-up {label(s)} {s['model']:4s} fast {s['precision']:4s} {s['kernels']:8s}: " + ", ".join(parts))
    for r in rows:
        print(f"  {label(r)} {r['model']:4s} {r['path']:9s} {r['precision']:4s} {r['kernels']:8s}: "
              f"{100 * r['peak_fraction']:.0f}% of the {r['precision']} matmul peak")
    if cfg.eval_episodes:
        results["eval"] = bench_eval(cfg.eval_episodes, precision, device)
        print("evaluation (1/5/10 steps + slot correlation): " + json.dumps(results["eval"]))
    if cfg.cubes_frames:
        from actionbind.envs.cubes_render import compare_renderers

        results["cubes"] = compare_renderers(cfg.cubes_frames)
        print("cubes rendering: " + json.dumps(results["cubes"]))
        if cfg.cubes_collect_episodes:
            results["cubes"]["collection"] = bench_cubes_collection(cfg.cubes_collect_episodes,
                                                                    results["cubes"]["reference_ms_per_frame"])
            print("cubes collection: " + json.dumps(results["cubes"]["collection"]))
    if cfg.out:
        from actionbind.runs import atomic_write_text

        atomic_write_text(cfg.out, json.dumps(results, indent=2, default=str))
    return results
