"""Pick-and-place datasets: noisy-expert training transitions and successful expert demos (protocol §P5, §P7).

The file layout is documented in :mod:`actionbind.data.pickplace.store`.

Episodes (protocol §P7): training episodes end at the tower-of-4 goal, after 20 actions, or when invalid (a free
cube left the workspace; the invalid transition is dropped). Episodes in which any zero-shot goal holds
after an action are dropped (``dropped_zero_shot``). The file holds exactly ``transitions`` transitions;
the last episode is cut to fit (``truncated``). Demos keep only episodes that reach the task's goal.

Randomness, workers and resuming: attempt ``e`` draws everything from
``SeedSequence(seed, spawn_key=(domain, e))`` (domain 0 training, 1 + task index demos), so attempts of
the two kinds never share seeds. Attempts are grouped into chunks of ``chunk_size``; every finished chunk is
written as a complete file ``<out>.parts/chunk-NNNNN.h5`` (atomically), and a rerun with the same settings
skips the chunks it finds. The final file is the merge of the first chunks in index order, so it does not
depend on the number of workers. The parts folder is removed after a successful merge unless
``keep_parts``.

State shards (:mod:`.states`): every chunk also writes the simulator states of its stored states and its cheap
arrays to ``<states>/chunk-NNNNN.npz`` (before its chunk file, so a chunk file never lacks its shard), and the
states folder is kept. A chunk whose shard exists is drawn from it instead of simulated, so a rerun after the
parts or the file are lost costs rendering only; ``from_states`` rebuilds a whole file that way and refuses to
simulate. Workers are spawned processes: a script calling with ``workers > 1`` needs an
``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from actionbind.data.hdf5 import decode_attr
from actionbind import interrupt
from actionbind.data.pool import ordered_chunks
from actionbind.envs.pickplace import config as C
from actionbind.data.pickplace.episodes import _arrays, demo_episode, train_episode
from actionbind.envs.pickplace.experts import NoisyDataPolicy
from actionbind.envs.pickplace.tasks import TRAIN_TASK, check_task
from actionbind.data.pickplace.states import (rebuild_arrays, renderer_for, shard_path, states_folder,
                                              write_shard)
from actionbind.data.pickplace.store import (ALL_FIELDS, ENV_ID, EPISODE_FIELDS, FORMAT, FORMAT_VERSION, RNG_SCHEME,
                                             STATE_FIELDS, TRANSITION_FIELDS, PickPlaceData, PickPlaceWriter,
                                             load_pickplace, open_pickplace)
from actionbind.errors import ActionbindError

__all__ = ["collect_pickplace_train", "collect_pickplace_demos", "load_pickplace", "open_pickplace", "PickPlaceData",
           "PickPlaceWriter", "FORMAT", "FORMAT_VERSION", "ENV_ID"]

# -- chunked, resumable, parallel collection ---------------------------------------------------------------

CHUNK_SIZE = {"train": 32, "demos": 8}   # attempts per chunk file: the unit of resuming, not of the data


@dataclass(frozen=True)
class _Job:
    """Everything that determines the attempts of a collection (picklable for worker processes)."""

    kind: str                          # "train" or "demos"
    task: str
    seed: int
    chunk_size: int
    config: C.PickPlaceConfig
    policy: NoisyDataPolicy | None     # training only
    parts: str                         # the folder of chunk files
    states: str = ""                   # the folder of state shards ("": none written or read)
    rebuild: bool = False              # draw every chunk from its shard; never simulate

    def settings(self) -> dict[str, Any]:
        return {"kind": self.kind, "task": self.task, "seed": self.seed, "chunk_size": self.chunk_size,
                "config": self.config.describe(), "policy": self.policy.describe() if self.policy else "plan_expert",
                "format_version": FORMAT_VERSION, "rng": RNG_SCHEME}


_ENVS: dict[Any, Any] = {}   # one env per process and settings, reused across chunks


def _env(job: _Job):
    from actionbind.envs.pickplace.env import PickPlaceEnv

    key = (job.task, job.config)
    if key not in _ENVS:
        _ENVS[key] = PickPlaceEnv(task=job.task, config=job.config)
    return _ENVS[key]


def _chunk_path(job: _Job, j: int) -> Path:
    return Path(job.parts) / f"chunk-{j:05d}.h5"


def run_chunk(job: _Job, j: int, events=None) -> dict[str, Any]:
    """Play attempts ``j * chunk_size ..`` of ``job`` into their chunk file (or draw it from its state shard, or
    reuse a finished one); ``events`` (a queue) receives the length of every kept episode (0 for a dropped
    attempt) as it ends."""
    path = _chunk_path(job, j)
    shard = shard_path(job.states, j) if job.states else None
    settings = json.loads(json.dumps(job.settings()))
    if path.exists() and (job.rebuild or shard is None or shard.exists()):
        try:
            with open_pickplace(path) as f:
                if decode_attr(f.attrs["settings"]) == settings:
                    return {**decode_attr(f.attrs["summary"]), "resumed": True}
        except (ActionbindError, KeyError, OSError):
            pass  # unreadable or foreign: make it again
    t0 = time.perf_counter()
    if shard is not None and (job.rebuild or shard.exists()):
        arrays, summary = rebuild_arrays(renderer_for(job.config), shard, settings, events)
        summary = {**summary, "seconds": time.perf_counter() - t0, "resumed": False, "rebuilt": True}
    else:
        arrays, summary = _play(job, j, events)
        if shard is not None:
            write_shard(shard, arrays, settings, summary)
    writer = PickPlaceWriter(path, {"kind": job.kind, "task": job.task, "settings": job.settings(),
                                    "summary": summary})
    try:
        writer.append(arrays)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return summary


def _play(job: _Job, j: int, events=None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Simulate the attempts of chunk ``j``: its arrays (sim_* included) and summary."""
    env = _env(job)
    t0, steps0 = time.perf_counter(), env.actions_taken
    kept, dropped = [], Counter()
    for attempt in range(j * job.chunk_size, (j + 1) * job.chunk_size):
        interrupt.check()                              # in-process runs stop between attempts
        if job.kind == "train":
            r = train_episode(env, job.policy, job.seed, attempt)
        else:
            r = demo_episode(env, job.task, job.seed, attempt)
        if isinstance(r, str):
            dropped[r] += 1
        else:
            kept.append(r)
        if events is not None:
            events.put(0 if isinstance(r, str) else r.length)
    summary = {"chunk": j, "attempts": job.chunk_size, "lengths": [ep.length for ep in kept],
               "dropped": dict(dropped), "seconds": time.perf_counter() - t0,
               "actions_taken": env.actions_taken - steps0, "resumed": False}
    return _arrays(kept), summary


