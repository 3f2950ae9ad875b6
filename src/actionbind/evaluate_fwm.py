"""Evaluation of a factored (pick-and-place) run: position probe, action-sequence ranking, attention read-out.

Follows FWM §IV-A and ``shared/spec/pickplace.md`` §9:

* **Block-position RMSE** (cm): a probe MLP Dz -> 256 -> 256 -> 3, shared by the slots, learns the true cube
  centres from the frozen model's latents of the probe states (default: the training file). On each demo
  file it probes (a) every encoded demo state (``rmse_encoded``, the spec's "t = 0" value) and (b) the
  rollout from E(s_0) along the demo's actions, t = 0..T (``rmse``, the headline; ``rmse_rollout`` for
  t > 0 only). Per-coordinate, Euclidean, and held-cubes-excluded variants; per task and pooled over the
  zero-shot tasks.
* **Action ranking** (Hits@1, MRR): every action of a demo is moved by r (cos th, sin th), r ~ U[0, eps],
  10 copies per demo; a copy whose replay in the simulator still reaches the goal is resampled (up to
  ``max_tries``; the demo is dropped at the cap). The copies do not depend on the model and are cached beside
  the demo file (:func:`demo_negatives`). The 11 sequences are rolled out from E(s_0) and ranked by
  their squared distance to E(s_T) (:func:`actionbind.metrics.ranking.candidate_ranks`).
* **Attention** (soft runs): alpha per object at every demo step, from the encoded state E(s_t) and from
  the rollout's predicted state; saved to ``attention-<task>.npz``/``.json``, a few demos plotted to PNG.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from actionbind.data.pickplace_sets import PickPlaceStates, normalize_xy
from actionbind.data.pickplace_store import PickPlaceData, load_pickplace
from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.tasks import TASKS, ZERO_SHOT_TASKS
from actionbind.errors import ActionbindError
from actionbind.metrics.position import position_rmse
from actionbind.metrics.ranking import candidate_ranks, ranking_metrics
from actionbind.precision import resolve_device
from actionbind import runs

CM = 100.0
LOW = np.array([C.WORKSPACE[0][0], C.WORKSPACE[1][0]])
HIGH = np.array([C.WORKSPACE[0][1], C.WORKSPACE[1][1]])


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
    """Model action vectors [..., Da] from (x, y) in metres [..., 2] and pick/place types [...]."""
    a = normalize_xy(xy)
    if type_bit:
        a = np.concatenate([a, np.asarray(action_type, np.float32)[..., None]], -1)
    return torch.from_numpy(a)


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


# -- probe -------------------------------------------------------------------------------------------------

def make_probe(embed_dim: int, hidden: int = 256) -> nn.Sequential:
    """Per-slot position probe: Linear(Dz -> h) -> ReLU -> Linear(h -> h) -> ReLU -> Linear(h -> 3)."""
    return nn.Sequential(nn.Linear(embed_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, 3))


def train_probe(z: torch.Tensor, target_cm: torch.Tensor, *, epochs: int = 5, lr: float = 1e-3, batch: int = 256,
                hidden: int = 256, seed: int = 0, device="cpu") -> tuple[nn.Sequential, list[float]]:
    """Fit the probe on latents z [M, K, Dz] -> positions [M, K, 3] (cm), MSE, Adam; returns it and the mean
    training loss of every epoch. Objects are samples: the probe sees one slot at a time."""
    torch.manual_seed(seed)
    x = z.reshape(-1, z.shape[-1]).to(device)                  # [M*K, Dz]
    y = target_cm.reshape(-1, 3).float().to(device)            # [M*K, 3]
    probe = make_probe(z.shape[-1], hidden).to(device)
    with torch.no_grad():   # start at the mean position: the cm targets sit ~50 cm from the origin
        probe[-1].bias.copy_(y.mean(0))
    opt = torch.optim.Adam(probe.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=gen).to(device)
        total = 0.0
        for s in range(0, len(x), batch):
            i = order[s:s + batch]
            loss = (probe(x[i]) - y[i]).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(i)
        losses.append(total / len(x))
    return probe.eval(), losses


@torch.no_grad()
def probe_positions(probe: nn.Module, z: torch.Tensor) -> np.ndarray:
    """Probed positions (cm) [..., K, 3] of latents [..., K, Dz]."""
    dev = next(probe.parameters()).device
    return probe(z.to(dev)).cpu().numpy()


def position_summary(pred: np.ndarray, true: np.ndarray, held: np.ndarray, step: np.ndarray,
                     pred_enc: np.ndarray) -> dict:
    """RMSE variants from flat arrays over (demo, t) rows: pred/true/pred_enc [R, K, 3] cm, held [R, K],
    step [R] (t of each row; pred is the rollout, pred_enc the probe of the encoded state)."""
    later = step > 0
    out = {"rmse": position_rmse(pred, true), "rmse_euclidean": position_rmse(pred, true, kind="euclidean"),
           "rmse_encoded": position_rmse(pred_enc, true),
           "rmse_encoded_euclidean": position_rmse(pred_enc, true, kind="euclidean"),
           "rmse_t0": position_rmse(pred[~later], true[~later]),
           "rmse_rollout": position_rmse(pred[later], true[later]),
           "rmse_rollout_euclidean": position_rmse(pred[later], true[later], kind="euclidean"),
           "rmse_no_held": position_rmse(pred, true, mask=~held),
           "rmse_encoded_no_held": position_rmse(pred_enc, true, mask=~held),
           "rmse_by_step": [position_rmse(pred[step == t], true[step == t]) for t in range(int(step.max()) + 1)],
           "states": int(len(step))}
    return out


# -- action-sequence ranking -------------------------------------------------------------------------------

def perturb_actions(actions: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
    """Move every (x, y) [T, 2] (metres) by r (cos th, sin th), r ~ U[0, eps], th ~ U[0, 2 pi), then clip to
    the workspace as the env does (clipping never moves a point further from its in-workspace original)."""
    T = len(actions)
    r = rng.uniform(0.0, eps, T)
    th = rng.uniform(0.0, 2 * np.pi, T)
    moved = np.asarray(actions, np.float64) + np.stack([r * np.cos(th), r * np.sin(th)], 1)
    return np.clip(moved, LOW, HIGH)


def sample_negatives(actions: np.ndarray, eps: float, copies: int, rng: np.random.Generator,
                     reaches_goal: Callable[[np.ndarray], bool] | None = None,
                     max_tries: int = 50) -> tuple[np.ndarray | None, int]:
    """``copies`` perturbed sequences [copies, T, 2], each resampled while ``reaches_goal`` says it still
    solves the task. Returns (negatives or None when a copy hit ``max_tries`` resamples, resample count)."""
    out, resampled = [], 0
    for _ in range(copies):
        tries = 0
        seq = perturb_actions(actions, eps, rng)
        while reaches_goal is not None and reaches_goal(seq):
            resampled += 1
            tries += 1
            if tries >= max_tries:
                return None, resampled
            seq = perturb_actions(actions, eps, rng)
        out.append(seq)
    return np.stack(out), resampled


def simulator_goal_check(env, episode_seed: int) -> Callable[[np.ndarray], bool]:
    """Replay an action sequence from a demo's start (``env.reset(seed=episode_seed)``) in ``env`` (a
    PickPlaceEnv of the demo's task); True when the goal is reached at any step."""
    def reaches(actions: np.ndarray) -> bool:
        env.reset(seed=int(episode_seed))
        for a in actions:
            _, _, terminated, truncated, info = env.step(a)
            if info["success"]:
                return True
            if terminated or truncated:
                return False
        return False
    return reaches


