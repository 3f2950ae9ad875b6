"""The settings of one training run (``actionbind train``), and reading them back from a run's ``config.json``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from actionbind.config.models import FWMConfig, ModelConfig
from actionbind.errors import ActionbindError
from actionbind.kinds import DEFAULT_KIND, KINDS, config_classes, spec_for
from actionbind.validation import _flag, choice, device_name, file_name, non_negative, positive

NAME_MAX = 255
"""The longest file or folder name, in bytes, that Linux, macOS and Windows file systems accept (NAME_MAX)."""

Precision = Literal["auto", "fp32", "bf16", "fp16"]


@dataclass(frozen=True)
class TrainConfig:
    train_data: str = "data/shapes-train.h5"
    """HDF5 training dataset written by `actionbind collect`."""
    eval_data: tuple[str, ...] = ()
    """Evaluated with the selected weights when training ends: one dataset for the grid worlds and Atari; for
    pick and place the demo files (one task each), whose pooled zero-shot results are Fig. 1's. Empty: no
    evaluation (a single path is accepted as a one-file tuple)."""
    env: str = ""
    """Environment family of the data (shapes, cubes, pong, spaceinvaders, pickplace): every data file's env id
    is checked against it before training (empty: not checked)."""
    eval_dedup: Literal["none", "mask", "rank1"] = "none"
    """Dedup by state id in that evaluation: none (grid worlds, as the paper's code) or mask (Atari)."""
    eval_unseen: bool = False
    """That evaluation also scores, per horizon, only the queries the train data does not hold verbatim
    (`unseen`; on for Atari, whose Pong test split shares 14.5% of its one-step queries with train)."""
    model: ModelConfig | FWMConfig = field(default_factory=ModelConfig)
    """The world model: an image world model (grid worlds, Atari; kind cswm) or the factored pick-and-place
    model (kind fwm). Presets pick the kind; its fields are overridden as --model.<field>."""
    action_encoding: Literal["position", "onehot"] = "position"
    """How raw actions become vectors: position (the paper's 14-dim grid-world vector) or onehot."""
    epochs: int = 100
    """Training epochs."""
    batch_size: int = 1024
    """Mini-batch size (the last batch of an epoch is smaller; drop_last=False)."""
    lr: float = 5e-4
    """Adam learning rate (betas 0.9/0.999, eps 1e-8, no weight decay, no schedule)."""
    sigma: float = 0.5
    """Energy scale: distances are multiplied by 0.5 / sigma**2."""
    hinge: float = 1.0
    """Margin gamma of the negative hinge."""
    hinge_mode: Literal["per_slot", "slot_mean"] = "per_slot"
    """per_slot: hinge on each slot's distance (the paper's grid-world code); slot_mean: hinge on the slot-mean
    distance (C-SWM, and the code that made and trained on the Atari data; the Atari and pick-and-place presets)."""
    encode_passes: Literal["separate", "joint"] = "separate"
    """separate: o_t and o_t+1 in two encoder passes, each with its own BatchNorm batch statistics (the papers'
    code); joint: one pass over both, so train-mode statistics match what eval mode sees. On pick-and-place
    data, where every episode's first state occurs only as o_t and its last only as o_t+1, separate passes let
    a model learn the passes' systematic statistics gap, which eval mode does not reproduce
    (docs/reproduction.md, pick and place)."""
    fit_check: int = 2048
    """After every epoch, the eval-mode one-step fit on this many training transitions (a fixed sample drawn
    from --seed, not from the training RNG streams): the mean squared latent error of the prediction against
    that of predicting no change, in metrics.jsonl (``fit_eval``) beside the train-mode error of the epoch's
    batches (``fit_train``). A model that fits in train mode but not here depends on BatchNorm's batch
    statistics (0: off)."""
    seed: int = 0
    """Training seed (weights, shuffling, negatives); the paper uses 0..19."""
    precision: Precision = "auto"
    """auto: bf16 autocast on CPUs with AMX/AVX512-BF16, on CUDA bf16 AMP (fp16 with a gradient scaler
    where the GPU lacks bf16), else fp32."""
    kernels: Literal["auto", "compiled", "eager", "reference"] = "auto"
    """CPU kernels of C-SWM training steps: compiled (the edge MLP, the MLPs' hidden blocks and the patch gather
    fused by torch.compile for large batches; needs a C++ compiler), eager, or auto (compiled where a compiler
    works and the batch reaches a kernel's size threshold, else eager; always eager on CUDA and for the factored
    model); reference runs the original code's structure (slow; for checks). Same maths every way; recorded in
    the run metadata."""
    device: str = "auto"
    """auto (CUDA when available, else CPU), cpu or cuda."""
    threads: int = 0
    """CPU threads for torch (0: torch's default)."""
    max_train_episodes: int = 0
    """Use only the first N training episodes (0: all)."""
    select_best: bool = True
    """Keep the weights of the epoch with the lowest training loss, as the paper's code does."""
    out_dir: str = "runs"
    """Parent folder of run folders."""
    run_name: str = ""
    """Run folder name (default: <preset>__seed<seed>__<time>)."""
    log_every: int = 20
    """Log batch-level scalars every N steps."""
    track: bool = False
    """Also log to Weights & Biases (needs the [track] extra; set WANDB_MODE=offline to log locally)."""
    track_project: str = "actionbind"
    """W&B project of --track."""

    def __post_init__(self):
        classes = config_classes()
        if not isinstance(self.model, classes):
            raise ActionbindError(f"model must be one of {', '.join(c.__name__ for c in classes)}, "
                                  f"got {type(self.model).__name__}")
        for name in ("epochs", "batch_size", "log_every", "threads", "max_train_episodes", "seed", "fit_check"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ActionbindError(f"{_flag('', name)} must be an integer, got {v!r}")
        positive(self, "epochs", "batch_size", "lr", "sigma", "log_every")
        non_negative(self, "hinge", "threads", "max_train_episodes", "seed", "fit_check")
        choice(self, "hinge_mode", ("per_slot", "slot_mean"))
        choice(self, "encode_passes", ("separate", "joint"))
        choice(self, "precision", ("auto", "fp32", "bf16", "fp16"))
        choice(self, "kernels", ("auto", "compiled", "eager", "reference"))
        choice(self, "action_encoding", ("position", "onehot"))
        choice(self, "eval_dedup", ("none", "mask", "rank1"))
        choice(self, "env", ("", "shapes", "cubes", "pong", "spaceinvaders", "pickplace"))
        device_name(self)
        file_name(self, "train_data", "dataset file")
        paths = (self.eval_data,) if isinstance(self.eval_data, str) else tuple(self.eval_data)
        object.__setattr__(self, "eval_data", tuple(p for p in paths if p))   # "" (--eval-data "") is none
        for p in self.eval_data:
            if not isinstance(p, str) or "\0" in p:
                raise ActionbindError(f"--eval-data must name dataset files, got {p!r}")
        file_name(self, "out_dir", "folder")
        if "/" in self.run_name or self.run_name in (".", ".."):
            raise ActionbindError(f"--run-name must be a folder name (no '/'), got {self.run_name!r}")
        if len(self.run_name.encode()) > NAME_MAX:
            raise ActionbindError(f"--run-name must be at most {NAME_MAX} bytes long (the longest file name of "
                                  f"most file systems), got {len(self.run_name.encode())}")


def to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def _fields(cls: type, d: dict[str, Any], where: str) -> dict[str, Any]:
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ActionbindError(f"unknown {where} field(s) {sorted(unknown)}")
    return d


def train_config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """A TrainConfig from its dict (``config.json``). Also reads the layout before the model kind became a tag
    of ``model`` (``model_kind`` with ``model`` and ``fwm`` beside each other)."""
    d = dict(d)
    sections = {spec.legacy_key for spec in KINDS.values()} - {"model"}    # beside ``model``: only earlier layouts
    if "model_kind" in d or sections & d.keys():              # the earlier layout
        kind = d.pop("model_kind", DEFAULT_KIND)
        sections = {spec.legacy_key: d.pop(spec.legacy_key, {}) for spec in KINDS.values()}
        model_d = dict(sections[spec_for(kind).legacy_key], kind=kind)
    else:
        model_d = dict(d.pop("model", {}))
        model_d.setdefault("kind", DEFAULT_KIND)
    cls = spec_for(model_d["kind"]).load("config")
    model = cls(**_fields(cls, model_d, "model"))
    return TrainConfig(model=model, **_fields(TrainConfig, d, "config"))
