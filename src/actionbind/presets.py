"""Named settings of the paper. Each preset says which table row or figure of the paper it targets.

Training presets are full :class:`TrainConfig` values; any field can be overridden on the command line,
e.g. ``actionbind train shapes-hard --seed 3 --epochs 50``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from actionbind.config import (AtariCollectConfig, CollectConfig, FWMConfig, ModelConfig, PickPlaceCollectConfig,
                               TrainConfig)
from actionbind.errors import ActionbindError, UsageError, suggest

# -- data -----------------------------------------------------------------------------------------------
ZERO_SHOT_TASKS = ("wall", "stairs", "two-towers", "three-towers")
"""The pick-and-place tasks of Fig. 1's zero-shot evaluation (the envs' own tuple, kept here so that the presets
import no simulator code; a test checks they agree)."""

PICKPLACE_STATES = {"train": "states/pickplace-train",
                    **{t: f"states/pickplace-demos-{t}" for t in ("tower", *ZERO_SHOT_TASKS)}}
"""Where the pick-and-place presets keep their state shards (docs/protocol.md §P7): in the repository, so a new
host rebuilds the files (`collect PRESET --from-states`) instead of simulating them. The small training set is
the first 10k transitions of the 200k one (same seed and chunks), so both share one folder."""

COLLECT: dict[str, tuple[str, CollectConfig | AtariCollectConfig]] = {
    "shapes-train": ("2D Shapes train set of Table 1: 1000 x 100 steps, seed 1",
                     CollectConfig("actionbind/ShapesTrain-v0", 1000, 1, "data/shapes-train.h5")),
    "shapes-eval": ("2D Shapes eval set of Table 1: 10000 x 10 steps, seed 2",
                    CollectConfig("actionbind/ShapesEval-v0", 10000, 2, "data/shapes-eval.h5")),
    "cubes-train": ("3D Cubes train set of Table 1: 1000 x 100 steps, seed 1",
                    CollectConfig("actionbind/CubesTrain-v0", 1000, 1, "data/cubes-train.h5", workers=2)),
    "cubes-eval": ("3D Cubes eval set of Table 1: 10000 x 10 steps, seed 2",
                   CollectConfig("actionbind/CubesEval-v0", 10000, 2, "data/cubes-eval.h5", workers=2)),
    "shapes-train-small": ("small Shapes train set for quick runs: 200 x 100 steps, seed 1",
                           CollectConfig("actionbind/ShapesTrain-v0", 200, 1, "data/shapes-train-small.h5")),
    "shapes-eval-small": ("small Shapes eval set for quick runs: 1000 x 10 steps, seed 2",
                          CollectConfig("actionbind/ShapesEval-v0", 1000, 2, "data/shapes-eval-small.h5")),
    "pong": ("Atari Pong of Table 1: warm-started splits 10000/1000/1000, seeds 1/2/3",
             AtariCollectConfig("pong")),
    "spaceinvaders": ("Atari Space Invaders of Table 1: warm-started splits 10000/1000/1000, seeds 1/2/3",
                      AtariCollectConfig("spaceinvaders")),
    "pickplace-train": ("pick and place (Fig. 1): 200k noisy-expert tower-of-4 transitions, seed 0",
                        PickPlaceCollectConfig("train", workers=2, states=PICKPLACE_STATES["train"])),
    "pickplace-train-small": ("pick and place, CPU-sized: 10k training transitions, seed 0",
                              PickPlaceCollectConfig("train", transitions=10_000, out="data/pickplace-train-small.h5",
                                                     workers=2, states=PICKPLACE_STATES["train"])),
    **{f"pickplace-demos-{t}": (f"pick and place: 100 successful {t} expert demos (zero-shot eval)"
                                if t != "tower" else "pick and place: 100 successful tower demos (training task)",
                                PickPlaceCollectConfig("demos", task=t, seed=1, out=f"data/pickplace-demos-{t}.h5",
                                                       states=PICKPLACE_STATES[t]))
       for t in ("tower", *ZERO_SHOT_TASKS)},
}


def outputs(cfg: CollectConfig | AtariCollectConfig | PickPlaceCollectConfig) -> list[Path]:
    """The files a collect config writes: an Atari config one per split it collects, the others one.

    Kept with the configuration, not in :mod:`actionbind.data`, so that the presets depend on no data code;
    :func:`actionbind.data.outputs` is this function."""
    if isinstance(cfg, AtariCollectConfig):
        sizes = {"train": cfg.train, "valid": cfg.valid, "test": cfg.test}
        return [Path(cfg.out_dir) / f"{cfg.game}-{split}.h5" for split, n in sizes.items() if n > 0]
    return [Path(cfg.out)]


def collect_preset_for(path: str | Path) -> str | None:
    """The collect preset that writes ``path`` (as given, relative to the working folder), or None."""
    return next((name for name, (_, c) in COLLECT.items() if Path(path) in outputs(c)), None)


# -- training -------------------------------------------------------------------------------------------
_shapes = TrainConfig(train_data="data/shapes-train.h5", eval_data=("data/shapes-eval.h5",), env="shapes")
_cubes = replace(_shapes, train_data="data/cubes-train.h5", eval_data=("data/cubes-eval.h5",), env="cubes")


def _model(binding: str, encoder: str) -> ModelConfig:
    return ModelConfig(binding=binding, encoder=encoder)


def _atari(game: str, binding: str) -> TrainConfig:
    slots = {"pong": 3, "spaceinvaders": 5}[game]
    return TrainConfig(train_data=f"data/{game}-train.h5", eval_data=(f"data/{game}-test.h5",), env=game,
                       action_encoding="onehot", eval_dedup="mask", eval_unseen=True, hinge_mode="slot_mean",
                       model=ModelConfig(binding=binding, encoder="medium", in_channels=6, num_slots=slots,
                                         embed_dim=4, action_dim=6))


def _pickplace(binding: str, layers: int) -> TrainConfig:
    """Fig. 1 settings: Adam 5e-5, batch 256, 200 epochs, slot-mean hinge, last-epoch weights, s_t and
    s_t+1 in separate encoder passes as in the papers' code (``--encode-passes joint`` is what trains a usable
    model on this data; docs/reproduction.md, pick and place). Evaluated on the four zero-shot tasks' demos."""
    return TrainConfig(train_data="data/pickplace-train.h5", env="pickplace",
                       eval_data=tuple(COLLECT[f"pickplace-demos-{t}"][1].out for t in ZERO_SHOT_TASKS),
                       model=FWMConfig(binding=binding, layers=layers), epochs=200, batch_size=256, lr=5e-5,
                       hinge_mode="slot_mean", select_best=False)