def demo_arrays(data: PickPlaceData, e: int) -> dict[str, np.ndarray]:
    """States, actions (metres), types and cubes of demo ``e``."""
    st = data.episode_states(e)
    tr = data.episode_transitions(e)
    return {"states": np.arange(st.start, st.stop), "actions": data["actions"][tr].astype(np.float64),
            "action_type": data["action_type"][tr], "cube": data["cube"][tr]}


_SIM_ENVS: dict[str, object] = {}   # one simulator per process and task, reused across demos


def _simulated_negatives(job: tuple) -> tuple[np.ndarray | None, int]:
    """``sample_negatives`` of one demo against the simulator (a picklable job for worker processes)."""
    task, episode_seed, actions, eps, copies, max_tries, rng_key = job
    if task not in _SIM_ENVS:
        from actionbind.envs.pickplace.env import PickPlaceEnv

        _SIM_ENVS[task] = PickPlaceEnv(task=task)
    check = simulator_goal_check(_SIM_ENVS[task], episode_seed)
    return sample_negatives(actions, eps, copies, np.random.default_rng(rng_key), check, max_tries)


def demo_negatives(d: PickPlaceData, task: str, demos: list[dict], eps_cm: float, copies: int, max_tries: int,
                   seed: int, simulate: bool = True, goal_check_factory=None, cache: str = "auto",
                   workers: int = 1) -> dict:
    """The perturbed copies of every demo of a file at one eps: ``negatives`` [E, copies, Tmax, 2] metres
    (NaN beyond a demo's end), ``ok`` [E] (False: dropped at the resample cap), ``resampled`` [E].

    They do not depend on the model: each demo's generator is seeded by (seed, eps, task, demo), so every run
    is ranked against the same negatives whatever the number of ``workers`` (processes, one simulator
    each), and with the simulator they are cached (``cache`` "auto": in ``<demos>.negatives/`` beside the
    demo file; "": off; else a folder), since the replays dominate the cost.
    """
    simulated = goal_check_factory is not None or simulate
    path = None
    if cache and simulated and goal_check_factory is None:
        folder = Path(str(d.path) + ".negatives") if cache == "auto" else Path(cache)
        path = folder / f"{task}-eps{eps_cm:g}cm-copies{copies}-tries{max_tries}-seed{seed}.npz"
        if path.exists():
            with np.load(path) as f:
                if np.array_equal(f["episode_seed"], d["episode_seed"]):
                    return {"negatives": f["negatives"], "ok": f["ok"], "resampled": f["resampled"],
                            "simulated": True, "cache": str(path)}
    E, Tmax = len(demos), max(len(x["actions"]) for x in demos)
    out = {"negatives": np.full((E, copies, Tmax, 2), np.nan), "ok": np.zeros(E, bool),
           "resampled": np.zeros(E, np.int64)}
    key = (int(seed), int(round(eps_cm * 1000)), TASKS.index(task) if task in TASKS else 99)
    jobs = [(task, int(d["episode_seed"][e]), demo["actions"], eps_cm / CM, copies, max_tries, (*key, e))
            for e, demo in enumerate(demos)]
    if goal_check_factory is not None or not simulate:
        results = [sample_negatives(j[2], j[3], j[4], np.random.default_rng(j[6]),
                                    goal_check_factory(d, e) if goal_check_factory else None, j[5])
                   for e, j in enumerate(jobs)]
    elif workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_simulated_negatives, jobs, chunksize=max(1, len(jobs) // (4 * workers))))
    else:
        results = [_simulated_negatives(j) for j in jobs]
    for e, (negs, resampled) in enumerate(results):
        out["resampled"][e] = resampled
        if negs is not None:
            out["ok"][e] = True
            out["negatives"][e, :, :negs.shape[1]] = negs
    if path is not None:
        arrays = {**out, "episode_seed": d["episode_seed"]}

        def write(tmp: str) -> None:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)
        runs.atomic_write(path, write)
    return {**out, "simulated": simulated, "cache": str(path) if path else ""}


