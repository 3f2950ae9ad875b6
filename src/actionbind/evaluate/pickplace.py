"""Evaluation of a factored (pick-and-place) run: position probe, action-sequence ranking, attention read-out.

Follows FWM §IV-A (``docs/protocol.md``, pick and place):

* **Block-position RMSE** (cm): a probe MLP Dz -> 256 -> 256 -> 3, shared by the slots, learns the true cube
  centres from the frozen model's latents of the probe states (default: the training file). On each demo
  file it probes (a) every encoded demo state (``rmse_encoded``, the "t = 0" value of §P9) and (b) the
  rollout from E(s_0) along the demo's actions, t = 0..T (``rmse``, the headline; ``rmse_rollout`` for
  t > 0 only). Per-coordinate, Euclidean, and held-cubes-excluded variants; per task and pooled over the
  zero-shot tasks.
* **Action ranking** (Hits@1, MRR): every action of a demo is moved by r (cos th, sin th), r ~ U[0, eps],
  10 copies per demo; a copy whose replay in the simulator still reaches the goal is resampled (up to ``max_tries``;
  the demo is dropped at the cap). The copies do not depend on the model and are cached beside the demo file
  (:func:`actionbind.data.pickplace.negatives.demo_negatives`). The 11 sequences are rolled out from E(s_0) and ranked
  by their squared distance to E(s_T) (:func:`actionbind.metrics.ranking.candidate_ranks`); where the true sequence
  stands among its copies (rank counts, the fraction ranked last, the mean fraction of copies closer than it, ties) is
  reported beside Hits@1 (:func:`actionbind.metrics.ranking.rank_diagnostics`), and why: each rollout's distance split
  into its predicted motion from E(s_0) and that motion's alignment with the true change (``motion``;
  :func:`actionbind.metrics.ranking.motion_diagnostics`).
* **Attention** (soft runs): alpha per object at every demo step, from the encoded state E(s_t) and from the rollout's
  predicted state; saved to ``attention-<task>.npz``/``.json``, a few demos plotted to PNG.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from actionbind.progress import progress_iter

from actionbind.config import FWMConfig, FWMEvalConfig
from actionbind.data.checks import check_data
from actionbind.data.pickplace.datasets import PickPlaceStates, action_vectors
from actionbind.data.pickplace.negatives import CM, demo_arrays, demo_negatives
from actionbind.data.pickplace.store import PickPlaceData, load_pickplace
from actionbind.envs.pickplace.tasks import ZERO_SHOT_TASKS
from actionbind.errors import ActionbindError
from actionbind.metrics.probe import position_summary, probe_positions, train_probe
from actionbind.metrics.ranking import (candidate_distances, distance_parts, motion_diagnostics, rank_diagnostics,
                                       ranking_metrics, ranks_from_distances)
from actionbind.precision import resolve_device
from actionbind import interrupt
from actionbind.atomic import append_jsonl, atomic_save_npz, atomic_write_text
from actionbind.runs.folder import cpu_seconds, eval_lock
from actionbind.runs.load import load_model, save_weights


# -- encoding and rollouts ---------------------------------------------------------------------------------

@torch.no_grad()
def encode_states(model, states: PickPlaceStates, idx: np.ndarray, batch: int = 1024) -> torch.Tensor:
    """Latents of the given state indices: [n, K, Dz] fp32 on the CPU."""
    out = []
    for s in range(0, len(idx), batch):
        i = torch.as_tensor(idx[s:s + batch], device=states.device)
        out.append(model.encode(states.obs(i)).float().cpu())
    return torch.cat(out) if out else torch.empty(0, states.num_slots, model.cfg.embed_dim)


def model_actions(xy: np.ndarray, action_type: np.ndarray, type_bit: bool) -> torch.Tensor:
    """:func:`~actionbind.data.pickplace.datasets.action_vectors` as a tensor."""
    return torch.from_numpy(action_vectors(xy, action_type, type_bit))


@torch.no_grad()
def rollout(model, z0: torch.Tensor, actions: torch.Tensor, device) -> tuple[torch.Tensor, torch.Tensor | None]:
    """z0 [B, K, Dz], actions [B, T, Da] -> latents [B, T+1, K, Dz] (index 0 = z0) and, for soft models,
    the attention [B, T, K] computed from each predicted state before its step."""
    z, a = z0.to(device), actions.to(device)
    zs, alphas = [z], []
    for t in range(a.shape[1]):
        if model.attention is not None:
            alphas.append(model.attention_weights(z, a[:, t]))
        z = model.step(z, a[:, t])
        zs.append(z)
    alpha = torch.stack(alphas, 1).cpu() if alphas else None
    return torch.stack(zs, 1).float().cpu(), alpha


@torch.no_grad()
def one_step_check(model, data: PickPlaceData, z: torch.Tensor, type_bit: bool, limit: int = 4096) -> dict:
    """Eval-mode one-step fit on training transitions whose states are encoded in ``z`` [n, K, Dz]: the mean
    squared latent error of the model's prediction against that of predicting no change. A model that fits
    in training (train-mode BatchNorm) but not here has learned something eval mode does not reproduce."""
    s = data["state"]
    keep = np.flatnonzero(s + 1 < len(z))[:limit]
    if not len(keep):
        return {}
    s0 = torch.from_numpy(s[keep])
    a = model_actions(data["actions"][keep].astype(np.float64), data["action_type"][keep], type_bit)
    dev = next(model.parameters()).device
    pred = model.step(z[s0].to(dev), a.to(dev)).float().cpu()
    err = (pred - z[s0 + 1]).pow(2).sum(-1).mean().item()
    still = (z[s0] - z[s0 + 1]).pow(2).sum(-1).mean().item()
    return {"transitions": int(len(keep)), "model_sq_error": err, "no_change_sq_error": still,
            "ratio": err / still if still > 0 else float("nan")}


# -- the driver --------------------------------------------------------------------------------------------

def evaluate_fwm(run_dir: str | Path, data: Sequence[str | Path], *, probe_data: str = "", probe_states: int = 0,
                 probe_epochs: int = 5, probe_lr: float = 1e-3, probe_batch: int = 256, probe_hidden: int = 256,
                 ranking: bool = True, eps_cm: Sequence[float] = (3.0,), copies: int = 10, max_tries: int = 50,
                 simulate: bool = True, attention_demos: int = 3, seed: int = 0, weights: str = "model.safetensors",
                 batch: int = 1024, device: str = "auto", negatives_cache: str = "auto", workers: int = 1,
                 goal_check_factory=None, save: bool = True, progress: bool = True) -> dict:
    """Evaluate a factored run on demo files; returns (and saves to ``eval.json``) the results.

    ``goal_check_factory(data, e)`` -> callable (or None) replaces the simulator check (tests).
    ``negatives_cache``: see :func:`demo_negatives`. With ``save`` the run folder is this process's for the
    whole evaluation.
    """
    opts = FWMEvalConfig(run=str(Path(run_dir)), data=tuple(str(p) for p in data), probe_data=str(probe_data or ""),
                         probe_states=probe_states, probe_epochs=probe_epochs, probe_lr=probe_lr,
                         probe_batch=probe_batch, probe_hidden=probe_hidden, ranking=ranking,
                         eps_cm=tuple(eps_cm), copies=copies, max_tries=max_tries, simulate=simulate,
                         workers=workers, negatives_cache=negatives_cache, attention_demos=attention_demos,
                         seed=seed, weights=weights, save=save, batch=batch, device=device)
    return evaluate_fwm_with(opts, goal_check_factory, progress)


def evaluate_fwm_with(opts: FWMEvalConfig, goal_check_factory=None, progress: bool = True) -> dict:
    """:func:`evaluate_fwm` with its options as one validated :class:`~actionbind.config.FWMEvalConfig`
    (``opts.data`` naming the demo files)."""
    with eval_lock(opts.run, opts.save):      # a run folder, a model file or a loaded Run
        return _evaluate_fwm(opts, goal_check_factory, progress)


def _evaluate_fwm(opts: FWMEvalConfig, goal_check_factory, progress: bool) -> dict:
    t0, c0 = time.perf_counter(), cpu_seconds()
    run_dir, data = Path(opts.run), opts.data
    dev = resolve_device(opts.device)
    model, cfg = load_model(run_dir, opts.weights, device=str(dev))
    if not isinstance(cfg.model, FWMConfig):
        raise ActionbindError(f"{run_dir}: a {cfg.model.kind} run; evaluate_fwm needs a factored (fwm) run")
    bit = cfg.model.action_type_bit
    if not data:
        raise ActionbindError("no demo files: pass --data DEMOS.h5 [...]")
    for path in (*data, opts.probe_data or cfg.train_data):  # every input readable before any work
        check_data(cfg, path, "eval")

    # -- probe on the frozen model ------------------------------------------------------------------------
    pdata = load_pickplace(opts.probe_data or cfg.train_data)
    pstates = PickPlaceStates(pdata, dev)
    n = min(len(pstates), opts.probe_states) if opts.probe_states else len(pstates)
    z_probe = encode_states(model, pstates, np.arange(n), opts.batch)
    probe, probe_losses = train_probe(z_probe, torch.from_numpy(pdata["positions"][:n] * CM),
                                      epochs=opts.probe_epochs, lr=opts.probe_lr, batch=opts.probe_batch,
                                      hidden=opts.probe_hidden, seed=opts.seed, device=dev)
    check = one_step_check(model, pdata, z_probe, bit)
    del pstates, z_probe
    results: dict = {"run": str(run_dir), "probe": {"data": str(pdata.path), "states": n, "losses": probe_losses},
                     "one_step_train": check, "tasks": {}, "device": str(dev)}
    if opts.save:
        save_weights(probe.state_dict(), run_dir / "probe.safetensors")

    pooled: dict = {"pos": [], "dists": {}, "motion": {}}   # eps -> [(task, [n, M] distances / motion, toward)]
    for path in data:
        d = load_pickplace(path)
        task = str(d.attrs.get("task", Path(path).stem))
        states = PickPlaceStates(d, dev)
        z_all = encode_states(model, states, np.arange(len(states)), opts.batch)  # [S, K, Dz]
        enc_pos = probe_positions(probe, z_all)                               # [S, K, 3] cm
        rows = {"pred": [], "true": [], "held": [], "step": [], "enc": []}
        alpha_enc, alpha_roll, types, cubes = [], [], [], []
        demos = [demo_arrays(d, e) for e in range(d.num_episodes)]
        for demo in progress_iter(demos, desc=f"{task}: rollouts", unit=" demos", leave=False, disable=not progress):
            interrupt.check()
            s = demo["states"]
            acts = model_actions(demo["actions"], demo["action_type"], bit)[None]   # [1, T, Da]
            zs, alpha = rollout(model, z_all[s[:1]], acts, dev)                     # [1, T+1, K, Dz]
            rows["pred"].append(probe_positions(probe, zs[0]))
            rows["true"].append(d["positions"][s] * CM)
            rows["held"].append(d["held"][s].astype(bool))
            rows["step"].append(np.arange(len(s)))
            rows["enc"].append(enc_pos[s])
            if alpha is not None:
                with torch.no_grad():
                    a_enc = model.attention_weights(z_all[s[:-1]].to(dev), acts[0].to(dev)).cpu()  # [T, K]
                alpha_enc.append(a_enc.numpy())
                alpha_roll.append(alpha[0].numpy())
                types.append(demo["action_type"])
                cubes.append(demo["cube"])
        flat = {k: np.concatenate(v) for k, v in rows.items()}
        pooled["pos"].append((task, flat))
        res = {"demos": d.num_episodes, "position": position_summary(flat["pred"], flat["true"], flat["held"],
                                                                     flat["step"], flat["enc"])}

        # -- ranking ----------------------------------------------------------------------------------
        if opts.ranking:
            res["ranking"] = {}
            for eps in opts.eps_cm:
                neg = demo_negatives(d, task, demos, eps, opts.copies, opts.max_tries, opts.seed, opts.simulate,
                                     goal_check_factory, opts.negatives_cache, opts.workers)
                dists, motion, toward = [], [], []
                for e, demo in enumerate(progress_iter(demos, desc=f"{task}: ranking at {eps:g} cm", unit=" demos",
                                              leave=False, disable=not progress)):
                    if not neg["ok"][e]:
                        continue
                    T = len(demo["actions"])
                    seqs = np.concatenate([demo["actions"][None], neg["negatives"][e, :, :T]])   # [M, T, 2]
                    acts = model_actions(seqs, np.broadcast_to(demo["action_type"], seqs.shape[:2]), bit)
                    s = demo["states"]
                    zs, _ = rollout(model, z_all[s[:1]].expand(len(seqs), -1, -1), acts, dev)  # [M, T+1, K, Dz]
                    dists.append(candidate_distances(z_all[s[-1:]], zs[None, :, -1])[0])      # [M]
                    mo, to = distance_parts(z_all[s[:1]], z_all[s[-1:]], zs[None, :, -1])       # [1, M] each
                    motion.append(mo[0])
                    toward.append(to[0])
                empty = np.zeros((0, opts.copies + 1))
                dist, motion, toward = (np.stack(x) if x else empty for x in (dists, motion, toward))
                r = ranks_from_distances(dist)
                pooled["dists"].setdefault(eps, []).append((task, dist))
                pooled["motion"].setdefault(eps, []).append((task, motion, toward))
                res["ranking"][f"{eps:g}cm"] = {**(ranking_metrics(r, (1,)) if len(r) else {}), "demos": len(r),
                                                "dropped": int((~neg["ok"]).sum()),
                                                "resampled": int(neg["resampled"].sum()),
                                                "simulated": bool(neg["simulated"]), "cache": neg["cache"],
                                                "diagnostics": rank_diagnostics(dist),
                                                "motion": motion_diagnostics(motion, toward)}

        # -- attention read-out -----------------------------------------------------------------------
        if alpha_enc and opts.save:
            res["attention"] = save_attention(run_dir, task, alpha_enc, alpha_roll, types, cubes, opts.attention_demos)
        results["tasks"][task] = res

    # -- pooled over the zero-shot tasks ------------------------------------------------------------------
    zs_pos = [f for t, f in pooled["pos"] if t in ZERO_SHOT_TASKS]
    if zs_pos:
        flat = {k: np.concatenate([f[k] for f in zs_pos]) for k in zs_pos[0]}
        results["zero_shot"] = {"tasks": [t for t, _ in pooled["pos"] if t in ZERO_SHOT_TASKS],
                                "position": position_summary(flat["pred"], flat["true"], flat["held"], flat["step"],
                                                             flat["enc"])}
        dk = {f"{eps:g}cm": np.concatenate([d for t, d in lst if t in ZERO_SHOT_TASKS])
              for eps, lst in pooled["dists"].items()}
        mk = {f"{eps:g}cm": [np.concatenate([x[i] for t, *x in lst if t in ZERO_SHOT_TASKS]) for i in (0, 1)]
              for eps, lst in pooled["motion"].items()}
        results["zero_shot"]["ranking"] = {
            k: {**(ranking_metrics(ranks_from_distances(d), (1,)) if len(d) else {}), "demos": len(d),
                "diagnostics": rank_diagnostics(d), "motion": motion_diagnostics(*mk[k])} for k, d in dk.items()}
    results["seconds"] = time.perf_counter() - t0
    results["cpu_seconds"] = cpu_seconds() - c0
    if opts.save:
        atomic_write_text(run_dir / "eval.json", json.dumps(results, indent=2))
        append_jsonl(run_dir / "metrics.jsonl", {"eval": results})
    return results


def evaluate_training_run(run_dir: str | Path, cfg, save: bool = True) -> dict:
    """The end-of-training evaluation of a factored run (TrainConfig ``cfg``) on all its demo files at once (Fig.
    1 pools the zero-shot tasks), with the paper's defaults."""
    # the simulator replays of the ranking's negatives run in one process per core this job was given
    return evaluate_fwm(run_dir, cfg.eval_data, device=cfg.device, workers=max(1, torch.get_num_threads()),
                        save=save, progress=save)


