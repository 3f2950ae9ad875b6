"""Evaluation of a grid-world or Atari run: multi-step ranking (Hits@k, MRR), slot correlation, slot fit and
binding accuracy.

For each horizon h the source is obs_0 of every eval episode, the model rolls out the ground-truth actions
a_0..a_{h-1} (hard attention re-selects its slot at every step), and the target is the encoding of obs_h.
One rollout to the largest horizon serves all horizons; targets and the slot-correlation states come from one
encoding of every frame. Ranking is over the whole eval set (``docs/protocol.md``, evaluation).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from actionbind.config import EvalConfig
from actionbind.data.checks import check_data
from actionbind.data.datasets import PathSet, check_fits
from actionbind.data.hdf5 import load_episodes
from actionbind.errors import ActionbindError
from actionbind.metrics.binding import assign_slots, binding_accuracy, slot_object_fit, tracked_accuracy
from actionbind.metrics.correlation import slot_correlation
from actionbind.metrics.ranking import duplicate_pairs, positive_ranks, ranking_metrics
from actionbind.models.world_model import WorldModel
from actionbind.precision import autocast, resolve_device, resolve_precision
from actionbind import interrupt
from actionbind.atomic import append_jsonl, atomic_save_npz, atomic_write_text
from actionbind.runs.folder import cpu_seconds, eval_lock
from actionbind.runs.load import load_model
from actionbind.progress import progress_bar


@torch.no_grad()
def encode_all(model: WorldModel, paths: PathSet, batch: int, device, precision: str,
               bar=None) -> torch.Tensor:
    """Slots of every observation of every episode: [E, T+1, K, D] fp32 on the CPU (``bar`` counts frames)."""
    E, T = paths.num_episodes, paths.steps
    out = torch.empty(E, T + 1, model.cfg.num_slots, model.cfg.embed_dim)
    for s in range(0, E, batch):
        ep = torch.arange(s, min(E, s + batch), device=paths.store.device)
        for t in range(T + 1):
            interrupt.check()
            with autocast(device, precision):
                out[s:s + len(ep), t] = model.encode(paths.obs(ep, t).to(device)).float().cpu()
            if bar is not None:
                bar.update(len(ep))
    return out


@torch.no_grad()
def rollout_all(model: WorldModel, z0: torch.Tensor, actions: torch.Tensor, horizons: Sequence[int],
                batch: int, device, precision: str) -> dict[int, torch.Tensor]:
    """Predicted slots after h steps for each horizon: {h: [E, K, D]}."""
    H = max(horizons)
    preds = {h: torch.empty_like(z0) for h in horizons}
    for s in range(0, len(z0), batch):
        z = z0[s:s + batch].to(device)
        a = actions[s:s + batch].to(device)
        for t in range(H):
            interrupt.check()
            with autocast(device, precision):
                z = model.step(z, a[:, t]).float()
            if t + 1 in preds:
                preds[t + 1][s:s + len(z)] = z.cpu()
    return preds


ALSO_DEDUP = {"mask": "rank1", "rank1": "mask"}
"""Where a state-id dedup rule is used (Atari), each horizon also holds the other one's metrics as
``dedup_<rule>``: ``mask`` (the paper's wording) beside ``rank1`` (the authors' ranking code)."""


def evaluate(run_dir: str | Path, data: str | Path, *, horizons: Sequence[int] = (1, 5, 10),
             ks: Sequence[int] = (1, 5, 10), dedup: str = "none", ties: str = "optimistic", negatives: int = 0,
             correlation: bool = True, batch: int = 1000, device: str = "auto", precision: str = "fp32",
             embeddings: str | Path | None = None, unseen_in: str | Path | None = None,
             weights: str = "model.safetensors", save: bool = True, progress: bool = True) -> dict:
    """Evaluate a run folder on an eval dataset; returns (and saves to ``eval.json``) the results. With ``save``
    the run folder is this process's for the whole evaluation, and a failure leaves it unchanged. With
    ``unseen_in`` (a train split) each horizon also holds ``unseen``: the metrics over the queries that split
    does not hold verbatim (:func:`actionbind.data.overlap.seen_queries`), and their count. ``run_dir`` may
    also be a model file of the zoo or a loaded :class:`actionbind.api.Run`."""
    opts = EvalConfig(run=str(Path(run_dir)), data=str(data), horizons=tuple(horizons), ks=tuple(ks), dedup=dedup,
                      ties=ties, negatives=negatives, correlation=correlation, embeddings=str(embeddings or ""),
                      unseen_in=str(unseen_in or ""), weights=weights, save=save, batch=batch, device=device,
                      precision=precision)
    return evaluate_with(opts, progress)


def evaluate_with(opts: EvalConfig, progress: bool = True) -> dict:
    """:func:`evaluate` with its options as one validated :class:`~actionbind.config.EvalConfig` (``opts.data``
    named, ``opts.dedup`` a rule rather than ``run``)."""
    if opts.dedup == "run":
        raise ActionbindError("evaluate_with needs a dedup rule (none, mask or rank1), not 'run'; evaluate_options "
                              "resolves it from the run")
    with eval_lock(opts.run, opts.save):
        return _evaluate(opts, progress)


def _evaluate(opts: EvalConfig, progress: bool) -> dict:
    run_dir, data = Path(opts.run), opts.data
    t0, c0 = time.perf_counter(), cpu_seconds()
    dev = resolve_device(opts.device)
    prec = resolve_precision(opts.precision, dev)
    if opts.embeddings:
        from actionbind.data import check_output

        check_output(opts.embeddings)
    model, cfg = load_model(run_dir, opts.weights, device=str(dev))
    check_data(cfg, data, "eval", max(opts.horizons))
    ep = load_episodes(data)
    paths = PathSet(ep, cfg.action_encoding)
    check_fits(cfg.model, paths.channels, paths.action_dim, ep.frames.shape[-2], cfg.action_encoding, str(data))
    if max(opts.horizons) > paths.steps:
        raise ActionbindError(f"{data}: episodes have {paths.steps} steps, horizon {max(opts.horizons)} requested")
    if opts.negatives >= paths.num_episodes:   # negatives are other episodes' targets, drawn without replacement
        raise ActionbindError(f"--negatives {opts.negatives}: {data} holds {paths.num_episodes} episodes, so a target "
                              f"has at most {paths.num_episodes - 1} negatives (0: all of them)")
    if opts.dedup != "none" and paths.state_ids is None:
        raise ActionbindError(f"{data}: dedup={opts.dedup!r} needs state ids, which this dataset does not store")
    seen = None
    if opts.unseen_in:
        from actionbind.data.overlap import seen_queries

        check_data(cfg, opts.unseen_in, "--unseen-in")       # a split to compare with, of any kind
        seen = seen_queries(load_episodes(opts.unseen_in), ep, opts.horizons)           # {h: bool [E]}
    ids_all = paths.state_ids
    objects = tracked_objects(ep)
    del ep

    with progress_bar(total=paths.num_episodes * (paths.steps + 1), desc=f"encode {Path(data).name}", unit=" frames",
              disable=not progress, leave=False) as bar:
        z_all = encode_all(model, paths, opts.batch, dev, prec, bar)  # [E, T+1, K, D]
    t_enc = time.perf_counter() - t0
    preds = rollout_all(model, z_all[:, 0], paths.actions, opts.horizons, opts.batch, dev, prec)
    results: dict = {"run": str(run_dir), "data": str(data), "episodes": paths.num_episodes, "dedup": opts.dedup,
                     "ties": opts.ties, "negatives": opts.negatives or paths.num_episodes - 1, "precision": prec,
                     "device": str(dev), "horizons": {}}
    if opts.unseen_in:
        results["unseen_in"] = str(opts.unseen_in)
    also = ALSO_DEDUP.get(opts.dedup)
    for h in opts.horizons:
        ids = ids_all[:, h] if ids_all is not None else None
        ranks = positive_ranks(z_all[:, h], preds[h], ids=ids, dedup=opts.dedup, ties=opts.ties,
                               negatives=opts.negatives)
        res = ranking_metrics(ranks, opts.ks)
        if ids is not None:
            res["duplicate_pairs"] = duplicate_pairs(ids)
        if also:                                   # the other dedup rule, over all queries, for comparison
            res[f"dedup_{also}"] = ranking_metrics(
                positive_ranks(z_all[:, h], preds[h], ids=ids, dedup=also, ties=opts.ties, negatives=opts.negatives),
                opts.ks)
        if seen is not None:                       # ranked among all candidates, averaged over unseen queries
            keep = ~seen[h]
            res["unseen"] = {"queries": int(keep.sum()),
                             **(ranking_metrics(ranks[keep], opts.ks) if keep.any() else {})}
        results["horizons"][str(h)] = res
    if opts.correlation:
        results["slot_correlation"] = slot_correlation(z_all.reshape(-1, *z_all.shape[2:]).numpy())
    if objects is not None and objects.positions.shape[2] <= model.cfg.num_slots:
        results.update(slot_binding(model, z_all, paths.actions, objects, opts.batch, dev, prec))
    results["seconds"] = time.perf_counter() - t0
    results["cpu_seconds"] = cpu_seconds() - c0
    results["encode_seconds"] = t_enc
    if opts.embeddings:
        arrays = {"z_all": z_all.numpy()}
        arrays.update({f"pred_{h}": preds[h].numpy() for h in opts.horizons})
        arrays.update({f"target_{h}": z_all[:, h].numpy() for h in opts.horizons})
        if ids_all is not None:
            arrays["state_ids"] = ids_all
        path = Path(opts.embeddings)
        atomic_save_npz(path if path.suffix == ".npz" else path.with_suffix(".npz"), arrays)
    if opts.save:
        atomic_write_text(Path(run_dir) / "eval.json", json.dumps(results, indent=2))
        append_jsonl(Path(run_dir) / "metrics.jsonl", {"eval": results})
    return results


def evaluate_training_run(run_dir: str | Path, cfg, save: bool = True) -> dict:
    """The end-of-training evaluation of a grid-world or Atari run (TrainConfig ``cfg``) on its one eval dataset,
    with the run's dedup and, with ``eval_unseen``, the scores of the queries its train data does not hold."""
    if len(cfg.eval_data) != 1:
        raise ActionbindError(f"run {run_dir}: a {cfg.env or 'grid-world'} evaluation takes one eval dataset, "
                              f"the config names {len(cfg.eval_data)}")
    return evaluate(run_dir, cfg.eval_data[0], dedup=cfg.eval_dedup, device=cfg.device,
                    unseen_in=cfg.train_data if cfg.eval_unseen else None, save=save, progress=save)


