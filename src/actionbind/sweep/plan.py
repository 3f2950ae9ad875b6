"""A sweep's options, its jobs (preset x seed, each with its resolved train config), their states from the
results store and the run folders, and the manifest that keeps a sweep's jobs fixed across reruns."""

from __future__ import annotations

import hashlib
import json
import statistics
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from actionbind import checkpoint, presets, results
from actionbind.atomic import atomic_write_text, read_jsonl
from actionbind.config import TrainConfig, to_dict
from actionbind.errors import ActionbindError, parse_flags

MANIFEST_FORMAT = "actionbind-sweep"
RESERVED = ("--seed", "--out-dir", "--run-name", "--threads")
"""Train flags the sweep sets itself."""


@dataclass(frozen=True)
class SweepConfig:
    seeds: str = "0"
    """Seeds as a list and/or ranges, e.g. 0-19 or 0,3,5-7."""
    out: str = ""
    """Sweep folder (default: sweeps/<presets joined by _>[+tag])."""
    results: str = "results"
    """Results store that finished jobs write their records to (results/<row>/seed<k>.json)."""
    zoo: str = "zoo"
    """Model zoo that each finished job's selected weights go to (<zoo>/<row>/seed<k>.safetensors, float16,
    with their evaluation in the record); empty: weights stay in the run folder only."""
    tag: str = ""
    """Row tag for jobs with train overrides (default: custom-<hash of the overrides>); rows without
    overrides are the presets themselves."""
    backend: Literal["local", "ray"] = "local"
    """local: worker processes on this machine; ray: one Ray task per job."""
    jobs: int = 1
    """Local backend: jobs at a time; the cores are split between them (at most one job per core)."""
    max_hours: float = 0.0
    """Time box in hours (0: none): no job starts after it, and training stops between epochs before it."""
    collect: bool = False
    """Collect missing datasets that a collect preset writes, once, before the jobs (else stop and say how)."""
    address: str = ""
    """Ray: address of an existing cluster (e.g. 10.0.0.1:6379 or auto); empty starts a local instance."""
    connect_timeout: float = 15.0
    """Ray: seconds to wait for the cluster at --address to answer before giving up with an error."""
    cpus_per_job: int = 2
    """Ray: CPUs each task requests (and torch threads it uses)."""
    gpus_per_job: float = 0.0
    """Ray: GPUs each task requests (training runs on CUDA when it gets one)."""
    dry_run: bool = False
    """List the jobs and their status, then stop."""


def parse_seeds(text: str) -> list[int]:
    """'0-4,7' -> [0, 1, 2, 3, 4, 7] (order kept, duplicates dropped)."""
    seeds: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        try:
            lo, _, hi = part.partition("-")
            lo_i, hi_i = int(lo), int(hi or lo)
            if hi_i < lo_i or lo_i < 0:
                raise ValueError
            seeds += range(lo_i, hi_i + 1)
        except ValueError:
            raise ActionbindError(f"--seeds: cannot read {part!r} (expected e.g. 0-19 or 0,3,5-7)") from None
    if not seeds:
        raise ActionbindError(f"--seeds must name non-negative seeds, got {text!r}")
    return list(dict.fromkeys(seeds))


def _resolve(preset: str, overrides: list[str]) -> TrainConfig:
    default = presets.get(presets.TRAIN, preset, "train")
    if not overrides:
        return default
    # the overrides are train's flags, so a parse error points at train's --help
    return parse_flags(TrainConfig, default, overrides, f"actionbind train {preset}")


def plan(preset_names: list[str], cfg: SweepConfig, overrides: list[str], sweep_dir: Path) -> list[dict[str, Any]]:
    """The jobs of a sweep, seed-major (every preset's seed 0 first), each with its resolved config."""
    for flag in overrides:
        if flag.split("=", 1)[0] in RESERVED:
            raise ActionbindError(f"{flag.split('=', 1)[0]} is set by the sweep itself (use --seeds, --out)")
    tag = cfg.tag or (f"custom-{hashlib.sha1(' '.join(overrides).encode()).hexdigest()[:8]}" if overrides else "")
    jobs = []
    base = {p: _resolve(p, overrides) for p in dict.fromkeys(preset_names)}
    for seed in parse_seeds(cfg.seeds):
        for p, train_cfg in base.items():
            name = f"{p}__seed{seed}"
            job_cfg = replace(train_cfg, seed=seed, out_dir=str(sweep_dir / "runs"), run_name=name, threads=0)
            jobs.append({"name": name, "preset": p, "seed": seed, "row": results.row_name(p, tag), "tag": tag,
                         "overrides": overrides, "config": to_dict(job_cfg)})
    return jobs