# -- the driver --------------------------------------------------------------------------------------------

def evaluate_fwm(run_dir: str | Path, data: Sequence[str | Path], *, probe_data: str = "", probe_states: int = 0,
                 probe_epochs: int = 5, probe_lr: float = 1e-3, probe_batch: int = 256, probe_hidden: int = 256,
                 ranking: bool = True, eps_cm: Sequence[float] = (3.0,), copies: int = 10, max_tries: int = 50,
                 simulate: bool = True, attention_demos: int = 3, seed: int = 0, weights: str = "model.safetensors",
                 batch: int = 1024, device: str = "auto", negatives_cache: str = "auto", workers: int = 1,
                 goal_check_factory=None, save: bool = True) -> dict:
    """Evaluate a factored run on demo files; returns (and saves to ``eval.json``) the results.

    ``goal_check_factory(data, e)`` -> callable (or None) replaces the simulator check (tests).
    ``negatives_cache``: see :func:`demo_negatives`.
    """
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    dev = resolve_device(device)
    model, cfg = runs.load_model(run_dir, weights, device=str(dev))
    if cfg.model_kind != "fwm":
        raise ActionbindError(f"{run_dir}: model_kind is {cfg.model_kind!r}; evaluate_fwm needs an fwm run")
    bit = cfg.fwm.action_type_bit
    if not data:
        raise ActionbindError("no demo files: pass --data DEMOS.h5 [...]")

    # -- probe on the frozen model ------------------------------------------------------------------------
    pdata = load_pickplace(probe_data or cfg.train_data)
    pstates = PickPlaceStates(pdata, dev)
    n = min(len(pstates), probe_states) if probe_states else len(pstates)
    z_probe = encode_states(model, pstates, np.arange(n), batch)
    probe, probe_losses = train_probe(z_probe, torch.from_numpy(pdata["positions"][:n] * CM), epochs=probe_epochs,
                                      lr=probe_lr, batch=probe_batch, hidden=probe_hidden, seed=seed, device=dev)
    check = one_step_check(model, pdata, z_probe, bit)
    del pstates, z_probe
    results: dict = {"run": str(run_dir), "probe": {"data": str(pdata.path), "states": n, "losses": probe_losses},
                     "one_step_train": check, "tasks": {}, "device": str(dev)}
    if save:
        runs.save_weights(probe.state_dict(), run_dir / "probe.safetensors")

    pooled: dict[str, list] = {"pos": [], "ranks": {}}
    for path in data:
        d = load_pickplace(path)
        task = str(d.attrs.get("task", Path(path).stem))
        states = PickPlaceStates(d, dev)
        z_all = encode_states(model, states, np.arange(len(states)), batch)   # [S, K, Dz]
        enc_pos = probe_positions(probe, z_all)                               # [S, K, 3] cm
        rows = {"pred": [], "true": [], "held": [], "step": [], "enc": []}
        alpha_enc, alpha_roll, types, cubes = [], [], [], []
        demos = [demo_arrays(d, e) for e in range(d.num_episodes)]
        for demo in demos:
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
        if ranking:
            res["ranking"] = {}
            for eps in eps_cm:
                neg = demo_negatives(d, task, demos, eps, copies, max_tries, seed, simulate, goal_check_factory,
                                     negatives_cache, workers)
                ranks = []
                for e, demo in enumerate(demos):
                    if not neg["ok"][e]:
                        continue
                    T = len(demo["actions"])
                    seqs = np.concatenate([demo["actions"][None], neg["negatives"][e, :, :T]])   # [M, T, 2]
                    acts = model_actions(seqs, np.broadcast_to(demo["action_type"], seqs.shape[:2]), bit)
                    s = demo["states"]
                    zs, _ = rollout(model, z_all[s[:1]].expand(len(seqs), -1, -1), acts, dev)  # [M, T+1, K, Dz]
                    ranks.append(int(candidate_ranks(z_all[s[-1:]], zs[None, :, -1])[0]))
                r = np.asarray(ranks, np.int64)
                pooled["ranks"].setdefault(eps, []).append((task, r))
                res["ranking"][f"{eps:g}cm"] = {**(ranking_metrics(r, (1,)) if len(r) else {}), "demos": len(r),
                                                "dropped": int((~neg["ok"]).sum()),
                                                "resampled": int(neg["resampled"].sum()),
                                                "simulated": bool(neg["simulated"]), "cache": neg["cache"]}

        # -- attention read-out -----------------------------------------------------------------------
        if alpha_enc and save:
            res["attention"] = save_attention(run_dir, task, alpha_enc, alpha_roll, types, cubes, attention_demos)
        results["tasks"][task] = res

    # -- pooled over the zero-shot tasks ------------------------------------------------------------------
    zs_pos = [f for t, f in pooled["pos"] if t in ZERO_SHOT_TASKS]
    if zs_pos:
        flat = {k: np.concatenate([f[k] for f in zs_pos]) for k in zs_pos[0]}
        results["zero_shot"] = {"tasks": [t for t, _ in pooled["pos"] if t in ZERO_SHOT_TASKS],
                                "position": position_summary(flat["pred"], flat["true"], flat["held"], flat["step"],
                                                             flat["enc"])}
        rk = {f"{eps:g}cm": np.concatenate([r for t, r in lst if t in ZERO_SHOT_TASKS])
              for eps, lst in pooled["ranks"].items()}
        results["zero_shot"]["ranking"] = {k: {**(ranking_metrics(r, (1,)) if len(r) else {}), "demos": len(r)}
                                           for k, r in rk.items()}
    results["seconds"] = time.perf_counter() - t0
    if save:
        runs.atomic_write_text(run_dir / "eval.json", json.dumps(results, indent=2))
        runs.append_jsonl(run_dir / "metrics.jsonl", {"eval": results})
    return results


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
    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    runs.atomic_write(npz, write)
    # The spec's check: at a pick alpha peaks on the picked cube, at a place on the held (released) cube.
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
    runs.atomic_write_text(run_dir / f"attention-{task}.json", json.dumps(summary, indent=2))
    plot_attention(run_dir / f"attention-{task}.png", arrays, task, plot_demos)
    summary["files"] = [str(npz), str(run_dir / f"attention-{task}.png")]
    return summary


def plot_attention(path: Path, arrays: dict, task: str, demos: int) -> None:
    """Heat maps of alpha (encoded states) per step and cube for the first ``demos`` demos."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, min(demos, len(arrays["length"])))
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.6), squeeze=False)
    for i, ax in enumerate(axes[0]):
        T = int(arrays["length"][i])
        im = ax.imshow(arrays["alpha_encoded"][i, :T], vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(C.COLOR_NAMES)), [c[:3] for c in C.COLOR_NAMES], fontsize=7)
        labels = [f"{'pick' if arrays['action_type'][i, t] == 0 else 'place'} {arrays['cube'][i, t]}" for t in range(T)]
        ax.set_yticks(range(T), labels, fontsize=7)
        ax.set_title(f"{task} demo {i}", fontsize=8)
    fig.colorbar(im, ax=axes[0].tolist(), fraction=0.03, label="alpha")
    runs.atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    plt.close(fig)