def _chunks(job: _Job, workers: int, events=None):
    """Chunk summaries in index order 0, 1, 2, ... until the consumer stops (finished chunks are kept, so a
    rerun resumes)."""
    yield from ordered_chunks(functools.partial(run_chunk, job, events=events), workers,
                              what="pick-and-place collection")


def _head(arrays: dict[str, np.ndarray], episodes: int, last_length: int | None = None) -> dict[str, np.ndarray]:
    """The first ``episodes`` episodes of a chunk's arrays (local indices), the last one optionally cut to
    ``last_length`` transitions (then marked ``truncated``)."""
    lengths = arrays["episode_length"][:episodes].astype(np.int64)
    if last_length is not None and episodes and last_length < lengths[-1]:
        lengths[-1] = last_length
    else:
        last_length = None
    n_tr = int(lengths.sum())
    n_st = int(arrays["episode_start"][episodes - 1]) + int(lengths[-1]) + 1 if episodes else 0
    out = {k: arrays[k][:n_st] for k in STATE_FIELDS}
    out.update({k: arrays[k][:n_tr] for k in TRANSITION_FIELDS})
    out.update({k: arrays[k][:episodes].copy() for k in EPISODE_FIELDS})
    if last_length is not None:
        out["episode_length"][-1] = last_length
        out["truncated"][-1], out["success"][-1], out["invalid"][-1] = 1, 0, 0
    return out


