"""Named settings of the paper. Each preset says which table row it targets (``shared/spec``).

Training presets are full :class:`TrainConfig` values; any field can be overridden on the command line,
e.g. ``actionbind train shapes-hard --seed 3 --epochs 50``.
"""

from __future__ import annotations

from dataclasses import replace

from actionbind.config import (AtariCollectConfig, CollectConfig, FWMConfig, ModelConfig, PickPlaceCollectConfig,
                               TrainConfig)
from actionbind.errors import ActionbindError

# -- data -----------------------------------------------------------------------------------------------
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
                        PickPlaceCollectConfig("train", workers=2)),
    "pickplace-train-small": ("pick and place, CPU-sized: 10k training transitions, seed 0",
                              PickPlaceCollectConfig("train", transitions=10_000, out="data/pickplace-train-small.h5",
                                                     workers=2)),
    **{f"pickplace-demos-{t}": (f"pick and place: 100 successful {t} expert demos (zero-shot eval)"
                                if t != "tower" else "pick and place: 100 successful tower demos (training task)",
                                PickPlaceCollectConfig("demos", task=t, seed=1, out=f"data/pickplace-demos-{t}.h5"))
       for t in ("tower", "wall", "stairs", "two-towers", "three-towers")},
}

# -- training -------------------------------------------------------------------------------------------
_shapes = TrainConfig(train_data="data/shapes-train.h5", eval_data="data/shapes-eval.h5")
_cubes = replace(_shapes, train_data="data/cubes-train.h5", eval_data="data/cubes-eval.h5")


def _model(binding: str, encoder: str) -> ModelConfig:
    return ModelConfig(binding=binding, encoder=encoder)


def _atari(game: str, binding: str) -> TrainConfig:
    slots = {"pong": 3, "spaceinvaders": 5}[game]
    return TrainConfig(train_data=f"data/{game}-train.h5", eval_data=f"data/{game}-test.h5",
                       action_encoding="onehot", eval_dedup="mask",
                       model=ModelConfig(binding=binding, encoder="medium", in_channels=6, num_slots=slots,
                                         embed_dim=4, action_dim=6))


def _pickplace(binding: str, layers: int) -> TrainConfig:
    """Fig. 1 settings (spec §8): Adam 5e-5, batch 256, 200 epochs, slot-mean hinge, last-epoch weights, s_t and
    s_t+1 in separate encoder passes as in the papers' code (``--encode-passes joint`` is what trains a usable
    model on this data; see the README's pick-and-place results)."""
    return TrainConfig(train_data="data/pickplace-train.h5", model_kind="fwm",
                       fwm=FWMConfig(binding=binding, layers=layers), epochs=200, batch_size=256, lr=5e-5,
                       hinge_mode="slot_mean", select_best=False)


TRAIN: dict[str, tuple[str, TrainConfig]] = {
    "shapes-cswm": ("Table 1, Shapes, C-SWM (action copied to every slot, per-slot hinge)",
                    replace(_shapes, model=_model("copy", "small"))),
    "shapes-soft": ("Table 1, Shapes, Soft attention (value size 512; settings assumed as the spec says)",
                    replace(_shapes, model=_model("soft", "small"))),
    "shapes-hard": ("Table 1, Shapes, Hard attention", replace(_shapes, model=_model("hard", "small"))),
    "cubes-cswm": ("Table 1, Cubes, C-SWM", replace(_cubes, model=_model("copy", "large"))),
    "cubes-soft": ("Table 1, Cubes, Soft attention (lr/epochs undocumented; 5e-4 / 100 assumed)",
                   replace(_cubes, model=_model("soft", "large"))),
    "cubes-hard": ("Table 1, Cubes, Hard attention (lr 1e-4, 200 epochs)",
                   replace(_cubes, model=_model("hard", "large"), lr=1e-4, epochs=200)),
    "shapes-indexed": ("not in Table 1: the original C-SWM setting, object-indexed actions",
                       replace(_shapes, action_encoding="onehot",
                               model=ModelConfig(binding="indexed", encoder="small", action_dim=20))),
    "shapes-cswm-quick": ("quick demo: Shapes C-SWM on the small data sets, 8 epochs",
                          replace(_shapes, train_data="data/shapes-train-small.h5",
                                  eval_data="data/shapes-eval-small.h5", epochs=8, model=_model("copy", "small"))),
    "shapes-hard-quick": ("quick demo: Shapes hard attention on the small data sets, 8 epochs",
                          replace(_shapes, train_data="data/shapes-train-small.h5",
                                  eval_data="data/shapes-eval-small.h5", epochs=8, model=_model("hard", "small"))),
    **{f"{g}-{b}": (f"Table 1, {name}, {label}", _atari(g, binding))
       for g, name in (("pong", "Pong"), ("spaceinvaders", "Space Invaders"))
       for b, binding, label in (("cswm", "copy", "C-SWM"), ("soft", "soft", "Soft attention"),
                                 ("hard", "hard", "Hard attention"))},
    **{f"pickplace-{b}-l{L}": (f"Fig. 1, pick and place, {label}, {L} GNN layer{'s' if L > 1 else ''}, no edge actions",
                               _pickplace(binding, L))
       for b, binding, label in (("fwm", "copy", "FWM baseline"), ("soft", "soft", "soft attention"))
       for L in (1, 2, 3, 4)},
}

