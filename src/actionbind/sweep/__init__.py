"""``actionbind sweep``: many seeds of many presets, resumable, on one machine or a Ray cluster.

A sweep folder holds everything needed to continue it::

    sweeps/<name>/
        manifest.json        the jobs (preset x seed, with the train overrides) and each job's resolved config
        sweep.jsonl          one line per job event (start, done, stopped, failed) with times
        runs/<preset>__seed<k>/   one run folder per job (see :mod:`actionbind.runs`)
        jobs/<job>.json      the last outcome of each job (local backend)

Rerunning the same command skips jobs whose record is in the results store (:mod:`actionbind.results`),
evaluates jobs whose training finished, resumes interrupted ones (``train --resume``) and starts the rest,
so a sweep survives kill -9, a stopped machine, and a move to a new machine that has the sweep folder. A time
box (``--max-hours``) stops training between epochs and leaves every job resumable.

Backends: ``local`` runs up to ``--jobs`` worker processes with the cores split between them (a job at a time
on a 2-core machine); ``ray`` submits each job as a Ray task with its CPU/GPU request, on a local Ray instance
or a cluster (``--address``), with run folders on a path every node sees. Records are written by the driver.

The package: :mod:`.plan` (the options, the jobs and their states, the manifest), :mod:`.jobs` (one job run and
recorded, and the local backend's worker processes), :mod:`.ray_backend` (the same jobs as Ray tasks); this
module runs a sweep from start to end.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import replace
from pathlib import Path

from actionbind import presets, progress, results
from actionbind.errors import ActionbindError, UsageError
from actionbind.lock import Lock
from actionbind.sweep.jobs import claim_records, run_job, run_local
from actionbind.sweep.plan import (RESERVED, SweepConfig, missing_data, missing_note, open_sweep, pace, parse_seeds,
                                   plan, status)
from actionbind.sweep.ray_backend import check_ray_address, join_ray, reach_ray, run_ray

__all__ = ["RESERVED", "SweepConfig", "check_ray_address", "claim_records", "join_ray", "missing_data",
           "missing_note", "open_sweep", "pace", "parse_seeds", "plan", "reach_ray", "run_job", "run_sweep", "status"]

BACKENDS = {"local": run_local, "ray": run_ray}
"""``--backend`` -> the function that runs the claimed jobs and returns their states."""


def run_sweep(preset_names: list[str], cfg: SweepConfig, overrides: list[str]) -> dict[str, str]:
    """Run (or continue) a sweep; returns each job's state (done, stopped, failed)."""
    if not preset_names:
        raise UsageError(f"`actionbind sweep` needs training presets first; known: {', '.join(presets.TRAIN)}")
    for p in preset_names:
        presets.get(presets.TRAIN, p, "train")
    if cfg.max_hours < 0:
        raise ActionbindError(f"--max-hours must be >= 0, got {cfg.max_hours}")
    cores = os.cpu_count() or 1
    if cfg.backend == "local" and not 1 <= cfg.jobs <= cores:
        raise ActionbindError(f"--jobs must be 1..{cores} (one job per core at most on this machine), got {cfg.jobs}")
    if cfg.cpus_per_job < 1 or cfg.gpus_per_job < 0:
        raise ActionbindError("--cpus-per-job must be >= 1 and --gpus-per-job >= 0")
    check_ray_address(cfg.address)
    if cfg.connect_timeout <= 0:
        raise ActionbindError(f"--connect-timeout must be > 0 seconds, got {cfg.connect_timeout}")
    deadline = time.time() + cfg.max_hours * 3600 if cfg.max_hours else None
    default_name = "_".join(dict.fromkeys(preset_names)) + (f"+{cfg.tag}" if cfg.tag else "")
    sweep_dir = Path(cfg.out or Path("sweeps") / default_name)
    jobs = plan(preset_names, cfg, overrides, sweep_dir)
    found = {j["name"]: status(j, cfg.results) for j in jobs}
    states = {name: state for name, (state, _) in found.items()}
    print(f"sweep {sweep_dir}: {len(jobs)} jobs (" + ", ".join(
        f"{n} {s}" for s in ("done", "trained", "partial", "new")
        if (n := sum(v == s for v in states.values()))) + f"); records in {cfg.results}/")
    if cfg.dry_run:
        missing = missing_data([j for j in jobs if states[j["name"]] != "done"])
        for j in jobs:
            state, done = found[j["name"]]
            if state == "partial":  # how far a time-boxed job has got, and how long it has to go at its pace
                state += f" ({done}/{j['config']['epochs']} epochs{pace(j, done)})"
            if state != "done":     # a job listed as runnable would stop at once for want of its data
                state += missing_note(j, missing)
            print(f"  {j['name']:32s} {state:24s} -> {results.record_path(cfg.results, j['row'], j['seed'])}")
        return states
    todo = [j for j in jobs if states[j["name"]] != "done"]
    missing = missing_data(todo)
    if missing and not cfg.collect:
        how = "; ".join(f"{p}: `actionbind collect {w}`" if w else f"{p}: no collect preset writes it"
                        for p, w in missing.items())
        raise ActionbindError(f"missing datasets ({how}), or rerun with --collect")
    if missing:
        unknown = [p for p, w in missing.items() if w is None]
        if unknown:
            raise ActionbindError(f"missing datasets that no collect preset writes: {', '.join(unknown)}")
        from actionbind.data import collect_dataset

        for name in dict.fromkeys(missing.values()):
            c = presets.get(presets.COLLECT, name, "collect")
            print(f"sweep: collecting {name}")
            collect_dataset(replace(c, workers=os.cpu_count() or 1) if hasattr(c, "workers") else c)
    with Lock(sweep_dir / ".lock", f"sweep folder {sweep_dir}"), contextlib.ExitStack() as held:
        todo = claim_records(todo, cfg.results, held, states)
        open_sweep(sweep_dir, jobs, cfg.results)
        bar = progress.progress_bar(total=len(jobs), initial=len(jobs) - len(todo), desc=f"sweep {sweep_dir.name}",
                                    unit=" jobs",
                                    position=1 if cfg.backend == "local" and cfg.jobs == 1 else 0)
        runner = BACKENDS[cfg.backend]
        states.update(runner(todo, cfg, sweep_dir, deadline, bar))
        bar.close()
    left = [n for n, s in states.items() if s != "done"]
    if left:
        print(f"sweep: {len(jobs) - len(left)} of {len(jobs)} jobs done; {len(left)} left "
              f"({', '.join(left[:4])}{' ...' if len(left) > 4 else ''}); rerun the same command to continue")
    return states