TRAIN: dict[str, tuple[str, TrainConfig]] = {
    "shapes-cswm": ("Table 1, Shapes, C-SWM (action copied to every slot, per-slot hinge)",
                    replace(_shapes, model=_model("copy", "small"))),
    "shapes-soft": ("Table 1, Shapes, Soft attention (value size 512; lr and epochs assumed, docs/protocol.md §C9)",
                    replace(_shapes, model=_model("soft", "small"))),
    "shapes-hard": ("Table 1, Shapes, Hard attention", replace(_shapes, model=_model("hard", "small"))),
    "cubes-cswm": ("Table 1, Cubes, C-SWM", replace(_cubes, model=_model("copy", "large"))),
    "cubes-soft": ("Table 1, Cubes, Soft attention (lr/epochs undocumented: the code defaults, docs/protocol.md §C9)",
                   replace(_cubes, model=_model("soft", "large"))),
    "cubes-hard": ("Table 1, Cubes, Hard attention (lr 1e-4, 200 epochs)",
                   replace(_cubes, model=_model("hard", "large"), lr=1e-4, epochs=200)),
    "shapes-indexed": ("not in Table 1: the original C-SWM setting, object-indexed actions",
                       replace(_shapes, action_encoding="onehot",
                               model=ModelConfig(binding="indexed", encoder="small", action_dim=20))),
    "shapes-cswm-quick": ("quick demo: Shapes C-SWM on the small data sets, 8 epochs",
                          replace(_shapes, train_data="data/shapes-train-small.h5",
                                  eval_data=("data/shapes-eval-small.h5",), epochs=8, model=_model("copy", "small"))),
    "shapes-hard-quick": ("quick demo: Shapes hard attention on the small data sets, 8 epochs",
                          replace(_shapes, train_data="data/shapes-train-small.h5",
                                  eval_data=("data/shapes-eval-small.h5",), epochs=8, model=_model("hard", "small"))),
    "shapes-cswm-demo": ("the demo's C-SWM: Shapes, hidden width 128, lr 1e-3, 10 epochs (not a paper setting)",
                         replace(_shapes, epochs=10, lr=1e-3, model=ModelConfig(binding="copy", hidden=128))),
    "shapes-hard-demo": ("the demo's hard attention: Shapes, hidden width 128, lr 1e-3, 10 epochs (not a paper "
                         "setting)",
                         replace(_shapes, epochs=10, lr=1e-3, model=ModelConfig(binding="hard", hidden=128))),
    **{f"{g}-{b}": (f"Table 1, {name}, {label}", _atari(g, binding))
       for g, name in (("pong", "Pong"), ("spaceinvaders", "Space Invaders"))
       for b, binding, label in (("cswm", "copy", "C-SWM"), ("soft", "soft", "Soft attention"),
                                 ("hard", "hard", "Hard attention"))},
    **{f"pickplace-{b}-l{L}": (f"Fig. 1, pick and place, {label}, {L} GNN layer{'s' if L > 1 else ''}, no edge actions",
                               _pickplace(binding, L))
       for b, binding, label in (("fwm", "copy", "FWM baseline"), ("soft", "soft", "soft attention"))
       for L in (1, 2, 3, 4)},
}

