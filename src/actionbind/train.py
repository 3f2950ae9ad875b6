"""The training loop: contrastive training of a world model with best-epoch selection (``docs/protocol.md``).

One visible function, :func:`train`. Per epoch: shuffled mini-batches (``drop_last=False``), one fresh
permutation of the batch for the negatives, Adam. The epoch score is ``sum(batch losses) / N`` as in the
paper's code; after every epoch that beats the best score the weights are kept, and the best weights are the
run's final model. Every epoch ends with a checkpoint, so ``--resume`` continues an interrupted run from the
last finished epoch with identical RNG streams.

The model config's kind picks the data and the model through its spec (:func:`actionbind.kinds.spec_for`):
image world models for the grid worlds and Atari, the factored model for pick and place; the loop, the step and
the loss are the same.
"""

from __future__ import annotations

import json
import math
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from actionbind.config import TrainConfig, to_dict
from actionbind.data import training_set
from actionbind.data.checks import check_data
from actionbind.data.hdf5 import content_digest
from actionbind.errors import ActionbindError, ActionbindWarning
from actionbind.kinds import spec_for
from actionbind.models import build_model
from actionbind.kernels import set_kernels, training_kernels
from actionbind.models.loss import contrastive_loss, energy_norm
from actionbind.precision import autocast, cpu_allocator_tuning, resolve_device, resolve_precision
from actionbind import checkpoint, interrupt, runs
from actionbind.progress import progress_bar, write as write_message


def train_step(model: torch.nn.Module, opt: torch.optim.Optimizer, scaler: torch.amp.GradScaler,
               batch: tuple[torch.Tensor, torch.Tensor, torch.Tensor], perm: torch.Tensor, device: torch.device,
               precision: str, *, sigma: float = 0.5, hinge: float = 1.0, mode: str = "per_slot",
               joint: bool = False) -> dict[str, torch.Tensor]:
    """One optimisation step on ``batch`` = (obs, action, next_obs) with negatives ``perm``: the loss under
    autocast, backward (through fp16's gradient scaler when it is on), Adam. Returns the loss parts; raises
    before the update when the loss is not finite."""
    obs, action, next_obs = batch
    with autocast(device, precision):
        loss, parts = contrastive_loss(model, obs, action, next_obs, perm, sigma=sigma, hinge=hinge, mode=mode,
                                       joint=joint)
    if not torch.isfinite(loss):
        raise FloatingPointError(f"non-finite loss ({loss.item()})")
    opt.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    scaler.step(opt)
    scaler.update()
    return parts


SPIKE_FACTOR, SPIKE_AFTER = 2.0, 3
"""An epoch whose loss is over SPIKE_FACTOR times the best so far (from epoch SPIKE_AFTER on) is flagged as a
loss spike in the log and in metrics.jsonl (``loss_spike``); training goes on."""


def loss_spike(epoch: int, score: float, best: float) -> bool:
    """Whether an epoch's loss is a spike: over SPIKE_FACTOR times the best earlier epoch's, from epoch
    SPIKE_AFTER on (a loss that explodes but stays finite)."""
    return epoch >= SPIKE_AFTER and math.isfinite(best) and score > SPIKE_FACTOR * best


def fit_sample(n: int, size: int, seed: int) -> torch.Tensor:
    """The fixed training transitions of the per-epoch fit check: ``size`` of ``n`` (sorted int64), drawn from
    their own generator of ``seed`` so the training RNG streams (and a resumed run) are untouched."""
    return torch.from_numpy(np.sort(np.random.default_rng([seed, 7]).permutation(n)[:size]))