# Table 1 of the paper (mean over seeds, %): {preset: {horizon: (H@1, MRR)}, "corr": slot correlation}.
PAPER_TABLE1 = {
    "shapes-cswm": {1: (28.7, 42.9), 5: (3.7, 10.9), 10: (1.5, 5.4), "corr": 1.00},
    "shapes-soft": {1: (30.9, 45.7), 5: (4.3, 12.5), 10: (1.7, 6.3), "corr": 1.00},
    "shapes-hard": {1: (98.7, 99.1), 5: (95.5, 96.3), 10: (93.4, 94.3), "corr": 0.08},
    "cubes-cswm": {1: (32.0, 46.3), 5: (4.8, 13.3), 10: (2.0, 7.0), "corr": 1.00},
    "cubes-soft": {1: (40.8, 54.5), 5: (9.0, 20.0), 10: (4.0, 11.3), "corr": 0.99},
    "cubes-hard": {1: (97.3, 98.3), 5: (88.8, 91.6), 10: (79.2, 83.3), "corr": 0.21},
    "pong-cswm": {1: (93.2, 96.3), 5: (36.3, 49.5), 10: (11.2, 19.5), "corr": 0.84},
    "pong-soft": {1: (93.8, 96.6), 5: (26.1, 38.5), 10: (7.3, 13.0), "corr": 0.87},
    "pong-hard": {1: (92.9, 96.2), 5: (28.3, 41.9), 10: (9.6, 16.8), "corr": 0.85},
    "spaceinvaders-cswm": {1: (97.1, 98.5), 5: (86.0, 91.7), 10: (74.9, 83.4), "corr": 0.82},
    "spaceinvaders-soft": {1: (96.7, 98.3), 5: (86.2, 91.7), 10: (76.2, 84.0), "corr": 0.67},
    "spaceinvaders-hard": {1: (96.8, 98.3), 5: (84.0, 90.2), 10: (73.9, 82.3), "corr": 0.80},
}


# Fig. 1 of the paper (zero-shot tasks, 4 seeds, read off the plot): {preset: (RMSE cm, Hits@1 %)}.
PAPER_FIG1 = {"pickplace-fwm-l1": (4.2, 27.0), "pickplace-fwm-l2": (1.92, 95.5), "pickplace-fwm-l3": (1.58, 96.5),
              "pickplace-fwm-l4": (1.55, 97.0), "pickplace-soft-l1": (1.43, 90.5), "pickplace-soft-l2": (1.36, 96.3),
              "pickplace-soft-l3": (1.41, 97.7), "pickplace-soft-l4": (1.38, 97.8)}


def paper_row(preset: str) -> dict | None:
    """Table 1 values of a preset in the shape of an eval result (fractions), or None."""
    base = preset.removesuffix("-quick")
    row = PAPER_TABLE1.get(base)
    if row is None:
        return None
    return {"horizons": {str(h): {"hits@1": row[h][0] / 100, "mrr": row[h][1] / 100} for h in (1, 5, 10)},
            "slot_correlation": row["corr"]}


def get(table: dict, name: str, kind: str):
    if name not in table:
        raise ActionbindError(f"unknown {kind} preset {name!r}; known: {', '.join(table)}")
    return table[name][1]
