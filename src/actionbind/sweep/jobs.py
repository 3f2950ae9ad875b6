"""One sweep job trained (or resumed), evaluated and recorded; the record locks a sweep holds; and the local
backend, which runs jobs in spawned worker processes with the cores split between them."""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import sys
import time
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from actionbind import checkpoint, interrupt, progress, results
from actionbind.atomic import append_jsonl, atomic_write_text
from actionbind.errors import ActionbindError
from actionbind.sweep.plan import SweepConfig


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


def log_event(sweep_dir: Path, **event: Any) -> None:
    append_jsonl(sweep_dir / "sweep.jsonl", {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **event})


def finish_job(job: dict[str, Any], outcome: dict[str, Any], sweep_dir: Path, store: str, bar) -> str:
    state = outcome.get("status", "failed")
    extra = {k: v for k, v in outcome.items() if k in ("error", "epochs_done", "seconds", "node")}
    if state == "done":
        try:
            extra["record"] = str(results.write_record(store, outcome["record"]))
            bar.update(1)
        except ActionbindError as e:          # the store changed under the sweep: keep the record already there
            state, outcome = "failed", {**outcome, "error": str(e)}
            extra["error"] = str(e)
    log_event(sweep_dir, job=job["name"], event=state, **extra)
    if state == "failed":
        progress.write(f"sweep: job {job['name']} failed: {outcome.get('error')}")
    return state


def run_local(todo: list[dict[str, Any]], cfg: SweepConfig, sweep_dir: Path, deadline: float | None,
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
                log_event(sweep_dir, job=job["name"], event="start", threads=threads)
            if not running:
                break
            interrupt.check()
            for sentinel in wait(list(running), timeout=1.0):
                proc, job, out_path = running.pop(sentinel)
                proc.join()
                outcome = (json.loads(out_path.read_text()) if out_path.exists()
                           else {"status": "failed", "error": f"worker exited with code {proc.exitcode}"})
                states[job["name"]] = finish_job(job, outcome, sweep_dir, cfg.results, bar)
    except KeyboardInterrupt:
        for proc, job, _ in running.values():
            proc.terminate()
        for proc, job, _ in running.values():
            proc.join()
            log_event(sweep_dir, job=job["name"], event="stopped", error="interrupted")
        raise
    return states
