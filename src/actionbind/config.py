"""Configuration as frozen dataclasses: the model, training and evaluation settings.

Every field carries a one-line docstring (shown by ``actionbind train --help``). Named paper settings are in
:mod:`actionbind.presets`. The resolved config is saved as ``config.json`` in every run folder.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from actionbind.errors import ActionbindError
from actionbind.kinds import DEFAULT_KIND, KINDS, binding_names, config_classes, spec_for
from actionbind.validation import _flag, choice, device_name, file_name, non_negative, positive

NAME_MAX = 255
"""The longest file or folder name, in bytes, that Linux, macOS and Windows file systems accept (NAME_MAX)."""

EncoderKind = Literal["small", "medium", "large"]
Precision = Literal["auto", "fp32", "bf16", "fp16"]


@dataclass(frozen=True)
class ModelConfig:
    """The image world model of the grid worlds and Atari (C-SWM with an action binding)."""

    kind: Literal["cswm"] = "cswm"
    """Model kind tag (its spec: ``actionbind.kinds.KINDS``)."""
    binding: str = "hard"
    """How the action reaches the slots: copy (C-SWM baseline), indexed (object-indexed), soft or hard
    attention; any binding registered for cswm models is accepted (actionbind.kinds.register_binding)."""
    encoder: EncoderKind = "small"
    """Object extractor: small (Shapes), medium (Atari), large (Cubes)."""
    in_channels: int = 3
    """Image channels of one observation (3 for the grid worlds, 6 for two stacked Atari frames)."""
    image_size: int = 50
    """Side length of the square observation."""
    num_slots: int = 5
    """K, the number of object slots."""
    embed_dim: int = 2
    """D, the size of each slot embedding."""
    action_dim: int = 14
    """A, the size of the action vector fed to the model (14 position-based; 20 indexed; 6 Atari one-hot)."""
    hidden: int = 512
    """Hidden width of the object MLP, the GNN and the attention MLPs."""
    cnn_hidden: int = 32
    """Channels of the object-extractor CNN."""
    value_dim: int = 512
    """Output size of the soft-attention value MLP (the per-slot action size of the soft GNN)."""
    keep_unused_value: bool = False
    """Hard attention: build the value MLP the original code builds but never uses (parameter-count parity)."""

    def __post_init__(self):
        choice(self, "binding", binding_names(self.kind), prefix="model.")
        if self.encoder not in ("small", "medium", "large"):
            raise ActionbindError(f"model.encoder must be small, medium or large, got {self.encoder!r}")
        if self.binding == "indexed" and self.action_dim != 4 * self.num_slots:
            raise ActionbindError(f"indexed binding needs action_dim = 4*num_slots = {4 * self.num_slots}, "
                                  f"got {self.action_dim}")
        positive(self, "in_channels", "image_size", "num_slots", "embed_dim", "action_dim", "hidden", "cnn_hidden",
                 "value_dim", prefix="model.")
        patch = {"small": 10, "medium": 5, "large": 1}[self.encoder]
        if self.image_size % patch:
            raise ActionbindError(f"--model.image-size must be a multiple of {patch} for the {self.encoder} encoder, "
                                  f"got {self.image_size}")


@dataclass(frozen=True)
class FWMConfig:
    """The factored world model of the pick-and-place benchmark (``docs/protocol.md``, pick and place)."""

    kind: Literal["fwm"] = "fwm"
    """Model kind tag (its spec: ``actionbind.kinds.KINDS``)."""
    binding: str = "copy"
    """copy: the action goes to every slot (the paper's Fig. 1 baseline); soft: soft action attention; any
    binding registered for fwm models is accepted (actionbind.kinds.register_binding)."""
    layers: int = 1
    """L, the number of residual GNN layers with separate weights (the paper sweeps 1-4)."""
    embed_dim: int = 8
    """Dz, the size of each object latent (a [D] choice; sweep 4, 8, 16, 32)."""
    num_slots: int = 6
    """K, the number of objects (six cubes)."""
    in_channels: int = 14
    """Channels of one object's crop (RGB + 4 coordinate channels, two views)."""
    crop_size: int = 18
    """Side length of an object crop; the encoder's convs take 18 to 1 px."""
    action_type_bit: bool = False
    """Append the pick/place bit to the normalised (x, y) (Da = 3 instead of 2)."""
    hidden: int = 512
    """Hidden width of the FC head, the GNN MLPs and the attention MLPs."""
    edge_dim: int = 512
    """Output size of the edge MLP."""
    value_dim: int = 512
    """Soft attention: size of the value MLP's output, the per-slot action of the node MLP."""
    edge_actions: bool = False
    """Feed the raw action to the edge MLP too (FWM's default; off in the paper's binding experiment)."""
    attention_per_layer: bool = False
    """Soft attention: recompute alpha from y_{l-1} in every layer instead of once from z per transition."""
    xavier_init: bool = False
    """Xavier-uniform conv weights (zero bias) instead of PyTorch's defaults."""

    @property
    def action_dim(self) -> int:
        return 3 if self.action_type_bit else 2

    def __post_init__(self):
        choice(self, "binding", binding_names(self.kind), prefix="model.")
        positive(self, "layers", "embed_dim", "num_slots", "in_channels", "hidden", "edge_dim", "value_dim",
                 prefix="model.")
        if self.crop_size != 18:
            raise ActionbindError(f"--model.crop-size must be 18 (the encoder's convs take 18 px to 1), "
                                  f"got {self.crop_size}")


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



@dataclass(frozen=True)
class CollectConfig:
    env_id: str = "actionbind/ShapesTrain-v0"
    """Gymnasium id of a grid world (actionbind/ShapesTrain-v0, ...Eval-v0, CubesTrain-v0, CubesEval-v0)."""
    episodes: int = 1000
    """Number of episodes (episode length comes from the env id)."""
    seed: int = 1
    """Collection seed (the paper: 1 for train sets, 2 for eval sets)."""
    out: str = "data/shapes-train.h5"
    """Output HDF5 file (written to <out>.partial, renamed when complete)."""
    legacy: bool = False
    """Reproduce the paper's exact episodes (original RNG scheme; single process)."""
    renderer: Literal["fast", "reference"] = "fast"
    """Cubes renderer: fast sprite compositor or the matplotlib reference."""
    workers: int = 1
    """Worker processes (default mode only; results do not depend on it)."""

    def __post_init__(self):
        positive(self, "episodes", "workers")
        non_negative(self, "seed")
        choice(self, "renderer", ("fast", "reference"))
        file_name(self, "out", "dataset file")
        if self.legacy and self.workers > 1:
            raise ActionbindError("--legacy reproduces the paper's episodes in one process: use --workers 1")


@dataclass(frozen=True)
class AtariCollectConfig:
    game: str = "pong"
    """pong or spaceinvaders."""
    out_dir: str = "data"
    """Folder for <game>-train.h5, <game>-valid.h5 and <game>-test.h5."""
    train: int = 10000
    """Training episodes (10 recorded steps each)."""
    valid: int = 1000
    """Validation episodes."""
    test: int = 1000
    """Test episodes."""
    seeds: tuple[int, int, int] = (1, 2, 3)
    """Seeds of the train, valid and test splits."""
    eps: float = 0.5
    """Epsilon of the epsilon-greedy warm-start policy."""
    policy: Literal["scripted", "uniform"] = "scripted"
    """Warm-start policy: the game's scripted RAM controller, or uniform random."""
    workers: int = 1
    """Worker processes (results do not depend on it)."""

    def __post_init__(self):
        choice(self, "game", ("pong", "spaceinvaders"))
        choice(self, "policy", ("scripted", "uniform"))
        non_negative(self, "train", "valid", "test")
        positive(self, "workers")
        if not 0.0 <= self.eps <= 1.0:
            raise ActionbindError(f"--eps must lie in [0, 1], got {self.eps!r}")
        if len(self.seeds) != 3 or min(self.seeds) < 0:
            raise ActionbindError(f"--seeds must be three non-negative seeds (train, valid, test), got {self.seeds}")
        file_name(self, "out_dir", "folder")


@dataclass(frozen=True)
class EvalConfig:
    run: str = ""
    """Run folder written by `actionbind train`."""
    data: str = ""
    """Eval dataset (default: the run's eval_data)."""
    horizons: tuple[int, ...] = (1, 5, 10)
    """Rollout lengths to rank at."""
    ks: tuple[int, ...] = (1, 5, 10)
    """Report Hits@k for these k."""
    dedup: Literal["run", "none", "mask", "rank1"] = "run"
    """Dedup of candidates with the target's state id: none, mask or rank1; run (default): the run's own
    --eval-dedup, as its end-of-training evaluation used (none for the grid worlds, mask for Atari)."""
    ties: Literal["optimistic", "pessimistic"] = "optimistic"
    """Tie rule: optimistic (the positive wins ties, as the paper's code) or pessimistic."""
    negatives: int = 0
    """Rank against this many random negatives per target (0: all other eval episodes)."""
    correlation: bool = True
    """Also compute slot correlation over every eval frame."""
    embeddings: str = ""
    """Save predicted/target/all embeddings to this .npz file."""
    unseen_in: str = ""
    """Train split to score against as well: each horizon also reports Hits@k / MRR over only the queries
    (obs_0, actions, obs_h) that it does not hold verbatim (`actionbind overlap`; Pong's one-step queries)."""
    weights: str = "model.safetensors"
    """Weights file in the run folder (model.safetensors: selected; last.safetensors: last epoch)."""
    save: bool = True
    """Write the results into the run folder (eval.json, a metrics.jsonl line), which needs the folder free;
    --no-save only prints them, and so evaluates a run that is still training (its weights as of its last
    finished epoch). A model file of the zoo is never written to."""
    json: str = ""
    """Also write the whole results (JSON) to this file."""
    batch: int = 1000
    """Episodes per forward batch."""
    device: str = "auto"
    """auto, cpu or cuda."""
    precision: Precision = "fp32"
    """Numerics of the forward passes (distances are always fp32)."""

    def __post_init__(self):
        if not self.horizons or not self.ks:
            raise ActionbindError("--horizons and --ks must name at least one value each")
        for name in ("horizons", "ks"):
            if any(isinstance(v, bool) or v < 1 for v in getattr(self, name)):
                raise ActionbindError(f"--{name} must be integers >= 1, got {getattr(self, name)}")
        non_negative(self, "negatives")
        positive(self, "batch")
        choice(self, "dedup", ("run", "none", "mask", "rank1"))
        choice(self, "ties", ("optimistic", "pessimistic"))
        choice(self, "precision", ("auto", "fp32", "bf16", "fp16"))
        device_name(self)
        if self.embeddings and self.embeddings.endswith("/"):
            raise ActionbindError(f"--embeddings must name a .npz file, got {self.embeddings!r}")


@dataclass(frozen=True)
class PickPlaceCollectConfig:
    kind: Literal["train", "demos"] = "train"
    """train: noisy-expert tower-of-4 transitions; demos: successful noiseless expert demonstrations."""
    task: str = "tower"
    """Task of the demos: tower, wall, stairs, two-towers, three-towers (train data is always tower)."""
    transitions: int = 200_000
    """Training transitions (the paper: 200k)."""
    episodes: int = 100
    """Successful demos per task."""
    seed: int = 0
    """Collection seed (demos draw from their own seed stream, disjoint from training)."""
    out: str = "data/pickplace-train.h5"
    """Output HDF5 file; finished chunks live in <out>.parts/ until the merge, so a rerun resumes."""
    workers: int = 1
    """Worker processes, each with its own PyBullet client (results do not depend on it)."""
    states: str = ""
    """Folder of the state shards (empty: <out>.states/): the simulator state of every stored state, one shard
    per chunk, kept after the merge; a chunk whose shard is there is drawn from it, not simulated."""
    from_states: bool = False
    """Rebuild out from the shards in --states without simulating (rendering only: minutes for 200k
    transitions); a missing or damaged shard is an error. The datasets equal the collection's."""

    def __post_init__(self):
        choice(self, "kind", ("train", "demos"))
        choice(self, "task", ("tower", "wall", "stairs", "two-towers", "three-towers"))
        positive(self, "transitions", "episodes", "workers")
        non_negative(self, "seed")
        file_name(self, "out", "dataset file")
        file_name(self, "states", "folder", required=False)


@dataclass(frozen=True)
class FWMEvalConfig:
    """`actionbind eval RUN` for a factored (pick-and-place) run: position probe, action ranking, attention."""

    run: str = ""
    """Run folder of a model_kind fwm run."""
    data: tuple[str, ...] = ()
    """Demo files (one task each, `actionbind collect pickplace-demos-*`); default the run's eval_data."""
    probe_data: str = ""
    """Pick-and-place file whose states train the probe (default: the run's train_data)."""
    probe_states: int = 0
    """Train the probe on at most this many states, the first ones (0: all)."""
    probe_epochs: int = 5
    """Probe epochs (FWM: 5)."""
    probe_lr: float = 1e-3
    """Probe Adam learning rate."""
    probe_batch: int = 256
    """Probe mini-batch size (objects are batched as states x slots)."""
    probe_hidden: int = 256
    """Hidden width of the probe MLP Dz -> h -> h -> 3."""
    ranking: bool = True
    """Run the action-sequence ranking."""
    eps_cm: tuple[float, ...] = (3.0,)
    """Perturbation radii in cm (default 3, docs/protocol.md §P9; FWM Fig. 6 sweeps 2-6)."""
    copies: int = 10
    """Perturbed copies (negatives) per demo."""
    max_tries: int = 50
    """Resamples allowed per copy whose replay still reaches the goal; a demo hitting the cap is dropped."""
    simulate: bool = True
    """Replay perturbed copies in the simulator (PyBullet) and resample those that reach the goal."""
    workers: int = 1
    """Processes replaying perturbed copies, one simulator each (the copies do not depend on it)."""
    negatives_cache: str = "auto"
    """Cache of the simulated copies (model-independent): auto (<demos>.negatives/ beside each file), "" off, or a
    folder."""
    attention_demos: int = 3
    """Soft attention: demos per file plotted to attention-<task>.png (weights of all demos go to the .npz)."""
    seed: int = 0
    """Seed of the probe and of the perturbations."""
    weights: str = "model.safetensors"
    """Weights file in the run folder."""
    save: bool = True
    """Write the results, the probe and the attention files into the run folder, which needs the folder free;
    --no-save only prints the results, and so evaluates a run that is still training."""
    json: str = ""
    """Also write the whole results (JSON) to this file."""
    batch: int = 1024
    """States per encoder batch."""
    device: str = "auto"
    """auto, cpu or cuda."""

    def __post_init__(self):
        positive(self, "copies", "max_tries", "probe_batch", "workers", "probe_lr", "probe_hidden", "batch")
        non_negative(self, "probe_epochs", "probe_states", "attention_demos", "seed")
        if not self.eps_cm or any(not math.isfinite(e) or e <= 0 for e in self.eps_cm):
            raise ActionbindError(f"--eps-cm must be positive radii, got {self.eps_cm}")
        device_name(self)