# Table 1 of the paper: [mean, std] over seeds (20 for the grid worlds, 4 for Atari) of each column of
# TABLE1_COLUMNS, in % (slot correlation in [0, 1]).
TABLE1_COLUMNS = (("1", "hits@1"), ("1", "mrr"), ("5", "hits@1"), ("5", "mrr"), ("10", "hits@1"), ("10", "mrr"),
                  ("corr", "slot_correlation"))
PAPER_TABLE1 = {
    "shapes-cswm": [[28.7, 2.6], [42.9, 2.6], [3.7, 0.8], [10.9, 1.6], [1.5, 0.4], [5.4, 1.0], [1.0, 0.0]],
    "shapes-soft": [[30.9, 2.9], [45.7, 2.6], [4.3, 0.8], [12.5, 1.5], [1.7, 0.4], [6.3, 1.0], [1.0, 0.0]],
    "shapes-hard": [[98.7, 5.3], [99.1, 3.6], [95.5, 16.9], [96.3, 14.5], [93.4, 20.5], [94.3, 18.7], [0.08, 0.08]],
    "cubes-cswm": [[32.0, 3.4], [46.3, 3.1], [4.8, 1.2], [13.3, 2.1], [2.0, 0.5], [7.0, 1.4], [1.0, 0.0]],
    "cubes-soft": [[40.8, 12.1], [54.5, 10.6], [9.0, 6.3], [20.0, 8.4], [4.0, 2.9], [11.3, 5.1], [0.99, 0.02]],
    "cubes-hard": [[97.3, 5.9], [98.3, 3.9], [88.8, 18.2], [91.6, 14.3], [79.2, 24.5], [83.3, 20.8], [0.21, 0.18]],
    "pong-cswm": [[93.2, 1.1], [96.3, 0.6], [36.3, 3.8], [49.5, 3.8], [11.2, 2.4], [19.5, 1.8], [0.84, 0.11]],
    "pong-soft": [[93.8, 0.8], [96.6, 0.4], [26.1, 6.3], [38.5, 6.5], [7.3, 4.3], [13.0, 5.6], [0.87, 0.1]],
    "pong-hard": [[92.9, 0.2], [96.2, 0.1], [28.3, 7.1], [41.9, 6.9], [9.6, 3.6], [16.8, 4.7], [0.85, 0.1]],
    "spaceinvaders-cswm": [[97.1, 0.2], [98.5, 0.1], [86.0, 0.9], [91.7, 0.5], [74.9, 1.7], [83.4, 1.0],
                           [0.82, 0.13]],
    "spaceinvaders-soft": [[96.7, 0.6], [98.3, 0.3], [86.2, 0.8], [91.7, 0.5], [76.2, 0.7], [84.0, 0.3],
                           [0.67, 0.05]],
    "spaceinvaders-hard": [[96.8, 0.7], [98.3, 0.3], [84.0, 1.3], [90.2, 0.8], [73.9, 2.0], [82.3, 1.2], [0.8, 0.13]],
}
TABLE1_SEEDS = {"shapes": 20, "cubes": 20, "pong": 4, "spaceinvaders": 4}
"""Seeds behind each environment's rows of Table 1."""


# Fig. 1 of the paper (zero-shot tasks, 4 seeds, read off the plot): {preset: (RMSE cm, Hits@1 %)}.
PAPER_FIG1 = {"pickplace-fwm-l1": (4.2, 27.0), "pickplace-fwm-l2": (1.92, 95.5), "pickplace-fwm-l3": (1.58, 96.5),
              "pickplace-fwm-l4": (1.55, 97.0), "pickplace-soft-l1": (1.43, 90.5), "pickplace-soft-l2": (1.36, 96.3),
              "pickplace-soft-l3": (1.41, 97.7), "pickplace-soft-l4": (1.38, 97.8)}


def paper_preset(preset: str) -> str:
    """The Table 1 row a reduced setting stands in for: ``shapes-hard-quick`` and ``shapes-hard-demo`` ->
    ``shapes-hard``."""
    for suffix in ("-quick", "-demo"):
        preset = preset.removesuffix(suffix)
    return preset


def paper_row(preset: str) -> dict | None:
    """Table 1 values of a preset in the shape of an eval result (fractions), or None."""
    row = PAPER_TABLE1.get(paper_preset(preset))
    if row is None:
        return None
    out: dict = {"horizons": {}, "slot_correlation": row[-1][0]}
    for (h, metric), (mean, _) in zip(TABLE1_COLUMNS[:-1], row):
        out["horizons"].setdefault(h, {})[metric] = mean / 100
    return out


def get(table: dict, name: str, kind: str):
    if name not in table:
        raise UsageError(f"unknown {kind} preset {name!r}"
                              + (suggest(name, table) or f"; known: {', '.join(table)}"))
    return table[name][1]