def open_sweep(sweep_dir: Path, jobs: list[dict[str, Any]], store: str) -> list[dict[str, Any]]:
    """Create the manifest, or check the planned jobs against an existing one and add new jobs to it."""
    path = sweep_dir / "manifest.json"
    manifest = {"format": MANIFEST_FORMAT, "format_version": 1, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "results": store, "jobs": []}
    if path.exists():
        try:
            manifest = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ActionbindError(f"{path} is not valid JSON ({e})") from None
        if manifest.get("format") != MANIFEST_FORMAT:
            raise ActionbindError(f"{path} is not an actionbind sweep manifest")
    known = {j["name"]: j for j in manifest["jobs"]}
    for job in jobs:
        old = known.get(job["name"])
        before, now = (results.canonical(old["config"]), results.canonical(job["config"])) if old else (0, 0)
        if before != now:
            raise ActionbindError(f"sweep {sweep_dir} already has job {job['name']} with other settings "
                                  f"({results.first_difference(before, now)}); "
                                  "use another --out")
        if old is None:
            manifest["jobs"].append(job)
    atomic_write_text(path, json.dumps(manifest, indent=1))
    return jobs


def status(job: dict[str, Any], store: str) -> tuple[str, int]:
    """(state, finished epochs): done (a record exists), trained (needs its evaluation), partial
    (resumable), or new; the epoch count is 0 for done jobs, whose run folder is not read."""
    rec_path = results.record_path(store, job["row"], job["seed"])
    if rec_path.exists():
        rec = results.read_record(rec_path)
        recorded, wanted = results.canonical(rec["config"]), results.canonical(job["config"])
        if recorded != wanted:
            raise ActionbindError(f"{rec_path} was recorded with other settings "
                                  f"({results.first_difference(recorded, wanted)}); move it or use --tag")
        return "done", 0
    done = checkpoint.epochs_done(Path(job["config"]["out_dir"]) / job["name"])
    if done >= job["config"]["epochs"]:
        return "trained", done
    return ("partial" if done else "new"), done


def pace(job: dict[str, Any], done: int) -> str:
    """", median 412 s an epoch: ~11.3 h to go" for a partial job, from its epochs' wall times so far ("" when
    none is logged). The median passes over epochs slowed by other work on the machine."""
    path = Path(job["config"]["out_dir"]) / job["name"] / "metrics.jsonl"
    seconds = [r["seconds"] for r in read_jsonl(path) if "epoch" in r and "seconds" in r]
    if not seconds:
        return ""
    median = statistics.median(seconds)
    return f", median {median:.0f} s an epoch: ~{median * (job['config']['epochs'] - done) / 3600:.1f} h to go"


def missing_data(jobs: list[dict[str, Any]]) -> dict[str, str | None]:
    """Dataset paths the jobs need that do not exist -> the collect preset that writes each (or None)."""
    need = {p for job in jobs for p in (job["config"]["train_data"], *job["config"]["eval_data"]) if p}
    return {p: presets.collect_preset_for(p) for p in sorted(need) if not Path(p).exists()}


def missing_note(job: dict[str, Any], missing: dict[str, str | None]) -> str:
    """" (data missing: PATH; run `actionbind collect PRESET`)" for a job whose datasets are among ``missing``
    (:func:`missing_data`), else ""."""
    gone = [p for p in (job["config"]["train_data"], *job["config"]["eval_data"]) if p in missing]
    if not gone:
        return ""
    writers = list(dict.fromkeys(f"`actionbind collect {missing[p]}`" for p in gone if missing[p]))
    how = f"run {' and '.join(writers)}, or sweep with --collect" if writers else ""
    if len(writers) < len(gone):
        how += ("; " if how else "") + "no collect preset writes " + ", ".join(p for p in gone if not missing[p])
    return f" (data missing: {', '.join(gone)}; {how})"