@torch.no_grad()
def eval_mode_fit(model: torch.nn.Module, data, idx: torch.Tensor, device: torch.device, precision: str,
                  batch: int = 1024) -> dict[str, float]:
    """The one-step fit of ``model`` in eval mode (BatchNorm's running statistics) on transitions ``idx`` of a
    training set: the mean over transitions and slots of ||step(E(o_t), a) - E(o_t+1)||^2 (``model``) and of
    ||E(o_t) - E(o_t+1)||^2 (``no_change``, predicting no change), and their ratio. Restores train mode."""
    was_training = model.training
    model.eval()
    err = still = 0.0
    for s in range(0, len(idx), batch):
        obs, action, next_obs = data.batch(idx[s:s + batch])
        with autocast(device, precision):
            z, z_next = model.encode(obs).float(), model.encode(next_obs).float()      # [b, K, D] each
            pred = model.step(z, action).float()                                        # [b, K, D]
        err += (pred - z_next).pow(2).sum(-1).mean(-1).sum().item()
        still += (z - z_next).pow(2).sum(-1).mean(-1).sum().item()
    model.train(was_training)
    n = max(len(idx), 1)
    return {"model": err / n, "no_change": still / n, "ratio": err / still if still > 0 else float("nan")}


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def train(cfg: TrainConfig, preset: str = "", resume: str | Path | None = None, progress: bool = True,
          stop_after_epoch: int | None = None, deadline: float | None = None) -> Path:
    """Train a world model; returns the run folder. ``resume`` continues the run in that folder.

    Time boxes, both leaving the run resumable: ``stop_after_epoch`` ends this call after that many epochs
    have finished in total; ``deadline`` (a ``time.time()`` value) ends it after the first epoch whose
    successor, taking as long as it did, would end past the deadline.
    """
    # -- config, data checks, run folder (one process at a time; a failed new run leaves no folder) ----
    if resume is not None:
        run_dir = Path(resume)
        cfg, preset = runs.load_config(run_dir)
    check_data(cfg, cfg.train_data, "train")
    for path in cfg.eval_data:
        check_data(cfg, path, "eval")
    if cfg.track:
        runs.Tracker.require()
    created = resume is None and not (cfg.run_name and (Path(cfg.out_dir) / cfg.run_name).exists())
    if resume is None:
        run_dir = runs.new_run_dir(cfg, preset)
    lock = runs.run_lock(run_dir).acquire()
    try:
        if resume is None:
            runs.save_config(run_dir, cfg, preset)
        return _train(cfg, preset, run_dir, resume is not None, progress, stop_after_epoch, deadline)
    except BaseException as e:
        lock.release()
        try:
            done = checkpoint.epochs_done(run_dir)
        except ActionbindError:                            # a damaged checkpoint: keep the folder as it is
            done = -1
        if created and done == 0:                          # nothing worth keeping: no orphan folder
            shutil.rmtree(run_dir, ignore_errors=True)
        if isinstance(e, KeyboardInterrupt):
            e.resume_hint = (f"{done} epochs are saved: continue with `actionbind train --resume {run_dir}`" if done > 0
                             else "no epoch had finished" + (" (the run folder was removed)" if created else ""))
        raise
    finally:
        lock.release()