def _first_transitions(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The first ``n`` transitions of a chunk's arrays; the last episode kept may be cut."""
    ends = np.cumsum(arrays["episode_length"].astype(np.int64))
    if n >= (ends[-1] if len(ends) else 0):
        return arrays
    e = int(np.searchsorted(ends, n))                           # the episode holding transition n - 1
    return _head(arrays, e + 1, n - int(ends[e - 1] if e else 0))


def _read_chunk(path: Path) -> dict[str, np.ndarray]:
    with open_pickplace(path) as f:
        return {k: f[k][()] for k in ALL_FIELDS}


def _progress_events(bar, kind: str, target: int):
    """A queue the workers report finished attempts to, and a thread that moves ``bar`` by episode (demos) or
    by transitions (train); returns the queue and the function that stops the thread."""
    import queue
    import threading
    import multiprocessing as mp

    from multiprocessing.managers import SyncManager

    manager = SyncManager(ctx=mp.get_context("spawn"))
    manager.start(interrupt.end_with_parent)         # no orphaned queue server when the collector is killed -9
    events = manager.Queue()
    done = threading.Event()

    def drain():
        while not done.is_set():
            try:
                length = events.get(timeout=0.2)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            n = length if kind == "train" else int(length > 0)
            bar.update(max(0, min(n, target - bar.n)))

    thread = threading.Thread(target=drain, daemon=True)
    thread.start()

    def stop():
        done.set()
        thread.join()
        manager.shutdown()
    return events, stop


def _collect(job: _Job, out_path: str | os.PathLike, target: int, workers: int, progress: bool,
             keep_parts: bool, max_attempts: int) -> dict[str, Any]:
    """Run chunks until ``target`` transitions (train) or episodes (demos) exist, then merge them."""
    from actionbind.progress import progress_bar

    if int(workers) < 1:
        raise ActionbindError(f"workers must be >= 1, got {workers}")
    out_path, parts = Path(out_path), Path(job.parts)
    parts.mkdir(parents=True, exist_ok=True)
    manifest = parts / "manifest.json"
    settings = json.loads(json.dumps(job.settings()))
    if manifest.exists() and json.loads(manifest.read_text()) != settings:
        raise ActionbindError(f"{parts} holds chunks of a collection with other settings; rerun with the same "
                              f"settings to resume, or delete the folder ({manifest})")
    manifest.write_text(json.dumps(settings, indent=1))

    unit = "transition" if job.kind == "train" else "episode"
    t0 = time.perf_counter()
    used: list[dict] = []
    have = 0
    bar = progress_bar(total=target, desc=f"pickplace {job.kind} {job.task}", unit=f" {unit}s", unit_scale=False,
               disable=not progress)
    events, stop = (_progress_events(bar, job.kind, target) if progress else (None, None))
    chunks = _chunks(job, int(workers), events)
    try:
        for summary in chunks:
            used.append(summary)
            got = sum(summary["lengths"]) if job.kind == "train" else len(summary["lengths"])
            if summary.get("resumed") or events is None:     # chunks from an earlier run send no events
                bar.update(max(0, min(got, target - bar.n)))
            have += got
            if have >= target:
                break
            if len(used) * job.chunk_size >= max_attempts:
                raise ActionbindError(f"pick-and-place {job.kind} {job.task}: only {have} of {target} {unit}s after "
                                      f"{len(used) * job.chunk_size} attempts; finished chunks are kept in {parts}")
    finally:
        chunks.close()
        if stop is not None:
            stop()
        bar.close()
    collect_s = time.perf_counter() - t0

    # merge the used chunks in index order, the last one cut to the target
    writer = PickPlaceWriter(out_path, {"kind": job.kind, "task": job.task, "seed": job.seed,
                                        "settings": job.settings(), "config": job.config.describe(),
                                        "policy": job.settings()["policy"], "chunk_size": job.chunk_size,
                                        "rng": RNG_SCHEME, "protocol": "docs/protocol.md §P5, §P7",
                                        "states_folder": job.states})
    remaining = target
    fallback_boxes = visible_boxes = picks = failed = 0
    try:
        for summary in used:
            a = _read_chunk(_chunk_path(job, summary["chunk"]))
            if job.kind == "train":
                a = _first_transitions(a, remaining)
                remaining -= len(a["actions"])
            else:
                keep = min(remaining, len(a["episode_start"]))
                remaining -= keep
                a = _head(a, keep)
            st, ep = writer.counts["states"], writer.counts["episodes"]
            a["state"] = a["state"] + st
            a["episode"] = a["episode"] + ep
            a["episode_start"] = a["episode_start"] + st
            writer.append(a)
            free = a["held"][:, :, None] == 0                                         # [s, 6, 1]
            fallback_boxes += int(np.sum(a["fallback"].astype(bool) & free))
            visible_boxes += int(np.sum(np.broadcast_to(free, a["fallback"].shape)))
            is_pick = a["action_type"] == 0
            picks += int(is_pick.sum())
            failed += int(np.sum(is_pick & (a["cube"] < 0)))
        n_tr = writer.counts["transitions"]
        n_ep = writer.counts["episodes"]
        dropped: Counter = Counter()
        for s in used:
            dropped.update(s["dropped"])
        attempts = sum(s["attempts"] for s in used)
        fresh = [s for s in used if not s["resumed"]]
        fresh_actions = sum(s["actions_taken"] for s in fresh)
        success = writer.read("success")
        stats = {
            "attempts": attempts, "episodes": n_ep, "transitions": n_tr, "states": writer.counts["states"],
            "dropped": dict(sorted(dropped.items())), "success_fraction": float(success.mean()) if n_ep else 0.0,
            "mean_episode_length": n_tr / max(n_ep, 1), "invalid_episodes": int(writer.read("invalid").sum()),
            "failed_grasps": failed, "picks": picks, "fallback_boxes": fallback_boxes,
            "fallback_fraction": fallback_boxes / max(visible_boxes, 1),
            "chunks": len(used), "resumed_chunks": len(used) - len(fresh),
            "rebuilt_chunks": sum(1 for s in fresh if s.get("rebuilt")), "workers": int(workers),
            "seconds": collect_s,
            "seconds_per_action": sum(s["seconds"] for s in fresh) / max(fresh_actions, 1),
            "transitions_per_s": sum(sum(s["lengths"]) for s in fresh) / collect_s if fresh else 0.0,
        }
        if job.kind == "train":
            stats["expert_fraction"] = float(writer.read("expert").mean()) if n_tr else 0.0
        else:  # success of the noiseless plan over the attempts that had one (used chunks, all attempts)
            planned = attempts - dropped.get("no_plan", 0)
            stats["plan_success_fraction"] = sum(len(s["lengths"]) for s in used) / max(planned, 1)
        writer.set_attrs(stats=stats, **{k: v for k, v in stats.items() if not isinstance(v, dict)})
        writer.close()
    except BaseException:
        writer.abort()
        raise
    if not keep_parts:
        shutil.rmtree(parts, ignore_errors=True)
    return {**stats, "path": str(out_path)}


def collect_pickplace_train(out_path: str | os.PathLike, transitions: int = 200_000, seed: int = 0,
                            workers: int = 1, *, policy: NoisyDataPolicy | None = None,
                            config: C.PickPlaceConfig | None = None, chunk_size: int = CHUNK_SIZE["train"],
                            progress: bool = True, keep_parts: bool = False,
                            states: str | os.PathLike | None = None, from_states: bool = False) -> dict[str, Any]:
    """Collect the tower-of-4 training set (protocol §P7): ``transitions`` noisy-expert transitions.

    Args:
        out_path: the HDF5 file; chunks go to ``<out_path>.parts/`` until the merge.
        transitions: exact number of transitions stored (paper: 200,000, about 16k episodes).
        seed: base seed of the attempt seeds.
        workers: processes; the file does not depend on it.
        policy: the data policy, default :class:`NoisyDataPolicy` (70 % expert, 1 cm noise).
        config: env settings (default those of docs/protocol.md §P11).
        chunk_size: attempts per chunk file, the unit of resuming (32 attempts take about a minute on one
            core); the data does not depend on it.
        progress: report progress (a bar on a terminal).
        keep_parts: keep the chunk files after the merge.
        states: the folder of the state shards, written as chunks finish and kept (default ``<out_path>.states``;
            "" writes none); a chunk whose shard is there is drawn from it, not simulated.
        from_states: rebuild the file from the shards in ``states`` without simulating (a missing or damaged
            shard is an error naming it); the datasets equal those of the collection that wrote the shards.

    Returns:
        The statistics also stored as attributes: ``attempts``, ``episodes``, ``transitions``, ``dropped``
        (by reason), ``success_fraction`` (episodes reaching the tower), ``mean_episode_length``,
        ``failed_grasps``, ``fallback_boxes``, ``fallback_fraction``, ``seconds``, ``seconds_per_action``
        (per worker), ``transitions_per_s`` (this run), ``rebuilt_chunks`` (drawn from their shards) and ``path``.
    """
    if int(transitions) < 1:
        raise ActionbindError(f"transitions must be >= 1, got {transitions}")
    if int(chunk_size) < 1:
        raise ActionbindError(f"chunk_size must be >= 1, got {chunk_size}")
    job = _Job("train", TRAIN_TASK, int(seed), int(chunk_size), config or C.PickPlaceConfig(),
               policy or NoisyDataPolicy(), str(Path(str(out_path) + ".parts")),
               *states_folder(out_path, states, from_states))
    return _collect(job, out_path, int(transitions), workers, progress, keep_parts,
                    max_attempts=int(transitions) + 1000)


def collect_pickplace_demos(task: str, out_path: str | os.PathLike, episodes: int = 100, seed: int = 1,
                            workers: int = 1, *, config: C.PickPlaceConfig | None = None,
                            chunk_size: int = CHUNK_SIZE["demos"], progress: bool = True,
                            keep_parts: bool = False, max_attempts: int | None = None,
                            states: str | os.PathLike | None = None, from_states: bool = False) -> dict[str, Any]:
    """Collect ``episodes`` successful noiseless expert demos of ``task`` (protocol §P7 evaluation data).

    Failed demos and starts without a plan (row tasks blocked both ways) are skipped; their counts are in
    ``dropped`` and ``plan_success_fraction`` is the expert's success over the attempts with a plan. Seeds come
    from a stream of their own per task, disjoint from the training stream. Same arguments and return value as
    :func:`collect_pickplace_train`; ``max_attempts`` (default ``5 * episodes + 50``) stops a collection whose
    expert keeps failing.
    """
    check_task(task)
    if int(episodes) < 1:
        raise ActionbindError(f"episodes must be >= 1, got {episodes}")
    if int(chunk_size) < 1:
        raise ActionbindError(f"chunk_size must be >= 1, got {chunk_size}")
    job = _Job("demos", task, int(seed), int(chunk_size), config or C.PickPlaceConfig(), None,
               str(Path(str(out_path) + ".parts")), *states_folder(out_path, states, from_states))
    return _collect(job, out_path, int(episodes), workers, progress, keep_parts,
                    max_attempts=int(max_attempts) if max_attempts else 5 * int(episodes) + 50)
