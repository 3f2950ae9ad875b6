"""Run folders: everything a run needs to be understood, resumed and evaluated later.

::

    runs/<name>/
        config.json          resolved TrainConfig (plus the preset it came from)
        metadata.json        versions, git revision, host, device, precision, CPU features, timings,
                             the training file's content digest (a resume on other data is refused)
        metrics.jsonl        one JSON object per epoch (and the final evaluation)
        tb/                  TensorBoard event files
        model.safetensors    selected weights (lowest training loss so far; final after training)
        last.safetensors     weights at the end of the last finished epoch
        checkpoint/          the last committed epoch, for --resume (:mod:`actionbind.checkpoint`)
        eval.json            results of `actionbind eval` / the end-of-training evaluation
        probe.safetensors    pick and place: the position probe of the last evaluation
        attention-<task>.*   pick and place, soft attention: weights along the demos (npz, json, png)

Every file is written to a temporary name and renamed, so a killed run never leaves a torn file.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import torch
from safetensors.torch import load_file, save_file

from actionbind import __version__, checkpoint
from actionbind.checkpoint import file_sha256  # noqa: F401 -- part of this module's interface
from actionbind.config import TrainConfig, to_dict, train_config_from_dict
from actionbind.errors import ActionbindError


_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Write ``path`` through ``write(tmp)`` on a temporary file beside it, then rename: a reader sees the old
    file or the new one, never a torn one. The file gets the usual permissions (0666 less the umask). An
    ``OSError`` (a read-only folder, a full disk) is an :class:`ActionbindError` naming ``path``."""
    path = Path(path)
    tmp = ""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.close(fd)
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException as e:
        if tmp:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError):             # a read-only folder, a full disk: name the file meant, not tmp's
            raise ActionbindError(f"cannot write {path} ({e.strerror or e})") from None
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    def w(tmp: str) -> None:
        Path(tmp).write_text(text)
    atomic_write(path, w)


def atomic_save_npz(path: str | os.PathLike, arrays: dict[str, Any]) -> None:
    """Write arrays as a compressed ``.npz`` at exactly ``path``, atomically."""
    import numpy as np

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    atomic_write(path, write)


