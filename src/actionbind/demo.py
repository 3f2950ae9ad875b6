"""``actionbind demo``: the quick Shapes reproduction, end to end on local files.

Collects a small Shapes train set and eval set, trains the C-SWM baseline and hard attention for a few
minutes each, evaluates both at 1/5/10 steps, and prints them beside the paper's Table 1 rows. The full
protocol is ``actionbind collect shapes-train`` / ``shapes-eval`` then ``actionbind train shapes-hard``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from actionbind import presets
from actionbind.data.collect import collect_gridworld
from actionbind.evaluate import evaluate, format_table
from actionbind.train import train


@dataclass(frozen=True)
class DemoConfig:
    workdir: str = "demo"
    """Folder for the demo's data and runs."""
    train_episodes: int = 300
    """100-step Shapes training episodes (the paper: 1000)."""
    eval_episodes: int = 1000
    """10-step Shapes eval episodes (the paper: 10000)."""
    epochs: int = 20
    """Training epochs per model (the paper: 100)."""
    models: tuple[str, ...] = ("shapes-cswm", "shapes-hard")
    """Training presets to run."""
    seed: int = 0
    """Training seed."""
    precision: str = "auto"
    """Training numerics: auto (bf16 where the CPU is fast at it), fp32 or bf16."""


def run_demo(cfg: DemoConfig) -> dict:
    t0 = time.perf_counter()
    work = Path(cfg.workdir)
    data = work / "data"
    train_path, eval_path = data / f"shapes-train-{cfg.train_episodes}.h5", data / f"shapes-eval-{cfg.eval_episodes}.h5"
    if not train_path.exists():
        collect_gridworld("actionbind/ShapesTrain-v0", train_path, cfg.train_episodes, 1)
    if not eval_path.exists():
        collect_gridworld("actionbind/ShapesEval-v0", eval_path, cfg.eval_episodes, 2)
    rows: dict = {}
    for name in cfg.models:
        base = presets.get(presets.TRAIN, name, "train")
        tcfg = replace(base, train_data=str(train_path), eval_data=str(eval_path), epochs=cfg.epochs, seed=cfg.seed,
                       precision=cfg.precision,
                       out_dir=str(work / "runs"), run_name=f"{name}__seed{cfg.seed}__e{cfg.epochs}")
        run_dir = Path(tcfg.out_dir) / tcfg.run_name
        t = time.perf_counter()
        if (run_dir / "trainer_state.pt").exists():
            train(None, resume=run_dir)  # type: ignore[arg-type]  # finish (or no-op) an earlier demo run
        else:
            train(tcfg, preset=name)
        train_s = time.perf_counter() - t
        res = evaluate(run_dir, eval_path)
        print(f"{name}: trained in {train_s:.0f} s, evaluated in {res['seconds']:.1f} s")
        rows[f"{name} (demo)"] = res
        rows[f"{name} (paper)"] = presets.paper_row(name)
    print()
    print(f"Shapes, {cfg.train_episodes} train episodes, {cfg.epochs} epochs, seed {cfg.seed}; "
          f"ranked among {cfg.eval_episodes} eval episodes (paper: 1000 episodes, 100 epochs, 10000 eval, "
          f"mean of 20 seeds)")
    print(format_table(rows))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; runs in {work / 'runs'}")
    return rows
