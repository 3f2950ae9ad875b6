"""What a run reports beyond its own folder's files: the evaluation as TensorBoard scalars and hyper-parameters,
and the optional Weights & Biases tracker (``--track``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from actionbind.atomic import read_jsonl
from actionbind.config import TrainConfig, to_dict
from actionbind.errors import ActionbindError
from actionbind.runs.load import load_config


def flat_metrics(evaluation: dict) -> dict[str, float]:
    """The headline numbers of an evaluation as flat ``eval/...`` scalars (TensorBoard, trackers)."""
    out: dict[str, float] = {}
    for h, res in evaluation.get("horizons", {}).items():
        for k, v in res.items():
            if isinstance(v, (int, float)) and k != "duplicate_pairs":
                out[f"eval/{h}-step/{k}"] = float(v)
    for key in ("slot_correlation",):
        if key in evaluation:
            out[f"eval/{key}"] = float(evaluation[key])
    for k in ("accuracy", "mean_weight", "tracked_accuracy"):
        if k in evaluation.get("binding", {}):
            out[f"eval/binding_{k}"] = float(evaluation["binding"][k])
    for task, res in {**evaluation.get("tasks", {}), **({"zero_shot": evaluation["zero_shot"]}
                                                       if "zero_shot" in evaluation else {})}.items():
        out[f"eval/{task}/rmse_cm"] = float(res["position"]["rmse"])
        for eps, rk in res.get("ranking", {}).items():
            if "hits@1" in rk:
                out[f"eval/{task}/hits@1_{eps}"] = float(rk["hits@1"])
    return out


def log_evaluation(run_dir: str | os.PathLike, evaluation: dict) -> None:
    """Add an end-of-training evaluation to the run's TensorBoard: ``eval/...`` scalars at the last step and
    the run's hyper-parameters beside them (``add_hparams``), and to its tracker when one is configured."""
    from torch.utils.tensorboard import SummaryWriter

    cfg, preset = load_config(run_dir)
    metrics = flat_metrics(evaluation)
    step = max((r.get("step", 0) for r in read_jsonl(Path(run_dir) / "metrics.jsonl") if "epoch" in r), default=0)
    tb = SummaryWriter(str(Path(run_dir) / "tb"))
    for k, v in metrics.items():
        tb.add_scalar(k, v, step)
    hparams = {k: v for k, v in _flatten(to_dict(cfg)).items() if isinstance(v, (int, float, str, bool))}
    tb.add_hparams({"preset": preset, **hparams}, {f"hparam/{k}": v for k, v in metrics.items()},
                   run_name="hparams")
    tb.close()
    if cfg.track:
        tracker = Tracker(cfg, Path(run_dir))
        tracker.log(metrics, step=step)
        tracker.finish()


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        elif isinstance(v, (tuple, list)) and all(isinstance(x, str) for x in v):
            out[f"{prefix}{k}"] = ",".join(v)             # file lists (eval_data) as one hparam string
        else:
            out[f"{prefix}{k}"] = v
    return out


class Tracker:
    """Optional Weights & Biases logging of a run (``--track``; ``pip install -e ".[track]"``): the config and
    the scalars TensorBoard gets (``train/<part>`` every ``log_every`` steps, ``epoch/<name>``, the evaluation),
    under the run folder's name (resumed runs continue the same W&B run)."""

    @staticmethod
    def require():
        """The wandb module, or a one-line error naming the extra to install."""
        try:
            import wandb
        except ImportError:
            raise ActionbindError('--track needs Weights & Biases: pip install -e ".[track]"') from None
        return wandb

    def __init__(self, cfg: TrainConfig, run_dir: Path):
        wandb = self.require()
        self._wandb = wandb
        # W&B's files go where WANDB_DIR says, as everywhere else W&B runs; else into the run folder
        self._run = wandb.init(project=cfg.track_project, name=run_dir.name, id=run_dir.name.replace("__", "-"),
                               resume="allow", config=to_dict(cfg), dir=os.environ.get("WANDB_DIR") or str(run_dir))

    def log(self, scalars: dict[str, float], step: int) -> None:
        """Log scalars at a training step."""
        self._run.log(scalars, step=step)

    def finish(self) -> None:
        """Close the W&B run."""
        self._run.finish()