def save_weights(state: dict[str, torch.Tensor], path: str | os.PathLike) -> None:
    tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    atomic_write(path, lambda tmp: save_file(tensors, tmp))


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (user + system, all threads), in seconds.

    Differences of it give the CPU a training epoch or an evaluation used: unlike wall time they do not grow
    while the process is paused (SIGSTOP) or waits for a core another program holds.
    """
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def git_revision() -> str:
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return "unknown"
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_metadata(**extra: Any) -> dict[str, Any]:
    from actionbind.data.hdf5 import library_versions
    from actionbind.precision import cpu_features, cpu_model

    meta = {"actionbind_version": __version__, "git_revision": git_revision(), "host": socket.gethostname(),
            "platform": platform.platform(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "cpu_model": cpu_model(), "cpu_features": cpu_features(), "versions": library_versions(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    meta.update(extra)
    return meta


def check_same_data(meta: dict[str, Any], path: str | os.PathLike, digest: str) -> None:
    """Raise when a resumed run's training file is not the one it trained on so far: ``digest`` (of
    :func:`actionbind.data.hdf5.content_digest`) against the earliest one its ``metadata.json`` records (the
    first start's, else a resume's). Runs recorded before the digest existed pass and record it now."""
    recorded = [m.get("train_data_digest") for m in (meta, *meta.get("resumes", []))]
    recorded = [d for d in recorded if d]
    if recorded and recorded[0] != digest:
        raise ActionbindError(f"train data {path} is not the data this run trained on (content digest {digest} "
                              f"against {recorded[0]} in its metadata.json): resume with the same episodes, or "
                              "start a new run")


def new_run_dir(cfg: TrainConfig, preset: str) -> Path:
    name = cfg.run_name or f"{preset or 'custom'}__seed{cfg.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    path = Path(cfg.out_dir) / name
    if path.exists() and not path.is_dir():
        raise ActionbindError(f"run folder {path} is a file; pass another --run-name or --out-dir")
    if checkpoint.exists(path):
        raise ActionbindError(f"run folder {path} already holds a run; use `actionbind train --resume {path}` or "
                              "another --run-name")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ActionbindError(f"cannot create run folder {path} ({e.strerror}); pass another --out-dir") from None
    return path


def save_config(run_dir: Path, cfg: TrainConfig, preset: str) -> None:
    atomic_write_text(run_dir / "config.json", json.dumps({"preset": preset, **to_dict(cfg)}, indent=2))


ENTRY_FORMAT, ENTRY_FORMAT_VERSION = "actionbind-zoo", 1
"""A self-contained weights file (the model zoo's entries, :mod:`actionbind.zoo`): a safetensors file whose
metadata hold the resolved config; loaded wherever a run folder is, for use and evaluation."""


def is_entry(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a self-contained weights file rather than a run folder."""
    return Path(path).suffix == ".safetensors" and Path(path).is_file()


def entry_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The metadata of a self-contained weights file, checked for its format."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), "pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # noqa: BLE001 -- safetensors raises several kinds for a bad file
        raise ActionbindError(f"{path}: not a readable safetensors file ({e})") from None
    if meta.get("format") != ENTRY_FORMAT:
        raise ActionbindError(f"{path}: not an actionbind model file (metadata format {ENTRY_FORMAT!r} expected)")
    if not str(meta.get("format_version", "")).isdigit() or int(meta["format_version"]) > ENTRY_FORMAT_VERSION:
        raise ActionbindError(f"{path}: model file format_version {meta.get('format_version')!r}; this actionbind "
                              f"reads up to {ENTRY_FORMAT_VERSION}")
    return meta


def load_config(run_dir: str | os.PathLike) -> tuple[TrainConfig, str]:
    """The resolved config and preset of a run folder (its ``config.json``) or of a self-contained weights file."""
    if is_entry(run_dir):
        meta = entry_metadata(run_dir)
        try:
            return train_config_from_dict(json.loads(meta["config"])), meta.get("preset", "")
        except (KeyError, json.JSONDecodeError) as e:
            raise ActionbindError(f"{run_dir}: the config in its metadata is unreadable ({e})") from None
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise ActionbindError(f"{run_dir} is not a run folder (no config.json)")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ActionbindError(f"{path} is not valid JSON ({e})") from None
    preset = d.pop("preset", "")
    return train_config_from_dict(d), preset


def append_jsonl(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()


def read_weights(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file; a missing, truncated or foreign file is a one-line error naming it
    (safetensors raises its own error types, some without a message or a file name)."""
    if Path(path).is_dir():
        raise ActionbindError(f"{path} is a folder, not a weights file")
    try:
        return load_file(str(path))
    except Exception as e:  # noqa: BLE001 -- SafetensorError, OSError, FileNotFoundError without a filename
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise ActionbindError(f"{path}: not a readable safetensors file ({first})") from None


def load_model(run_dir: str | os.PathLike, weights: str = "model.safetensors", device: str = "cpu"):
    """The world model of a run folder with its selected weights (or of a self-contained weights file, whose
    float16 parameters load into float32), in eval mode."""
    cfg, _ = load_config(run_dir)
    path = Path(run_dir) if is_entry(run_dir) else Path(run_dir) / weights
    if not path.exists():
        why = "the run has not finished an epoch yet" if weights == "model.safetensors" else f"--weights {weights}"
        raise ActionbindError(f"{path} not found: {why}")
    from actionbind.models import build_model

    model = build_model(cfg)
    state = read_weights(path)
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as e:  # shape mismatch
        first = str(e).splitlines()[1].strip() if len(str(e).splitlines()) > 1 else str(e)
        raise ActionbindError(f"{path} does not fit the model in config.json ({first})") from None
    if missing or unexpected:
        raise ActionbindError(f"{path} does not fit the model in config.json "
                              f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return model.to(device).eval(), cfg


class Lock:
    """An exclusive lock on a folder or file for one process, as a file naming its owner (pid, host, start).

    Taken on entry (``with Lock(path):``), released on exit. A lock whose process no longer runs on this host
    (killed with -9, a crashed machine) is stale and taken over; a live owner is an error naming it.
    """

    def __init__(self, path: str | os.PathLike, what: str = ""):
        self.path = Path(path)
        self.what = what or str(self.path.parent)
        self.held = False

    def _owner(self) -> dict[str, Any] | None:
        """The owner the lock file names, or None for a file that names none (torn, empty, foreign)."""
        try:
            owner = json.loads(self.path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        if isinstance(owner, int) and not isinstance(owner, bool) and owner > 0:
            # a bare pid, as a pid file or a hand-written lock holds: this host's process, start unknown
            return {"pid": owner, "host": socket.gethostname(), "started": "an unknown time; the lock file holds "
                                                                            "only its pid"}
        return owner if isinstance(owner, dict) else None

    @staticmethod
    def _alive(owner: dict[str, Any]) -> bool:
        if owner.get("host") != socket.gethostname():
            return True                       # another machine's process: cannot tell, so respect it
        try:
            os.kill(int(owner["pid"]), 0)
        except ProcessLookupError:
            return False
        except (PermissionError, KeyError, ValueError, TypeError):
            return True
        return True

    def acquire(self) -> "Lock":
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ActionbindError(f"{self.what}: cannot create the folder of its lock file {self.path} "
                                  f"({e.strerror})") from None
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                owner = self._owner()
                if owner is not None and owner.get("pid") == os.getpid() and owner.get("host") == me["host"]:
                    raise ActionbindError(f"{self.what} is already in use by this process")
                if owner is not None and self._alive(owner):
                    raise ActionbindError(f"{self.what} is in use by process {owner.get('pid')} on {owner.get('host')} "
                                          f"(since {owner.get('started')}); wait for it or stop it")
                try:
                    self.path.unlink(missing_ok=True)  # stale: its process is gone
                except OSError as e:
                    raise ActionbindError(f"{self.what}: cannot remove its stale lock file {self.path} "
                                          f"({e.strerror})") from None
                continue
            except OSError as e:                   # a read-only disk or folder, a full disk
                raise ActionbindError(f"{self.what}: cannot create its lock file {self.path} ({e.strerror})") from None
            try:
                with os.fdopen(fd, "w") as f:
                    f.write(json.dumps(me))
            except OSError as e:                   # an empty lock would look stale to the next process
                self.path.unlink(missing_ok=True)
                raise ActionbindError(f"{self.what}: cannot write its lock file {self.path} ({e.strerror})") from None
            self.held = True
            return self
        raise ActionbindError(f"could not take the lock {self.path}")

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> "Lock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def run_lock(run_dir: str | os.PathLike, hint: str = "") -> Lock:
    """The lock that makes a run folder one process's at a time (training, evaluation); ``hint`` follows the
    folder's name in the error for a busy folder."""
    return Lock(Path(run_dir) / ".lock", f"run folder {run_dir}" + (f" ({hint})" if hint else ""))


def eval_lock(run_dir: str | os.PathLike, save: bool) -> Lock | contextlib.nullcontext:
    """What an evaluation holds: the run folder's lock when it writes its results there (``save``), else
    nothing, since one that only reports may read a folder that is still training (weights are renamed in)."""
    if not save:
        return contextlib.nullcontext()
    return run_lock(run_dir, "`actionbind eval --no-save` reads it without writing")


def trim_metrics(path: Path, epoch: int, row: dict[str, Any] | None) -> None:
    """Make ``metrics.jsonl`` end at the checkpoint a run resumes from: rows of later epochs (logged after a
    commit that did not finish) go, and the checkpoint's own row comes back if the run stopped between its
    commit and the log line. Other rows (evaluations) stay."""
    rows = read_jsonl(path)
    kept = [r for r in rows if "epoch" not in r or not isinstance(r["epoch"], int) or r["epoch"] <= epoch]
    if row is not None and not any(r.get("epoch") == epoch for r in kept):
        kept.append(row)
    if kept != rows:
        atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in kept))


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a JSON-lines file (a torn last line, from a killed writer, is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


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
        self._run.log(scalars, step=step)

    def finish(self) -> None:
        self._run.finish()