def evaluate_options(cfg, train_cfg) -> dict:
    """``actionbind eval`` of a factored run with the options ``cfg`` (an ``FWMEvalConfig``; the demo files
    default to the run's eval data)."""
    data = cfg.data or train_cfg.eval_data
    if not data:
        raise ActionbindError(f"no demo files: pass --data DEMOS.h5 [...] (the run {cfg.run} names none)")
    return evaluate_fwm_with(replace(cfg, data=tuple(data)))


# -- attention files ---------------------------------------------------------------------------------------

def save_attention(run_dir: Path, task: str, alpha_enc: list, alpha_roll: list, types: list, cubes: list,
                   plot_demos: int) -> dict:
    """Write attention-<task>.npz (padded [E, Tmax, K], NaN beyond a demo's end), .json (summary) and .png."""
    E, Tmax = len(alpha_enc), max(len(a) for a in alpha_enc)
    pad = lambda lst, fill, dt: np.stack([np.concatenate([a, np.full((Tmax - len(a),) + a.shape[1:], fill, dt)])
                                          for a in lst])
    arrays = {"alpha_encoded": pad(alpha_enc, np.nan, np.float32), "alpha_rollout": pad(alpha_roll, np.nan, np.float32),
              "action_type": pad(types, 255, np.uint8), "cube": pad([c.astype(np.int16) for c in cubes], -1, np.int16),
              "length": np.array([len(a) for a in alpha_enc])}
    npz = run_dir / f"attention-{task}.npz"
    atomic_save_npz(npz, arrays)
    # The check of docs/protocol.md §P8: at a pick alpha peaks on the picked cube, at a place on the held
    # (released) cube.
    summary = {"demos": E}
    for name, key in (("encoded", "alpha_encoded"), ("rollout", "alpha_rollout")):
        a, ty, cu = arrays[key], arrays["action_type"], arrays["cube"]
        for kind, code in (("pick", 0), ("place", 1)):
            sel = (ty == code) & (cu >= 0)
            w = a[sel]                                              # [n, K]
            on = w[np.arange(len(w)), cu[sel]] if len(w) else np.array([])
            summary[f"{name}_{kind}_weight_on_cube"] = float(on.mean()) if len(on) else float("nan")
            summary[f"{name}_{kind}_argmax_is_cube"] = (float((w.argmax(1) == cu[sel]).mean()) if len(w)
                                                        else float("nan"))
    atomic_write_text(run_dir / f"attention-{task}.json", json.dumps(summary, indent=2))
    from actionbind.report.figures import plot_demo_attention

    plot_demo_attention(run_dir / f"attention-{task}.png", arrays, task, plot_demos)
    summary["files"] = [str(npz), str(run_dir / f"attention-{task}.png")]
    return summary
