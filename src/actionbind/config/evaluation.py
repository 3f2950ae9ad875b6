"""The settings of ``actionbind eval``: ranking and slot correlation (grid worlds, Atari), and the factored
model's position probe and action-sequence ranking (pick and place)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from actionbind.config.training import Precision
from actionbind.errors import ActionbindError
from actionbind.validation import choice, device_name, non_negative, positive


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
