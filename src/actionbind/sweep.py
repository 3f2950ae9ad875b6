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
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import re
import statistics
import sys
import time
from dataclasses import dataclass, replace
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any, Literal


from actionbind import checkpoint, interrupt, presets, progress, results
from actionbind.atomic import append_jsonl, atomic_write_text, read_jsonl
from actionbind.config import TrainConfig, to_dict
from actionbind.errors import ActionbindError, UsageError, flags_or_usage_error
from actionbind.lock import Lock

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
    import tyro

    default = presets.get(presets.TRAIN, preset, "train")
    if not overrides:
        return default
    prog = f"actionbind train {preset}"     # the overrides are train's flags; its --help lists them
    return flags_or_usage_error(lambda: tyro.cli(TrainConfig, default=default, args=overrides, prog=prog,
                                                 config=(tyro.conf.AvoidSubcommands,)), prog)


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


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume) one job and evaluate it when its training is complete; returns its outcome."""
    import torch

    from actionbind.config import train_config_from_dict
    from actionbind.evaluate import evaluate_run
    from actionbind.precision import tune_cpu_allocator_for
    from actionbind.train import train

    os.chdir(spec["cwd"])
    torch.set_num_threads(spec["threads"])
    job = spec["job"]
    cfg = train_config_from_dict(job["config"])
    tune_cpu_allocator_for(cfg.device)  # a job's process (spawned, or a Ray worker) is a program entry of its own
    run_dir = Path(cfg.out_dir) / cfg.run_name
    deadline = spec.get("deadline")
    if deadline and time.time() >= deadline:
        return {"status": "stopped", "epochs_done": checkpoint.epochs_done(run_dir)}
    t0 = time.time()
    if checkpoint.epochs_done(run_dir) < cfg.epochs:
        if checkpoint.exists(run_dir):
            train(None, resume=run_dir, progress=spec["progress"], deadline=deadline)  # type: ignore[arg-type]
        else:
            train(cfg, preset=job["preset"], progress=spec["progress"], deadline=deadline)
    done = checkpoint.epochs_done(run_dir)
    if done < cfg.epochs:
        return {"status": "stopped", "epochs_done": done, "seconds": time.time() - t0}
    evaluation = evaluate_run(run_dir) or {}
    record = results.build_record(run_dir, evaluation, row=job["row"], preset=job["preset"], seed=job["seed"],
                                  tag=job["tag"], overrides=job["overrides"])
    if spec.get("zoo"):                       # the weights outlive the machine that trained them
        from actionbind import zoo

        record["weights"] = zoo.ship(run_dir, spec["zoo"], row=job["row"], seed=job["seed"], preset=job["preset"])
    return {"status": "done", "record": record, "seconds": time.time() - t0, "node": _node()}


def _node() -> str:
    """The host, and under Ray the id of the node the job ran on."""
    import socket

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        return f"{socket.gethostname()}/ray:{ray.get_runtime_context().get_node_id()[:12]}"
    return socket.gethostname()


def _job_process(spec: dict[str, Any], out_path: str) -> None:
    """Entry point of a local worker process: run the job, leave its outcome in ``out_path``."""
    interrupt.install()                              # stop between training steps on SIGTERM / SIGINT
    interrupt.end_with_parent()                      # end with the sweep process, even when it is killed with -9
    try:
        outcome = run_job(spec)
    except KeyboardInterrupt:
        outcome = {"status": "stopped", "error": "interrupted"}
    except Exception as e:  # noqa: BLE001 -- reported by the driver, the other jobs go on
        outcome = {"status": "failed", "error": f"{type(e).__name__}: {e}"}
    atomic_write_text(out_path, json.dumps(outcome))


def claim_records(todo: list[dict[str, Any]], store: str, held: contextlib.ExitStack,
                  states: dict[str, str]) -> list[dict[str, Any]]:
    """The jobs of ``todo`` whose records this sweep may write: each one's record lock is taken (and kept in
    ``held`` until the sweep ends); a job another live sweep holds is skipped (state ``busy``), and one whose
    record appeared meanwhile is ``done``."""
    mine = []
    for job in todo:
        lock = results.record_lock(store, job["row"], job["seed"])
        for folder in (lock.path.parent.parent, lock.path.parent):   # a sweep that writes nothing leaves no trace
            if not folder.exists():
                held.callback(_remove_if_empty, folder)
        try:
            held.enter_context(lock)
        except ActionbindError as e:
            progress.write(f"sweep: {job['name']} skipped: {e}")
            states[job["name"]] = "busy"
            continue
        if results.record_path(store, job["row"], job["seed"]).exists():
            states[job["name"]] = "done"
            continue
        mine.append(job)
    return mine


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass


def _log(sweep_dir: Path, **event: Any) -> None:
    append_jsonl(sweep_dir / "sweep.jsonl", {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **event})


def _finish(job: dict[str, Any], outcome: dict[str, Any], sweep_dir: Path, store: str, bar) -> str:
    state = outcome.get("status", "failed")
    extra = {k: v for k, v in outcome.items() if k in ("error", "epochs_done", "seconds", "node")}
    if state == "done":
        try:
            extra["record"] = str(results.write_record(store, outcome["record"]))
            bar.update(1)
        except ActionbindError as e:          # the store changed under the sweep: keep the record already there
            state, outcome = "failed", {**outcome, "error": str(e)}
            extra["error"] = str(e)
    _log(sweep_dir, job=job["name"], event=state, **extra)
    if state == "failed":
        progress.write(f"sweep: job {job['name']} failed: {outcome.get('error')}")
    return state


def _run_local(todo: list[dict[str, Any]], cfg: SweepConfig, sweep_dir: Path, deadline: float | None,
               bar) -> dict[str, str]:
    threads = max(1, (os.cpu_count() or 1) // cfg.jobs)
    ctx = mp.get_context("spawn")
    (sweep_dir / "jobs").mkdir(parents=True, exist_ok=True)
    pending, running, states = list(todo), {}, {}
    try:
        while pending or running:
            while pending and len(running) < cfg.jobs and not (deadline and time.time() >= deadline):
                job = pending.pop(0)
                out_path = sweep_dir / "jobs" / f"{job['name']}.json"
                out_path.unlink(missing_ok=True)
                spec = {"job": job, "cwd": os.getcwd(), "threads": threads, "deadline": deadline,
                        "progress": cfg.jobs == 1, "zoo": cfg.zoo}
                proc = ctx.Process(target=_job_process, args=(spec, str(out_path)), name=job["name"])
                proc.start()
                running[proc.sentinel] = (proc, job, out_path)
                _log(sweep_dir, job=job["name"], event="start", threads=threads)
            if not running:
                break
            interrupt.check()
            for sentinel in wait(list(running), timeout=1.0):
                proc, job, out_path = running.pop(sentinel)
                proc.join()
                outcome = (json.loads(out_path.read_text()) if out_path.exists()
                           else {"status": "failed", "error": f"worker exited with code {proc.exitcode}"})
                states[job["name"]] = _finish(job, outcome, sweep_dir, cfg.results, bar)
    except KeyboardInterrupt:
        for proc, job, _ in running.values():
            proc.terminate()
        for proc, job, _ in running.values():
            proc.join()
            _log(sweep_dir, job=job["name"], event="stopped", error="interrupted")
        raise
    return states


_RAY_ADDRESS = re.compile(r"^(?:ray://)?(?P<host>[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\])"
                          r":(?P<port>[0-9]{1,5})$")


def check_ray_address(address: str) -> None:
    """Refuse a malformed ``--address`` before Ray starts: empty, ``auto``, or ``[ray://]HOST:PORT`` with a port
    in 1..65535."""
    if address in ("", "auto"):
        return
    m = _RAY_ADDRESS.match(address)
    if not m or not 1 <= int(m.group("port")) <= 65535:
        raise ActionbindError(f"--address {address!r} is not a Ray address (expected auto, HOST:PORT or "
                              "ray://HOST:PORT with a port in 1..65535)")


def reach_ray(address: str, timeout: float) -> None:
    """Fail fast, in one line, when nothing answers at a Ray ``[ray://]HOST:PORT`` (Ray itself retries for
    minutes): a TCP connection to it must open within ``timeout`` seconds. ``auto`` and empty are left to Ray."""
    import socket

    m = _RAY_ADDRESS.match(address)
    if not m:
        return
    host = m.group("host").strip("[]")
    try:
        socket.create_connection((host, int(m.group("port"))), timeout=timeout).close()
    except socket.gaierror as e:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: unknown host {host!r} "
                              f"({e.strerror})") from None
    except TimeoutError:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: no answer within {timeout:g} s "
                              "(--connect-timeout)") from None
    except OSError as e:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: {e.strerror or e}") from None


def join_ray(ray, address: str, timeout: float) -> None:
    """``ray.init`` for ``address``; joining an existing cluster gives up after ``timeout`` seconds (Ray itself
    keeps retrying a peer that accepts connections but is no Ray head). It runs in a helper thread so the wait
    is bounded; Ray then leaves signals to this process's own handlers."""
    if not address:
        ray.init(log_to_driver=False)                       # a local instance: nothing to wait for
        return
    import threading

    outcome: dict[str, BaseException | None] = {}

    def connect() -> None:
        try:
            ray.init(address=address, log_to_driver=False)
            outcome["error"] = None
        except BaseException as e:  # noqa: BLE001 -- handed to the caller's thread
            outcome["error"] = e

    thread = threading.Thread(target=connect, name="ray-connect", daemon=True)
    thread.start()
    thread.join(timeout)
    if "error" not in outcome:
        raise ActionbindError(f"cannot join the Ray cluster at {address}: no Ray answer within {timeout:g} s "
                              "(--connect-timeout)")
    if outcome["error"] is not None:
        raise outcome["error"]


def _run_ray(todo: list[dict[str, Any]], cfg: SweepConfig, sweep_dir: Path, deadline: float | None,
             bar) -> dict[str, str]:
    try:
        import ray
    except ImportError:
        raise ActionbindError("the ray backend needs Ray: pip install -e \".[ray]\"") from None
    if not ray.is_initialized():
        reach_ray(cfg.address, cfg.connect_timeout)
        try:
            join_ray(ray, cfg.address, cfg.connect_timeout)
        except ConnectionError as e:  # no cluster at the address, or its token authentication refused us
            where = f"the Ray cluster at {cfg.address}" if cfg.address else "a local Ray instance"
            raise ActionbindError(f"cannot join {where}: {str(e).strip().splitlines()[0]}") from None
    task = ray.remote(num_cpus=cfg.cpus_per_job, num_gpus=cfg.gpus_per_job, max_retries=0)(run_job)
    futures = {}
    for job in todo:
        spec = {"job": job, "cwd": os.getcwd(), "threads": cfg.cpus_per_job, "deadline": deadline,
                "progress": False, "zoo": cfg.zoo}
        futures[task.remote(spec)] = job
        _log(sweep_dir, job=job["name"], event="start", backend="ray", cpus=cfg.cpus_per_job, gpus=cfg.gpus_per_job)
    states = {}
    try:
        while futures:
            interrupt.check()
            ready, _ = ray.wait(list(futures), num_returns=1, timeout=1.0)
            if not ready:
                continue
            job = futures.pop(ready[0])
            try:
                outcome = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001 -- a task's error, reported like a local one
                outcome = {"status": "failed", "error": f"{type(e).__name__}: {str(e).splitlines()[0]}"}
            states[job["name"]] = _finish(job, outcome, sweep_dir, cfg.results, bar)
    except KeyboardInterrupt:
        for f in futures:
            ray.cancel(f, force=True)
        raise
    return states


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
        runner = _run_local if cfg.backend == "local" else _run_ray
        states.update(runner(todo, cfg, sweep_dir, deadline, bar))
        bar.close()
    left = [n for n, s in states.items() if s != "done"]
    if left:
        print(f"sweep: {len(jobs) - len(left)} of {len(jobs)} jobs done; {len(left)} left "
              f"({', '.join(left[:4])}{' ...' if len(left) > 4 else ''}); rerun the same command to continue")
    return states
