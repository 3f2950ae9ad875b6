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
import math
import os
import re
import time
from pathlib import Path
from typing import Any, Iterable

from actionbind.atomic import atomic_write_text, read_jsonl
from actionbind.errors import ActionbindError
from actionbind.lock import Lock

FORMAT, FORMAT_VERSION = "actionbind-result", 1
_TAG = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=-]*$")
_SEED_FILE = re.compile(r"^seed(0|[1-9][0-9]*)\.json$")

NOT_SETTINGS = ("env", "log_every", "track", "track_project")
"""Config fields that change no result (checks, logging): ignored when a rerun is compared with a manifest or
a record, so a sweep continues across versions that added them."""
NOT_PROTOCOL = ("seed", "run_name", "out_dir", "device", "threads", "kernels")
"""Config fields in which the seeds of one row may differ: the seed itself, where the run folder was, and how
the same computation ran (device, threads, reference / eager / compiled kernels)."""
_METRIC = re.compile(r"^(hits@\d+|mrr|slot_correlation|rmse.*|.*accuracy.*)$")
REQUIRED = {"row": str, "preset": str, "seed": int, "tag": str, "overrides": list, "config": dict, "epochs": list,
            "eval": dict}
"""The keys every record has, with their types (checked when a record is read)."""


def canonical(config: dict[str, Any]) -> dict[str, Any]:
    """A config dict in the current layout, without :data:`NOT_SETTINGS` (what a rerun must match)."""
    from actionbind.config import to_dict, train_config_from_dict

    return {k: v for k, v in to_dict(train_config_from_dict(config)).items() if k not in NOT_SETTINGS}


def protocol(config: dict[str, Any]) -> dict[str, Any]:
    """What the seeds of one row must share: :func:`canonical` without :data:`NOT_PROTOCOL`."""
    return {k: v for k, v in canonical(config).items() if k not in NOT_PROTOCOL}


def first_difference(a: Any, b: Any, path: str = "") -> str:
    """``"lr: 0.0005 -> 0.1"``: the first field (dotted path, sorted order) where two config dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return first_difference(a.get(k), b.get(k), f"{path}.{k}" if path else k)
    return f"{path}: {a!r} -> {b!r}"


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
    epochs = [{k: r[k] for k in keep if k in r} for r in read_jsonl(run_dir / "metrics.jsonl") if "epoch" in r]
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "row": row, "preset": preset, "seed": seed,
            "tag": tag, "overrides": list(overrides), "config": config, "metadata": metadata, "epochs": epochs,
            "eval": evaluation, "run": run_dir.name,
            "train_seconds": sum(e.get("seconds", 0.0) for e in epochs),
            "eval_seconds": evaluation.get("seconds"),
            "train_cpu_seconds": (sum(e["cpu_seconds"] for e in epochs)
                                  if epochs and all("cpu_seconds" in e for e in epochs) else None),
            "eval_cpu_seconds": evaluation.get("cpu_seconds"), "recorded": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def record_lock(store: str | os.PathLike, row: str, seed: int) -> Lock:
    """The lock that makes one record one sweep's to write (held from before its training until it is written),
    so two sweeps sharing a store do not train the same job."""
    path = record_path(store, row, seed)
    return Lock(path.with_name(f".{path.stem}.lock"), f"results record {path}")


def write_record(store: str | os.PathLike, record: dict[str, Any]) -> Path:
    """Write a record to ``<store>/<row>/seed<k>.json`` atomically; returns its path. A record already there is
    never replaced (it came from another run of the same job: move one of them, or use a tag)."""
    path = record_path(store, record["row"], record["seed"])
    if path.exists():
        raise ActionbindError(f"{path} already exists (another run recorded this row and seed); not replaced: move "
                              "it aside or give this sweep a --tag")
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    return path


def _bad_metric(value: Any, path: str = "") -> str | None:
    """The dotted path of the first metric in an evaluation that is not a finite number (None when all are)."""
    if isinstance(value, dict):
        for k, v in value.items():
            sub = f"{path}.{k}" if path else str(k)
            if _METRIC.match(str(k)) and not isinstance(v, (dict, list)):
                if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                    return sub
            elif (found := _bad_metric(v, sub)) is not None:
                return found
    return None


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """A record, checked: its format, its keys and their types, numeric metrics, and that it sits where the store
    puts it (``<row>/seed<k>.json`` of its own row and seed)."""
    path = Path(path)
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ActionbindError(f"{path}: not a readable results record ({e})") from None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise ActionbindError(f"{path}: not an actionbind results record (format {FORMAT!r} expected)")
    version = rec.get("format_version", 0)
    if not isinstance(version, int) or isinstance(version, bool) or version > FORMAT_VERSION:
        raise ActionbindError(f"{path}: record format_version {version!r} is not one this actionbind reads "
                              f"(1..{FORMAT_VERSION}); upgrade actionbind")
    for key, kind in REQUIRED.items():
        if key not in rec:
            raise ActionbindError(f"{path}: the record has no {key!r} (expected a {kind.__name__})")
        v = rec[key]
        if not isinstance(v, kind) or isinstance(v, bool) or (kind is int and v < 0):
            raise ActionbindError(f"{path}: {key!r} is {v!r}; expected a{' non-negative' if kind is int else ''} "
                                  f"{kind.__name__}")
    bad = _bad_metric(rec["eval"])
    if bad is not None:
        raise ActionbindError(f"{path}: eval.{bad} is not a finite number")
    if path.name != f"seed{rec['seed']}.json" or path.parent.name != rec["row"]:
        raise ActionbindError(f"{path}: holds row {rec['row']!r} seed {rec['seed']}, so it belongs at "
                              f"{rec['row']}/seed{rec['seed']}.json of a results store")
    return rec


def load_records(sources: Iterable[str | os.PathLike]) -> list[dict[str, Any]]:
    """All records under the given files or folders (searched recursively for ``seed<k>.json``), sorted by row
    and seed. Two records of one row and seed are an error (two stores merged by mistake), and so are seeds of
    one row trained under different protocols (:func:`protocol`): their mean would mix two experiments."""
    paths: list[Path] = []
    for src in sources:
        src = Path(src)
        if src.is_dir():
            paths += sorted(p for p in src.rglob("seed*.json") if _SEED_FILE.match(p.name))
        elif src.is_file():
            paths.append(src)
        else:
            raise ActionbindError(f"{src}: no such results file or folder")
    records, seen, first = [], {}, {}
    for p in paths:
        rec = read_record(p)
        key = (rec["row"], rec["seed"])
        if key in seen and seen[key] != p.resolve():
            raise ActionbindError(f"two records of {rec['row']} seed {rec['seed']}: {seen[key]} and {p}")
        seen[key] = p.resolve()
        if rec["row"] in first:
            other, settings = first[rec["row"]]
            mine = protocol(rec["config"])
            if mine != settings:
                raise ActionbindError(f"{p}: trained with other settings than {other} of the same row "
                                      f"({first_difference(settings, mine)}); one row is one protocol: move it to "
                                      "a row of its own (a sweep --tag)")
        else:
            first[rec["row"]] = (p, protocol(rec["config"]))
        records.append(rec)
    return sorted({(r["row"], r["seed"]): r for r in records}.values(), key=lambda r: (r["row"], r["seed"]))