def evaluate_options(cfg, train_cfg) -> dict:
    """``actionbind eval`` of a grid-world or Atari run with the options ``cfg`` (an ``EvalConfig``; the data
    default to the run's one eval dataset, the dedup to the run's own)."""
    if not cfg.data and len(train_cfg.eval_data) > 1:
        raise ActionbindError(f"the run {cfg.run} names {len(train_cfg.eval_data)} eval datasets: pass one with --data")
    data = cfg.data or (train_cfg.eval_data[0] if train_cfg.eval_data else "")
    if not data:
        raise ActionbindError(f"no eval dataset: pass --data (the run {cfg.run} names none)")
    dedup = train_cfg.eval_dedup if cfg.dedup == "run" else cfg.dedup
    return evaluate_with(replace(cfg, data=data, dedup=dedup))


@dataclass(frozen=True)
class TrackedObjects:
    """The ground truth of the binding analysis, read from an eval dataset (never given to a model)."""

    positions: np.ndarray       # float [E, T+1, J, 2] (row, column) of each object; NaN while off the screen
    acted: np.ndarray           # int [E, T]: the object each recorded action acts on
    names: tuple[str, ...]      # [J]


def tracked_objects(ep) -> TrackedObjects | None:
    """Objects of a grid-world dataset (its ``positions``; action ``a`` moves object ``a // 4``) or of an Atari
    one (positions read from the RAM, :func:`actionbind.envs.atari.ram_positions`; every action moves the
    agent, object 0); None for data that locate no object."""
    if "positions" in ep.extras:
        pos = ep.extras["positions"]                                   # [E, T+1, J, 2]
        return TrackedObjects(pos, ep.actions // 4, tuple(f"object {j}" for j in range(pos.shape[2])))
    game = ep.attrs.get("game")
    if "ram" in ep.extras and game:
        from actionbind.envs.atari import get_game, ram_positions

        names = tuple(o.name for o in get_game(game).objects)
        return TrackedObjects(ram_positions(game, ep.extras["ram"]), np.zeros_like(ep.actions), names)
    return None


@torch.no_grad()
def slot_binding(model: WorldModel, z_all: torch.Tensor, actions: torch.Tensor, objects: TrackedObjects,
                 batch: int, device, precision: str, sample: int = 256) -> dict:
    """Which object each slot tracks, and (soft/hard attention) whether the attention picks it.

    ``slot_fit``: per slot, the object it is assigned to (one-to-one, by the R^2 of a linear fit of the
    object's position from the slot over every eval frame where the object is on the screen) and that R^2,
    with the objects' names. ``binding``: over every eval transition, the fraction whose attention argmax is
    the acted-on object's slot (grid worlds: object ``a // 4``; Atari: the agent, so the share of transitions
    whose attention goes to the agent's slot), the mean weight on it, the confusion matrix, and
    ``tracked_accuracy`` (the same fraction, counting only slots that also track their object). ``sample``:
    embeddings and positions of a fixed random subset of frames, for the report's figures."""
    E, T1, K, D = z_all.shape
    z = z_all.reshape(E * T1, K, D).numpy()                            # [M, K, D]
    pos = objects.positions.reshape(E * T1, *objects.positions.shape[2:])  # [M, J, 2]
    r2 = slot_object_fit(z, pos)                                       # [K, J]
    slot_of_object = assign_slots(r2)                                  # [J]
    J = len(slot_of_object)
    object_of_slot = [-1] * K
    for j, k in enumerate(slot_of_object):
        object_of_slot[int(k)] = j
    fit = {"object_of_slot": object_of_slot, "slot_of_object": slot_of_object.tolist(),
           "r2_assigned": [float(r2[k, j]) for j, k in enumerate(slot_of_object)],
           "r2": np.round(r2, 4).tolist(), "objects": list(objects.names)}
    pick = np.random.default_rng(0).choice(len(z), size=min(sample, len(z)), replace=False)
    out = {"slot_fit": fit, "sample": {"z": np.round(z[pick], 4).tolist(), "positions": pos[pick].tolist()}}
    if model.attention is not None:
        alpha = torch.empty(E, T1 - 1, K)
        for s in range(0, E, batch):
            for t in range(T1 - 1):
                with autocast(device, precision):
                    w = model.attention_weights(z_all[s:s + batch, t].to(device), actions[s:s + batch, t].to(device))
                alpha[s:s + batch, t] = w.float().cpu()                # [b, K]
        acted = objects.acted.reshape(-1)                              # [E*T]
        if acted.max() < J:
            b = binding_accuracy(alpha.reshape(-1, K).numpy(), acted, slot_of_object)
            b["tracked_accuracy"] = tracked_accuracy(b["confusion"], slot_of_object, fit["r2_assigned"])
            out["binding"] = b
    return out