def _train(cfg: TrainConfig, preset: str, run_dir: Path, resuming: bool, progress: bool,
           stop_after_epoch: int | None, deadline: float | None) -> Path:
    """The body of :func:`train`, in a checked, locked run folder."""
    resume = run_dir if resuming else None
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg.precision, device)
    allocator = cpu_allocator_tuning()          # the program's entry tunes it (the CLI, a sweep's job)

    # -- data (a resumed run must see the bytes its first start trained on) -----------------------------
    meta_path = run_dir / "metadata.json"
    data_digest = content_digest(cfg.train_data)
    first = json.loads(meta_path.read_text()) if resume is not None and meta_path.exists() else None
    if first is not None:
        runs.check_same_data(first, cfg.train_data, data_digest)
    data = training_set(cfg, device)
    N = len(data)
    if cfg.batch_size > N and resume is None:
        warnings.warn(ActionbindWarning(f"--batch-size {cfg.batch_size} is larger than the {N} training transitions "
                                        f"of {cfg.train_data}: every epoch is one step over all of them"), stacklevel=2)
    fit_idx = fit_sample(N, cfg.fit_check, cfg.seed).to(device) if cfg.fit_check else None

    # -- model, optimiser, RNG -----------------------------------------------------------------------
    seed_everything(cfg.seed)
    model = build_model(cfg).to(device)
    kernels = training_kernels(cfg.kernels, cfg.model, cfg.batch_size, device)
    set_kernels(model, kernels)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), eps=1e-8, fused=True)
    scaler = torch.amp.GradScaler("cuda", enabled=precision == "fp16")
    shuffle = torch.Generator().manual_seed(cfg.seed)
    negatives = np.random.default_rng(cfg.seed)
    start_epoch, best_score, step = 0, math.inf, 0
    ckpt = checkpoint.load(run_dir) if resume is not None else None
    if resume is not None and ckpt is None:
        logged = [r["epoch"] for r in runs.read_jsonl(run_dir / "metrics.jsonl") if "epoch" in r]
        if logged:
            raise ActionbindError(f"{run_dir} has no checkpoint, but {run_dir / 'metrics.jsonl'} logs {len(logged)} "
                                  "finished epochs: refusing to start the run again at epoch 0")
    if ckpt is not None:
        st = ckpt.state
        model.load_state_dict(ckpt.last)
        opt.load_state_dict(st["optimizer"])
        shuffle.set_state(st["shuffle_rng"])
        negatives.bit_generator.state = st["negatives_rng"]
        torch.set_rng_state(st["torch_rng"])
        start_epoch, best_score, step = st["epoch"] + 1, st["best_score"], st["step"]
        runs.trim_metrics(run_dir / "metrics.jsonl", ckpt.epoch, ckpt.record)
    if start_epoch >= cfg.epochs:
        return run_dir
    best_state = ckpt.best if ckpt is not None else {k: v.detach().clone() for k, v in model.state_dict().items()}
    meta = runs.run_metadata(device=str(device), precision=precision, allocator=allocator, kernels=kernels,
                             preset=preset,
                             transitions=N, train_data_digest=data_digest,
                             parameters=sum(p.numel() for p in model.parameters()), resumed_at_epoch=start_epoch)
    if start_epoch > 0 and first is not None:  # keep the first start's metadata, list the resumes
        first.setdefault("resumes", []).append(meta)
        meta = first
    runs.atomic_write_text(meta_path, json.dumps(meta, indent=2))

    from torch.utils.tensorboard import SummaryWriter
    tb = SummaryWriter(str(run_dir / "tb"))
    if start_epoch == 0:
        tb.add_text("config", "```\n" + json.dumps(to_dict(cfg), indent=2) + "\n```")
    # -- loop ----------------------------------------------------------------------------------------
    batches = math.ceil(N / cfg.batch_size)
    bar = progress_bar(total=(cfg.epochs - start_epoch) * batches, desc=run_dir.name, unit=" steps",
                       disable=not progress)
    tracker = runs.Tracker(cfg, run_dir) if cfg.track else None
    try:
        for epoch in range(start_epoch, cfg.epochs):
            model.train()
            t0, c0 = time.perf_counter(), runs.cpu_seconds()
            order = torch.randperm(N, generator=shuffle).to(device)
            total = torch.zeros((), dtype=torch.float64, device=device)
            pos = torch.zeros((), dtype=torch.float64, device=device)
            for b in range(batches):
                interrupt.check()                              # Ctrl-C / kill: stop between steps
                idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
                perm = torch.from_numpy(negatives.permutation(len(idx))).to(device)
                try:
                    parts = train_step(model, opt, scaler, data.batch(idx), perm, device, precision, sigma=cfg.sigma,
                                       hinge=cfg.hinge, mode=cfg.hinge_mode, joint=cfg.encode_passes == "joint")
                except FloatingPointError as e:
                    raise ActionbindError(f"{e} at epoch {epoch} step {step} of {run_dir}: lower --lr or use "
                                          "--precision fp32") from None
                total += parts["loss"]
                pos += parts["pos"] * len(idx)
                step += 1
                if step % cfg.log_every == 0:
                    batch_scalars = {f"train/{k}": v.item() for k, v in parts.items()}
                    for k, v in batch_scalars.items():
                        tb.add_scalar(k, v, step)
                    if tracker is not None:
                        tracker.log(batch_scalars, step=step)
                    bar.set_postfix(epoch=epoch, loss=f"{parts['loss'].item():.4f}")
                bar.update(1)
            score = total.item() / N
            seconds, cpu = time.perf_counter() - t0, runs.cpu_seconds() - c0
            improved = score < best_score
            spike = loss_spike(epoch, score, best_score)
            if spike:
                keep = " (the selected weights stay the best epoch's)" if cfg.select_best else ""
                write_message(f"{run_dir.name}: epoch {epoch} loss {score:.3g} is {score / best_score:.1f}x the best "
                              f"so far ({best_score:.3g}): a loss spike{keep}")
            if improved or not cfg.select_best:
                best_score = min(best_score, score)
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            # "loss" is the paper code's selection score, sum(batch losses) / N; mean_batch_loss is readable.
            record = {"epoch": epoch, "step": step, "loss": score, "mean_batch_loss": total.item() / batches,
                      "best_loss": best_score, "improved": improved, "loss_spike": spike,
                      "seconds": seconds, "cpu_seconds": cpu, "transitions_per_s": N / seconds}
            if fit_idx is not None:   # train mode: the epoch's positive energies; eval mode: the fixed sample
                record["fit_train"] = pos.item() / N / energy_norm(cfg.sigma)
                record["fit_eval"] = eval_mode_fit(model, data, fit_idx, device, precision)
            # -- checkpoint: weights, optimiser, RNG states and this row, committed together --------------
            state = {"optimizer": opt.state_dict(), "shuffle_rng": shuffle.get_state(),
                     "negatives_rng": negatives.bit_generator.state, "torch_rng": torch.get_rng_state(),
                     "epoch": epoch, "best_score": best_score, "step": step}
            try:
                checkpoint.save(run_dir, last=model.state_dict(), best=best_state, state=state, record=record)
            except OSError as e:
                saved = checkpoint.epochs_done(run_dir) - 1          # the commit may have landed before the error
                kept = f"the checkpoint of epoch {saved} is whole" if saved >= 0 else "no epoch is saved yet"
                raise ActionbindError(f"{run_dir}: cannot save the checkpoint of epoch {epoch} "
                                      f"({e.strerror or e}); {kept}") from None
            runs.append_jsonl(run_dir / "metrics.jsonl", record)
            # TensorBoard's epoch/<name> is metrics.jsonl's <name> (train/<part>: batch values every log_every steps)
            scalars = {k: record[k] for k in ("loss", "mean_batch_loss", "best_loss", "seconds", "cpu_seconds",
                                              "transitions_per_s")}
            scalars["lr"] = opt.param_groups[0]["lr"]
            if fit_idx is not None:
                scalars.update(fit_train=record["fit_train"], fit_eval=record["fit_eval"]["model"],
                               fit_no_change=record["fit_eval"]["no_change"])
            for k, v in scalars.items():
                tb.add_scalar(f"epoch/{k}", v, epoch)
            tb.flush()
            if tracker is not None:
                tracker.log({f"epoch/{k}": v for k, v in scalars.items()}, step=step)
            if stop_after_epoch is not None and epoch + 1 >= stop_after_epoch:
                break
            if deadline is not None and time.time() + seconds > deadline:
                break
    finally:                                         # also on errors: no writer left on a removed folder
        bar.close()
        tb.close()
        if tracker is not None:
            tracker.finish()
    return run_dir
