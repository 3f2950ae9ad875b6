"""Making a run folder and keeping its record: its name, its lock, ``config.json``, ``metadata.json`` and the
``metrics.jsonl`` a resume trims (the layout is :mod:`actionbind.runs`')."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import socket
import time
from pathlib import Path
from typing import Any

from actionbind import __version__, checkpoint
from actionbind.atomic import atomic_write_text, read_jsonl
from actionbind.config import TrainConfig, to_dict
from actionbind.errors import ActionbindError
from actionbind.lock import Lock
from actionbind.provenance import git_revision, library_versions


def new_run_dir(cfg: TrainConfig, preset: str) -> Path:
    """Create the folder of a new run (``--run-name``, else ``<preset>__seed<k>__<time>`` under ``--out-dir``);
    one that already holds a run, or is a file, is refused."""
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
    """Write the run's ``config.json``: the resolved config and the preset it came from."""
    atomic_write_text(run_dir / "config.json", json.dumps({"preset": preset, **to_dict(cfg)}, indent=2))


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


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (user + system, all threads), in seconds.

    Differences of it give the CPU a training epoch or an evaluation used: unlike wall time they do not grow
    while the process is paused (SIGSTOP) or waits for a core another program holds.
    """
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_metadata(**extra: Any) -> dict[str, Any]:
    """The start of a run's ``metadata.json``: versions, git revision, host, CPU and GPU, start time, and
    ``extra``."""
    import torch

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
