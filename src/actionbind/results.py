"""The results store: one small, self-describing JSON record per finished training job.

::

    results/
        <row>/seed<k>.json     one record per (row, seed)

A row is a training preset (``shapes-hard``) or, for a job run with overrides of the preset, the preset and a
tag (``shapes-hard+lr1e-4``): records of one row share one resolved config apart from the seed, so they are
seeds of one experiment. Weights and datasets stay out of the store; the records are meant to be committed to
the repository, so results accumulate across machines and sessions.

A record holds (``format`` ``actionbind-result``, ``format_version`` 1):

* ``row``, ``preset``, ``seed``, ``tag``, ``overrides`` (the ``train`` arguments given on top of the preset);
* ``config``: the resolved training config, as ``config.json`` of the run folder;
* ``metadata``: the run's ``metadata.json`` (versions, git revision, host, CPU features and GPU, device,
  precision, kernels, resumes);
* ``epochs``: per epoch ``loss`` (the selection score), ``mean_batch_loss``, ``seconds`` (wall),
  ``cpu_seconds`` (process CPU time, all threads; older runs lack it), ``transitions_per_s``,
  and the one-step fit in train and eval mode (``fit_train``, ``fit_eval``) where the run logged it;
* ``eval``: the full evaluation (grid worlds / Atari: Hits@k and MRR per horizon, slot correlation, slot fit and
  binding accuracy; pick and place: position RMSE and action ranking per task);
* ``weights`` (records of sweeps since the model zoo): the shipped model file (``file``, ``sha256``, ``bytes``,
  ``dtype``, ``source_sha256``) and ``eval``, the same evaluation of the shipped float16 weights
  (:mod:`actionbind.zoo`);
* ``run`` (the run folder's name), ``train_seconds`` and ``eval_seconds`` (wall time, pauses included),
  ``train_cpu_seconds`` and ``eval_cpu_seconds`` (CPU time; null where an epoch or the evaluation did not log it),
  ``recorded`` (time stamp).
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path
from typing import Any, Iterable

from actionbind.errors import ActionbindError
from actionbind import runs

FORMAT, FORMAT_VERSION = "actionbind-result", 1
_TAG = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=-]*$")


def row_name(preset: str, tag: str = "") -> str:
    """``preset`` or ``preset+tag``; a tag may hold letters, digits and ``._=-``."""
    if tag and not _TAG.match(tag):
        raise ActionbindError(f"tag {tag!r} may hold only letters, digits and . _ = - (and not start with them)")
    return f"{preset}+{tag}" if tag else preset


def record_path(store: str | os.PathLike, row: str, seed: int) -> Path:
    return Path(store) / row / f"seed{seed}.json"


def build_record(run_dir: str | os.PathLike, evaluation: dict, *, row: str, preset: str, seed: int, tag: str = "",
                 overrides: Iterable[str] = ()) -> dict[str, Any]:
    """The record of a finished run folder and its evaluation."""
    run_dir = Path(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    config.pop("preset", None)
    meta_path = run_dir / "metadata.json"
    metadata = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    keep = ("epoch", "step", "loss", "mean_batch_loss", "best_loss", "improved", "loss_spike", "seconds",
            "cpu_seconds", "transitions_per_s", "fit_train", "fit_eval")
    epochs = [{k: r[k] for k in keep if k in r} for r in runs.read_jsonl(run_dir / "metrics.jsonl") if "epoch" in r]
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "row": row, "preset": preset, "seed": seed,
            "tag": tag, "overrides": list(overrides), "config": config, "metadata": metadata, "epochs": epochs,
            "eval": evaluation, "run": run_dir.name,
            "train_seconds": sum(e.get("seconds", 0.0) for e in epochs),
            "eval_seconds": evaluation.get("seconds"),
            "train_cpu_seconds": (sum(e["cpu_seconds"] for e in epochs)
                                  if epochs and all("cpu_seconds" in e for e in epochs) else None),
            "eval_cpu_seconds": evaluation.get("cpu_seconds"), "recorded": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def write_record(store: str | os.PathLike, record: dict[str, Any]) -> Path:
    """Write a record to ``<store>/<row>/seed<k>.json`` atomically; returns its path."""
    path = record_path(store, record["row"], record["seed"])
    runs.atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    return path


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ActionbindError(f"{path}: not a readable results record ({e})") from None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise ActionbindError(f"{path}: not an actionbind results record (format {FORMAT!r} expected)")
    if rec.get("format_version", 0) > FORMAT_VERSION:
        raise ActionbindError(f"{path}: record format_version {rec['format_version']} is newer than this "
                              f"actionbind reads ({FORMAT_VERSION}); upgrade actionbind")
    return rec


def load_records(sources: Iterable[str | os.PathLike]) -> list[dict[str, Any]]:
    """All records under the given files or folders (searched recursively for ``seed*.json``), sorted by row
    and seed. Two records of one row and seed are an error (two stores merged by mistake)."""
    paths: list[Path] = []
    for src in sources:
        src = Path(src)
        if src.is_dir():
            paths += sorted(src.rglob("seed*.json"))
        elif src.is_file():
            paths.append(src)
        else:
            raise ActionbindError(f"{src}: no such results file or folder")
    records, seen = [], {}
    for p in paths:
        rec = read_record(p)
        key = (rec["row"], rec["seed"])
        if key in seen and seen[key] != p.resolve():
            raise ActionbindError(f"two records of {rec['row']} seed {rec['seed']}: {seen[key]} and {p}")
        seen[key] = p.resolve()
        records.append(rec)
    return sorted({(r["row"], r["seed"]): r for r in records}.values(), key=lambda r: (r["row"], r["seed"]))
