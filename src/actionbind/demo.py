"""``actionbind demo``: the paper's effect on Shapes in a few minutes, end to end on local files.

Collects the Shapes train set (1000 episodes, seed 1) and the full 10,000-episode eval set (seed 2), trains the
C-SWM baseline and hard attention with the ``shapes-cswm-demo`` / ``shapes-hard-demo`` presets, evaluates both
at 1/5/10 steps ranked over all 10,000 eval episodes, and prints them beside the paper's Table 1 rows. Before
training, it evaluates the full-protocol Shapes models that the model zoo ships (``zoo/``; those whose weights
have been recorded), on the same eval set, with their binding accuracy.

What differs from the paper's protocol, to fit a few CPU minutes: both models have hidden width 128 instead of
512, learn at lr 1e-3 instead of 5e-4, and train for 10 epochs instead of 100. Hard attention has bound its
slots to the objects by then (its slots separate after about 8 epochs here); C-SWM, whose copied action cannot
say which slot moves, is ranked far lower. The full protocol is
``actionbind sweep shapes-cswm shapes-hard --seeds 0-19``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from actionbind import checkpoint, presets, validation, zoo
from actionbind.data.collect import collect_gridworld
from actionbind.evaluate.gridworld import evaluate
from actionbind.report.tables import format_table
from actionbind.train import train


@dataclass(frozen=True)
class DemoConfig:
    workdir: str = "demo"
    """Folder for the demo's data and runs."""
    train_episodes: int = 1000
    """100-step Shapes training episodes (the paper's 1000)."""
    eval_episodes: int = 10000
    """10-step Shapes eval episodes ranked against each other (the paper's 10000)."""
    models: tuple[str, ...] = ("shapes-cswm-demo", "shapes-hard-demo")
    """Training presets to run (their epochs, width and learning rate apply)."""
    pretrained: tuple[str, ...] = ("shapes-cswm", "shapes-soft", "shapes-hard")
    """Results rows whose shipped models (the zoo's lowest seed) are evaluated first; rows not shipped are named
    and skipped (empty: none)."""
    seed: int = 0
    """Training seed."""
    epochs: int = 0
    """Train every model for this many epochs instead of its preset's (0: the presets'; for quick checks)."""
    precision: str = "auto"
    """Training numerics: auto (bf16 where the CPU is fast at it), fp32 or bf16."""
    workers: int = 2
    """Collection worker processes."""

    def __post_init__(self):
        validation.file_name(self, "workdir", "folder")
        validation.positive(self, "train_episodes", "eval_episodes", "workers")
        validation.non_negative(self, "seed", "epochs")
        validation.choice(self, "precision", ("auto", "fp32", "bf16"))


def run_demo(cfg: DemoConfig) -> dict:
    t0 = time.perf_counter()
    work = Path(cfg.workdir)
    data = work / "data"
    train_path, eval_path = data / f"shapes-train-{cfg.train_episodes}.h5", data / f"shapes-eval-{cfg.eval_episodes}.h5"
    if not train_path.exists():
        collect_gridworld("actionbind/ShapesTrain-v0", train_path, cfg.train_episodes, 1, workers=cfg.workers)
    if not eval_path.exists():
        collect_gridworld("actionbind/ShapesEval-v0", eval_path, cfg.eval_episodes, 2, workers=cfg.workers)
    print(f"data ready in {time.perf_counter() - t0:.0f} s")
    rows: dict = {}
    shipped = zoo.rows()
    for row in cfg.pretrained:
        if row not in shipped:
            print(f"{row}: no shipped model in {zoo.zoo_dir()} yet (`actionbind sweep {row} --seeds 0` makes one)")
            continue
        t = time.perf_counter()
        res = evaluate(zoo.find(row), eval_path, save=False)
        print(f"{row}: the shipped model (seed {shipped[row][0]}, full protocol) evaluated in "
              f"{time.perf_counter() - t:.0f} s")
        rows[f"{row} (shipped, seed {shipped[row][0]})"] = res
        rows[f"{row} (paper, 20 seeds)"] = presets.paper_row(row)
    settings = []
    for name in cfg.models:
        base = presets.get(presets.TRAIN, name, "train")
        base = replace(base, epochs=cfg.epochs or base.epochs)
        tcfg = replace(base, train_data=str(train_path), eval_data=(str(eval_path),), seed=cfg.seed,
                       precision=cfg.precision, out_dir=str(work / "runs"),
                       run_name=f"{name}__seed{cfg.seed}__e{base.epochs}")
        run_dir = Path(tcfg.out_dir) / tcfg.run_name
        t = time.perf_counter()
        if checkpoint.exists(run_dir):
            train(None, resume=run_dir)  # type: ignore[arg-type]  # finish (or no-op) an earlier demo run
        else:
            train(tcfg, preset=name)
        train_s = time.perf_counter() - t
        res = evaluate(run_dir, eval_path)
        print(f"{name}: trained {base.epochs} epochs in {train_s:.0f} s, evaluated in {res['seconds']:.0f} s")
        rows[f"{name} (demo)"] = res
        rows[f"{presets.paper_preset(name)} (paper, 20 seeds)"] = presets.paper_row(name)
        settings.append(f"{name} hidden {tcfg.model.hidden}, lr {tcfg.lr:g}, {tcfg.epochs} epoch"
                        + ("s" if tcfg.epochs != 1 else ""))
    print()
    print(f"Shapes, {cfg.train_episodes} train episodes, seed {cfg.seed}, ranked among {cfg.eval_episodes} eval "
          f"episodes; trained here: {'; '.join(settings) or 'nothing'} (paper: hidden 512, lr 5e-4, 100 epochs)")
    print(format_table(rows))
    for name, res in rows.items():
        if res.get("binding"):
            b = res["binding"]
            print(f"{name}: the attention's argmax is the moved object's slot in {100 * b['accuracy']:.1f}% of the "
                  f"eval transitions (mean weight on it {b['mean_weight']:.2f}; {100 * b['tracked_accuracy']:.1f}% "
                  "into a slot that tracks that object)")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; runs in {work / 'runs'}")
    return rows
